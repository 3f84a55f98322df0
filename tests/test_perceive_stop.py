"""``perceive --stop-width``: the runner stops a query's samples at the anytime-valid CS's stopping time.

References: a planted backend whose sample k detects the queried label iff ``u(seed_k) < p`` (a
uniform drawn from the sample's own seed, so the indicator sequence is known before the run);
:func:`mdjax.bounds.betting_cs` and :func:`mdjax.bounds.stopping_time` applied directly to that
sequence give the stop N and the interval the runner must record; a run without the rule gives the
samples the stopped run must be a prefix of (and never exceed).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mdjax import bounds
from mdjax.estimators import detection_indicators
from mdjax.vocab import DEFAULT_VOCAB
from perception.runner import Query, StopRule, run_shard

P = {"often": 0.85, "rarely": 0.1, "never": 0.0}
OBJ = "tv"


def u(seed):
    return float(np.random.default_rng(seed).random())


def truth(q, n=None):
    """The planted indicator sequence of query q (sample k detects iff u(41 + 4k) < p)."""
    p = P[q.room]
    return np.array([u(41 + 4 * k) < p for k in range(n or q.num_samples)])


class Stage:
    """Counting backend; ``fn(query, inputs)`` makes the outputs. ``crash_at``: raise on that call."""

    def __init__(self, name, fn, crash_at=None, shared_outputs=()):
        self.name, self.fn, self.crash_at, self.shared_outputs = name, fn, crash_at, shared_outputs
        self.calls, self.samples, self.loads = 0, 0, 0

    def config(self):
        return {"v": 1}

    def load(self):
        self.loads += 1

    def release(self):
        pass

    def run(self, q, inputs):
        self.calls += 1
        if self.calls == self.crash_at:
            raise RuntimeError("killed")
        self.samples += q.num_samples
        return self.fn(q, inputs)


def gen(q, inputs):
    """'outpaint': the sample seeds and a constant per-query array (not per-sample)."""
    return {"seeds": np.asarray(q.seeds(), np.int64), "reference": np.zeros((7, 5), np.float32)}


def lift(q, inputs):
    """'lift': sample k holds 3 + k points; the last carries the queried label iff u(seed_k) < p."""
    from mdjax.estimators import as_label

    lab = int(as_label(q.object))
    seeds = inputs["outpaint.seeds"]
    assert list(seeds) == q.seeds()
    m = 3 + q.first_sample + q.num_samples
    pts = np.zeros((q.num_samples, m, 4), np.float32)
    pts[..., 3] = -1
    for i, s in enumerate(seeds):
        k = q.first_sample + i
        pts[i, : 3 + k, :3] = np.random.default_rng(s).normal(size=(3 + k, 3))
        pts[i, : 3 + k, 3] = 0
        if u(int(s)) < P[q.room]:
            pts[i, 2 + k, 3] = lab
    return {"points": pts, "counts": np.array([3 + q.first_sample + i for i in range(q.num_samples)])}


def stages(**crash):
    return [Stage("gate", lambda q, _: {"accept": np.array(True), "score": np.array(1.0)}),
            Stage("outpaint", gen, crash.get("outpaint"), shared_outputs=("reference",)),
            Stage("lift", lift, crash.get("lift"))]


def queries(n=120):
    return [Query(name, OBJ, name, num_samples=n) for name in P]


def expected(q, eps, delta):
    ind = truth(q).astype(float)
    lo, hi = bounds.betting_cs(ind, delta)
    n, l, h = bounds.stopping_time(lo, hi, eps)
    return (n if n else q.num_samples), n > 0, l, h


@pytest.mark.parametrize("batch", [1, 7])
def test_stop_n_and_interval_equal_the_library_on_the_planted_sequence(tmp_path, batch):
    eps, delta = 0.3, 0.05
    full = run_shard(queries(), tmp_path / "full", stages(), progress=False)
    st = stages()
    m = run_shard(queries(), tmp_path / "stop", st, progress=False, stop=StopRule(eps, delta, batch=batch))
    assert m == json.loads((tmp_path / "stop" / "manifest.json").read_text())
    total = 0
    for q in queries():
        n, reached, lo, hi = expected(q, eps, delta)
        rec = m["queries"][q.id]["stop"]
        assert m["queries"][q.id]["status"] == "complete"
        assert (rec["n"], rec["reached"]) == (n, reached)
        assert rec["lo"] == lo and rec["hi"] == hi and rec["width"] == hi - lo
        assert rec["generated"] == min(q.num_samples, math.ceil(n / batch) * batch)
        total += rec["generated"]
        with np.load(tmp_path / "stop" / q.id / "lift.npz") as z:
            assert int(z["stop_n"]) == n and float(z["stop_lo"]) == lo and float(z["stop_hi"]) == hi
            pts = z["points"]
            # the kept samples are the first n of the run without the rule, and detect as planted
            assert pts.shape[0] == n and np.array_equal(detection_indicators(pts, OBJ), truth(q, n))
            with np.load(tmp_path / "full" / q.id / "lift.npz") as f:
                ref = f["points"]
            assert ref.shape[0] == q.num_samples
            for k in range(n):
                c = 3 + k
                assert np.array_equal(pts[k, :c], ref[k, :c]) and (pts[k, c:, 3] == -1).all()
        with np.load(tmp_path / "stop" / q.id / "outpaint.npz") as z:
            assert list(z["seeds"]) == q.seeds()[:n] and z["reference"].shape == (7, 5)
        assert not (tmp_path / "stop" / q.id / "batches").exists()
    assert {q: m["queries"][q]["stop"]["reached"] for q in P} == {"often": True, "rarely": True, "never": True}
    assert st[2].samples == total <= sum(q.num_samples for q in queries())  # never more than without the rule
    assert [s.loads for s in st] == [1, 1, 1]  # each generating stage loaded once, not once per batch
    assert all(full["queries"][q]["status"] == "complete" and "stop" not in full["queries"][q] for q in P)


def test_a_width_never_reached_keeps_every_sample_and_the_last_interval(tmp_path):
    qs = queries(12)
    m = run_shard(qs, tmp_path, stages(), progress=False, stop=StopRule(0.01, batch=5))
    for q in qs:
        lo, hi = bounds.betting_cs(truth(q).astype(float), 0.05)
        rec = m["queries"][q.id]["stop"]
        assert (rec["n"], rec["reached"], rec["generated"]) == (12, False, 12)
        assert (rec["lo"], rec["hi"]) == (lo[-1], hi[-1])


def test_resume_after_a_crash_mid_query_recomputes_no_batch(tmp_path):
    eps = 0.3
    rule = StopRule(eps, batch=4)
    st = stages(lift=5)
    with pytest.raises(RuntimeError, match="killed"):
        run_shard(queries(), tmp_path, st, progress=False, stop=rule)
    done_gen, done_lift = st[1].calls, st[2].calls - 1  # the crashed lift call wrote nothing
    again = stages()
    m = run_shard(queries(), tmp_path, again, progress=False, stop=rule)
    assert again[0].calls == 0  # every gate output was on disk
    ref = run_shard(queries(), tmp_path / "ref", stages(), progress=False, stop=rule)
    batches = sum(math.ceil(ref["queries"][q]["stop"]["generated"] / 4) for q in P)
    assert done_gen + again[1].calls == batches and done_lift + again[2].calls == batches
    for q in P:
        assert m["queries"][q]["stop"] == ref["queries"][q]["stop"]
    with pytest.raises(ValueError, match="settings hash"):
        run_shard(queries(), tmp_path, stages(), progress=False, stop=StopRule(0.2, batch=4))
    with pytest.raises(ValueError, match="settings hash"):
        run_shard(queries(), tmp_path, stages(), progress=False)


def test_bad_rules_and_stages_are_named(tmp_path):
    for kw, field in (({"width": 0}, "--stop-width"), ({"width": 1.5}, "--stop-width"),
                      ({"width": 0.1, "delta": 1.0}, "--stop-delta"), ({"width": 0.1, "batch": 0}, "--stop-batch")):
        with pytest.raises(ValueError, match=field):
            StopRule(**kw)
    with pytest.raises(ValueError, match="unknown fields.*first_sample"):  # batch bookkeeping is the runner's
        Query.from_dict({"id": "a", "object": "tv", "room": "office", "first_sample": 3})
    with pytest.raises(ValueError, match="'points'"):
        run_shard(queries(3), tmp_path / "a", stages()[:2], progress=False, stop=StopRule(0.3))
    with pytest.raises(ValueError, match="generating stage"):
        run_shard(queries(3), tmp_path / "b", stages()[:1], progress=False, stop=StopRule(0.3))


def test_perceive_cli_stop_width_with_tiny_models(tmp_path):
    """``mdjax perceive --stop-width`` end to end: the planted SegFormer labels every pixel floor, so no
    sample ever detects the queried object — the indicator sequence is all zeros, known in advance."""
    pytest.importorskip("transformers", reason="model backends need transformers (the 'perception' extra)")
    from test_model_backends import planted_depthpro, planted_segformer
    from typer.testing import CliRunner

    from mdjax.cli import app

    n_max, h, w = 24, 32, 40
    planted_segformer().save_pretrained(tmp_path / "models" / "segment")
    planted_depthpro(0.5).save_pretrained(tmp_path / "models" / "depth")
    np.save(tmp_path / "im.npy", np.random.default_rng(0).integers(0, 256, (n_max, h, w, 3), dtype=np.uint8))
    qf = tmp_path / "q.json"
    qf.write_text(json.dumps([{"id": "a", "object": OBJ, "room": "bedroom", "num_samples": n_max,
                               "extra": {"images": "im.npy", "intrinsics": [40.0, 40.0, (w - 1) / 2, (h - 1) / 2]}}]))
    base = ["perceive", "--no-progress", "--queries", str(qf), "--models", str(tmp_path / "models"), "--stride", "2"]
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "o"), "--stop-width", "0.5", "--stop-batch", "4"])
    assert r.exit_code == 0, r.output
    lo, hi = bounds.betting_cs(np.zeros(n_max), 0.05)
    n, l, h_ = bounds.stopping_time(lo, hi, 0.5)
    assert 0 < n < n_max
    rec = json.loads((tmp_path / "o" / "manifest.json").read_text())["queries"]["a"]["stop"]
    assert (rec["n"], rec["reached"], rec["lo"], rec["hi"]) == (n, True, l, h_)
    assert rec["generated"] == math.ceil(n / 4) * 4 <= n_max
    with np.load(tmp_path / "o" / "a" / "lift.npz") as z:
        assert z["points"].shape[0] == n and not detection_indicators(z["points"], OBJ).any()
        assert int(z["stop_n"]) == n
    with np.load(tmp_path / "o" / "a" / "outpaint.npz") as z:
        assert np.array_equal(z["images"], np.load(tmp_path / "im.npy")[:n])
    assert f"1/1 queries stopped early, {n} samples kept, {rec['generated']} generated" in r.output
    # a resumed run with another rule is refused, naming the setting
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "o"), "--stop-width", "0.4", "--stop-batch", "4"])
    assert r.exit_code == 2 and "settings.stop" in r.output
    # options named: --voxel is gone (perceive's was the cloud's downsampling voxel), rule options need the rule
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "p"), "--voxel", "0.05"])
    assert r.exit_code == 2 and "--voxel" in r.output and "--cloud-voxel" in r.output
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "p"), "--stop-batch", "4"])
    assert r.exit_code == 2 and "--stop-batch" in r.output and "--stop-width" in r.output
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "p"), "--stop-width", "2"])
    assert r.exit_code == 2 and "--stop-width" in r.output
    assert not (tmp_path / "p").exists()
