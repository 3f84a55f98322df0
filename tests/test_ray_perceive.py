"""``perceive --ray``: the staged runner on a local Ray instance (2 CPUs), against runs without Ray.

Tiny random-config SegFormer / DepthPro (the planted models of test_model_backends, saved with
``save_pretrained``) on provided images. References: the same queries run by
:func:`perception.runner.run_shard` in this process, without Ray — every stage output of every query
must be equal. Fault: a backend wrapper that ``os._exit``s its worker process on one query's segment
stage, once (a marker file on disk), mid-shard; the run must still complete, and a log written
through files must show every (query, stage) finished exactly once and never started again after it
finished, and every stage model loaded at most once per worker process.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ray = pytest.importorskip("ray", reason="the Ray runner needs ray (the 'ray' extra)")
pytest.importorskip("transformers", reason="model backends need transformers (the 'perception' extra)")

from test_model_backends import planted_depthpro, planted_segformer  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from mdjax.cli import app  # noqa: E402
from perception.chain import LiftSettings  # noqa: E402
from perception.cli import ProvidedImages  # noqa: E402
from perception.depth import DepthProEstimator  # noqa: E402
from perception.distributed import Shard, run_shards  # noqa: E402
from perception.runner import LiftStage, Query, run_shard  # noqa: E402
from perception.segment import SegFormerSegmenter  # noqa: E402

H, W, FX = 32, 40, 40.0
IDS = ["q0", "q1", "q2"]


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance with 2 CPUs; workers can import this module (tests/ on their path)."""
    here = str(Path(__file__).resolve().parent)
    path = os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path, "HF_HUB_OFFLINE": "1"}})
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray_inputs")
    planted_segformer().save_pretrained(root / "models" / "segment")
    planted_depthpro(0.5).save_pretrained(root / "models" / "depth")
    rng = np.random.default_rng(0)
    items = []
    for i, qid in enumerate(IDS):
        np.save(root / f"{qid}.npy", rng.integers(0, 256, (2, H, W, 3), dtype=np.uint8))
        items.append({"id": qid, "object": "tv", "room": "bedroom", "num_samples": 2,
                      "extra": {"images": f"{qid}.npy", "intrinsics": [FX, FX, (W - 1) / 2, (H - 1) / 2]}})
    (root / "queries.json").write_text(json.dumps(items))
    return root


def stages(root):
    return [ProvidedImages(root), SegFormerSegmenter(root / "models" / "segment"),
            DepthProEstimator(root / "models" / "depth"), LiftStage(LiftSettings(pixel_stride=2, voxel_size=0.0))]


class Logged:
    """Wraps a backend: appends ``start``/``done``/``load`` lines (with the pid) to a log file, and kills its
    own process (``os._exit``) on the run of ``crash`` = (query id, stage) while ``marker`` does not exist."""

    def __init__(self, inner, log, marker=None, crash=None):
        self.inner, self.name, self.log, self.marker, self.crash = inner, inner.name, str(log), marker, crash

    @property
    def shared_outputs(self):
        return getattr(self.inner, "shared_outputs", ())

    def _write(self, *words):
        with open(self.log, "a") as fh:
            fh.write(" ".join(map(str, words)) + "\n")

    def config(self):
        return self.inner.config()

    def load(self):
        self._write("load", self.name, os.getpid())
        self.inner.load()

    def release(self):
        self.inner.release()

    def run(self, q, inputs):
        self._write("start", q.id, self.name, os.getpid())
        if (q.id, self.name) == self.crash and not Path(self.marker).exists():
            Path(self.marker).write_text(str(os.getpid()))
            os._exit(1)  # the worker dies mid-shard: no exception, no cleanup
        out = self.inner.run(q, inputs)
        self._write("done", q.id, self.name, os.getpid())
        return out


def read_queries(root):
    return [Query.from_dict(d) for d in json.loads((root / "queries.json").read_text())]


def same_outputs(a: Path, b: Path, ids, names):
    for qid in ids:
        assert sorted(p.name for p in (a / qid).iterdir()) == sorted(f"{n}.npz" for n in names)
        for n in names:
            with np.load(a / qid / f"{n}.npz") as x, np.load(b / qid / f"{n}.npz") as y:
                assert sorted(x.files) == sorted(y.files)
                for k in x.files:
                    assert np.array_equal(x[k], y[k]), (qid, n, k)


def test_a_worker_killed_mid_shard_is_restarted_and_nothing_is_lost_or_repeated(tmp_path, local_ray, inputs):
    qs = read_queries(inputs)
    names = [s.name for s in stages(inputs)]
    run_shard(qs, tmp_path / "local", stages(inputs), progress=False)  # the reference: no Ray
    log, marker = tmp_path / "calls.log", tmp_path / "killed"
    wrapped = [Logged(s, log, marker, crash=("q1", "segment")) for s in stages(inputs)]
    # two shards: [q0, q1] (the kill comes after q0's segment output is written) and [q2]
    shards = [Shard("a", tmp_path / "ray" / "a", qs[:2]), Shard("b", tmp_path / "ray" / "b", qs[2:])]
    ms = run_shards(shards, wrapped, address="auto", workers=2, max_retries=2, progress=False)
    assert marker.exists()  # the worker really died
    assert all(m["queries"][q]["status"] == "complete" for m in ms.values() for q in m["queries"])
    same_outputs(tmp_path / "ray" / "a", tmp_path / "local", ["q0", "q1"], names)
    same_outputs(tmp_path / "ray" / "b", tmp_path / "local", ["q2"], names)
    lines = [ln.split() for ln in log.read_text().splitlines()]
    done = [(w[1], w[2]) for w in lines if w[0] == "done"]
    assert sorted(done) == sorted((q, n) for q in IDS for n in names)  # each exactly once
    for q, n in done:  # never started again once finished
        i_done = next(i for i, w in enumerate(lines) if w[:3] == ["done", q, n])
        assert not any(w[:3] == ["start", q, n] for w in lines[i_done + 1:])
    starts = [(w[1], w[2]) for w in lines if w[0] == "start"]
    assert starts.count(("q1", "segment")) == 2 and len(starts) == len(done) + 1  # only the killed run repeated
    loads = [(w[1], w[2]) for w in lines if w[0] == "load"]
    assert len(loads) == len(set(loads))  # each model loaded at most once per worker process
    pids = {w[-1] for w in lines}
    assert marker.read_text() in pids and len(pids) >= 2  # the restarted worker is another process


