"""SynthDoor samplers: valid worlds, fused visible geometry, conditioned placement, noisy-oracle
statistics, and an end-to-end smoke through mdjax.generative.evaluate_gen."""

from __future__ import annotations

import numpy as np
import pytest

from mdjax import baselines
from mdjax.generative import GenConfig, evaluate_gen
from mdjax.io import load_worlds
from mdjax.sources import SOURCES
from mdjax.synthdoor import generator as G
from mdjax.synthdoor import layout as L
from mdjax.synthdoor import sample as SB
from mdjax.synthdoor import sampler as S
from mdjax.worlds import Worlds

CFG = G.GeneratorConfig(width=160, height=128)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    d = tmp_path_factory.mktemp("synthdoor")
    G.write_benchmark(d, contexts=4, seed=1, config=CFG, progress=False)
    return d


@pytest.fixture(scope="module")
def loaded(bench):
    return S.load_benchmark(bench)


def _rows(a):
    return {tuple(r) for r in np.asarray(a, np.float32).tolist()}


@pytest.mark.parametrize("method", [n for n in SOURCES.names() if SOURCES.get(n).fuse_visible])
def test_worlds_valid_with_visible_fused(bench, loaded, method):
    tasks, contexts = loaded
    points, ids = SB.sample_benchmark(bench, method, num_samples=3, seed=0, progress=False)
    assert points.shape[:2] == (len(tasks), 3) and points.dtype == np.float32
    Worlds.from_numpy(points)  # mdjax validation
    assert ids == [t.task_id for t in tasks]
    for t, task in enumerate(tasks):
        vis = _rows(G.voxel_dedup(contexts[task.task_id.split("_")[0]]["visible_points"], S.VISIBLE_VOXEL))
        for n in range(3):
            w = points[t, n]
            assert vis <= _rows(w[w[:, 3] != -1])


def test_sampler_deterministic_and_file(bench, tmp_path):
    a, _ = SB.sample_benchmark(bench, "room_prior", num_samples=2, seed=4, progress=False)
    b, _ = SB.sample_benchmark(bench, "room_prior", num_samples=2, seed=4, progress=False)
    np.testing.assert_array_equal(a, b)
    info = SB.write_samples(bench, "noisy_oracle", tmp_path / "w.npz", num_samples=2, max_points=12288, progress=False)
    w, ids, _ = load_worlds(tmp_path / "w.npz")
    assert w.points.shape[2] == 12288 and info["shape"][1] == 2 and len(ids) == w.points.shape[0]


def test_target_conditioned_in_hidden_part(loaded):
    tasks, contexts = loaded
    rng = np.random.default_rng(0)
    hits = total = 0
    for task in tasks[:6]:
        rec = contexts[task.task_id.split("_")[0]]
        for _ in range(10):
            pts, instances, west, shell = S.room_prior_sample(rec, task.object, rng)
            cam = np.asarray(rec["camera"]["cam_to_world"])[:2, 3] - [west, 0.0]
            hidden = G.hidden_polygon(shell, rec["side"], cam)
            targets = [i for i in instances if i.name == task.object]
            total += 1
            if targets:
                hits += 1
                fp = L.footprint(targets[0].parts)
                corners = np.array([[fp[0], fp[1]], [fp[2], fp[1]], [fp[2], fp[3]], [fp[0], fp[3]]])
                assert S.in_polygon(corners, hidden, margin=1e-6).all()
            # every hypothesised object lies in the hidden part
            for inst in instances:
                c = L.footprint(inst.parts)
                assert S.in_polygon(np.array([[c[0], c[1]], [c[2], c[3]]]), hidden, margin=1e-6).all()
            lab = task.label
            assert (np.any(pts[:, 3] == lab)) == bool(targets)
    assert hits / total >= 0.8


def test_room_posterior_from_visible(loaded):
    _, contexts = loaded
    for rec in contexts.values():
        seen = S.seen_classes(rec["visible_points"])
        assert seen.shape == (10,)


def test_noisy_oracle_statistics(loaded):
    _, contexts = loaded
    rec = next(iter(contexts.values()))
    inst = S.gt_instances(rec)
    shell = S.shell_of(rec)
    miss, jitter, n = 0.25, 0.4, 4000
    keep, offset, layouts = S.noisy_oracle_layouts(inst, shell, n, np.random.default_rng(7), miss=miss, jitter=jitter)
    k = len(inst)
    rate = 1 - keep.mean()
    assert abs(rate - miss) < 4 * np.sqrt(miss * (1 - miss) / (n * k))
    sd = offset.reshape(-1, 2).std(0)
    se = jitter / np.sqrt(2 * n * k)
    assert np.all(np.abs(sd - jitter) < 5 * se)
    assert np.all(np.abs(offset.reshape(-1, 2).mean(0)) < 5 * jitter / np.sqrt(n * k))
    assert [len(lay) for lay in layouts] == keep.sum(1).tolist()
    for lay in layouts[:50]:
        for i in lay:
            b = i.box
            assert b[0] >= -1e-9 and b[1] >= -1e-9 and b[3] <= shell.width + 1e-9 and b[4] <= shell.depth + 1e-9
    with pytest.raises(ValueError, match="miss"):
        S.noisy_oracle_layouts(inst, shell, 2, np.random.default_rng(0), miss=1.0)


def test_end_to_end_smoke(bench, loaded):
    tasks, _ = loaded
    cfg = GenConfig(ks=(1, 2, 4), taus=(0.5, 1.0), chamfer="none", task_batch=4)
    pts, ids = SB.sample_benchmark(bench, "room_prior", num_samples=4, progress=False)
    rep = evaluate_gen(tasks, Worlds.from_numpy(pts), task_ids=ids, config=cfg, progress=False)
    agg = rep["aggregate"]
    assert 0.0 <= agg["p_det"] <= 1.0 and agg["num_tasks"] == len(tasks)
    # the room prior forces the target into the hidden part: it is detected in most samples
    assert agg["p_det"] > 0.5
    oracle = [baselines.gt_oracle(t, num_samples=4) for t in tasks]
    m = max(o.shape[1] for o in oracle)
    from mdjax.worlds import pad_clouds

    op = np.stack([pad_clouds(list(o), m) for o in oracle])
    orep = evaluate_gen(tasks, Worlds.from_numpy(op), task_ids=[t.task_id for t in tasks], config=cfg, progress=False)
    agg = orep["aggregate"]
    assert np.allclose(np.asarray(agg["mOPR"]), 1.0) and np.allclose(np.asarray(agg["bOPR"]), 1.0)
    assert agg["p_det"] == 1.0 and agg["energy"] == pytest.approx(0.0, abs=1e-6)  # GT instances = GT boxes


@pytest.mark.parametrize("kw, field", [(dict(method="gan"), "method"), (dict(num_samples=0), "num_samples")])
def test_bad_input(bench, kw, field):
    args = dict(method="room_prior", num_samples=1, progress=False)
    args.update(kw)
    with pytest.raises(ValueError, match=field):
        SB.sample_benchmark(bench, **args)
    with pytest.raises(ValueError, match="bench"):
        S.load_benchmark(bench / "nope")