def test_perceive_cli_with_ray_auto_equals_the_run_without_ray_and_resumes(tmp_path, local_ray, inputs):
    qf = inputs / "queries.json"
    common = ["perceive", "--no-progress", "--queries", str(qf), "--models", str(inputs / "models"),
              "--stride", "2", "--cloud-voxel", "0"]
    r = CliRunner().invoke(app, [*common, "--out", str(tmp_path / "local")])
    assert r.exit_code == 0, r.output
    out = tmp_path / "ray"
    r = CliRunner().invoke(app, [*common, "--out", str(out), "--ray", "auto", "--shard-size", "2"])
    assert r.exit_code == 0, r.output
    assert "3/3 queries complete, 0 rejected by the gate, in 2 Ray shards" in r.output
    index = json.loads((out / "shards.json").read_text())
    assert index["shards"] == {"shard-00000": ["q0", "q1"], "shard-00001": ["q2"]}
    assert {q: e["shard"] for q, e in index["queries"].items()} == {"q0": "shard-00000", "q1": "shard-00000",
                                                                     "q2": "shard-00001"}
    names = ["outpaint", "segment", "depth", "lift"]
    same_outputs(out / "shard-00000", tmp_path / "local", ["q0", "q1"], names)
    same_outputs(out / "shard-00001", tmp_path / "local", ["q2"], names)
    local = json.loads((tmp_path / "local" / "manifest.json").read_text())
    shard0 = json.loads((out / "shard-00000" / "manifest.json").read_text())
    assert shard0["settings_hash"] == local["settings_hash"]  # the same settings as without Ray
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")}
    r = CliRunner().invoke(app, [*common, "--out", str(out), "--ray", "auto", "--shard-size", "2"])
    assert r.exit_code == 0, r.output
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")} == before  # resumed: nothing recomputed
    # refusals, named, before any work
    r = CliRunner().invoke(app, [*common, "--out", str(out), "--ray", "auto", "--shard-size", "3"])
    assert r.exit_code == 2 and "--shard-size" in r.output
    r = CliRunner().invoke(app, [*common, "--out", str(out)])
    assert r.exit_code == 2 and "--ray" in r.output and "Ray shards" in r.output
    r = CliRunner().invoke(app, [*common, "--out", str(tmp_path / "local"), "--ray", "auto"])
    assert r.exit_code == 2 and "without Ray" in r.output
    r = CliRunner().invoke(app, [*common, "--out", str(tmp_path / "x"), "--shard-size", "2"])
    assert r.exit_code == 2 and "--shard-size" in r.output and "--ray" in r.output


def test_ray_is_not_imported_without_ray(tmp_path):
    import subprocess

    code = ("import sys; from mdjax.cli import app; import perception.cli, perception.runner, mdjax.cli_plan; "
            "print('ray' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.stdout.strip() == "False"


def test_ray_with_the_stop_rule_equals_the_run_without_ray(tmp_path, local_ray):
    """Planted detection backends of test_perceive_stop, with --stop-width's rule, on Ray vs in-process."""
    import test_perceive_stop as ps

    from perception.runner import StopRule

    rule = StopRule(0.3, batch=5)
    qs = ps.queries(60)
    local = run_shard(qs, tmp_path / "local", ps.stages(), progress=False, stop=rule)
    shards = [Shard(q.id, tmp_path / "ray" / q.id, [q]) for q in qs]
    ms = run_shards(shards, ps.stages(), address="auto", workers=2, progress=False, stop=rule)
    for q in qs:
        assert ms[q.id]["queries"][q.id]["stop"] == local["queries"][q.id]["stop"]
        same_outputs(tmp_path / "ray" / q.id, tmp_path / "local", [q.id], ["gate", "outpaint", "lift"])


def test_bad_ray_arguments_are_named_before_ray_starts(tmp_path, inputs):
    qs = [Query("a", "tv", "office", num_samples=1)]
    sh = [Shard("a", tmp_path / "a", qs)]
    for kw, field in (({"workers": 0}, "--ray-workers"), ({"max_retries": -1}, "--ray-retries"),
                      ({"num_gpus": -1.0}, "--ray-gpus"), ({"address": ""}, "--ray")):
        with pytest.raises(ValueError, match=field):
            run_shards(sh, [], **kw)
    with pytest.raises(ValueError, match="unique names"):
        run_shards(sh * 2, [])
    assert not (tmp_path / "a").exists()
    for flag, v in (("--ray-workers", "0"), ("--ray-retries", "-1"), ("--ray-gpus", "-1")):
        r = CliRunner().invoke(app, ["perceive", "--no-progress", "--queries", str(inputs / "queries.json"),
                                     "--models", str(inputs / "models"), "--out", str(tmp_path / "o"),
                                     "--ray", "auto", flag, v])
        assert r.exit_code == 2 and flag in r.output, r.output
    assert not (tmp_path / "o").exists()
