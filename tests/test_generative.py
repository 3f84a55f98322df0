"""End-to-end generative evaluation: contract, ceilings, invariances, bad input, registry."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from mdjax import Worlds
from mdjax.example import make_example
from mdjax.generative import GenConfig, evaluate_gen
from mdjax.registry import METRICS, MetricRegistry, TaskContext
from mdjax.worlds import pad_clouds

CFG = GenConfig(ks=(1, 2, 4, 6), taus=(0.25, 0.5, 1.0), task_batch=2)


@pytest.fixture(scope="module")
def example():
    tasks, points, ids = make_example(num_tasks=3, num_worlds=6, seed=1, density=25.0)
    return tasks, points, ids


@pytest.fixture(scope="module")
def result(example):
    tasks, points, ids = example
    return evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=CFG, progress=False)


def test_report_contract(result, example):
    tasks, points, ids = example
    assert result["K"] == [1, 2, 4, 6] and result["tau"] == [0.25, 0.5, 1.0]
    agg = result["aggregate"]
    for key in ("p_det", "mOPR", "bOPR", "energy", "chamfer", "chamfer_min"):
        assert key in agg
    assert np.asarray(agg["mOPR"]).shape == (4, 3) and np.asarray(agg["bOPR"]).shape == (4, 3)
    assert set(result["tasks"]) == set(ids)
    for tid, t in result["tasks"].items():
        assert len(t["d"]) == points.shape[1]
        for key in ("p_det", "d", "energy", "chamfer", "chamfer_min"):
            assert key in t
    json.dumps(result, allow_nan=False)  # strictly valid JSON: undefined values are null


def test_matches_independent_loops(result, example):
    """p_det, d-based OPR and Chamfer recomputed with numpy/scipy loops in the test."""
    tasks, points, ids = example
    t_n = len(tasks)
    ks, taus = CFG.ks, CFG.taus
    mopr = np.zeros((len(ks), len(taus)))
    for ti, task in enumerate(tasks):
        tr = result["tasks"][task.task_id]
        lab = np.round(points[ti, ..., 3]).astype(int)
        det = (lab == task.label).any(axis=1)
        assert tr["p_det"] == pytest.approx(det.mean())
        d = np.array([np.inf if v is None else v for v in tr["d"]])
        assert np.all(np.isinf(d) == ~det)
        for a, k in enumerate(ks):
            for c, tau in enumerate(taus):
                mopr[a, c] += np.mean(d[:k] <= tau) / t_n
        cds = []
        gt = task.gt_points[:, :3]
        for i in range(points.shape[1]):
            x = points[ti, i][lab[i] >= 0, :3]
            cds.append(cKDTree(gt).query(x)[0].mean() + cKDTree(x).query(gt)[0].mean())
        assert tr["chamfer"] == pytest.approx(np.mean(cds), rel=1e-4)
        assert tr["chamfer_min"] == pytest.approx(np.min(cds), rel=1e-4)
    np.testing.assert_allclose(result["aggregate"]["mOPR"], mopr, atol=1e-6)


def test_oracle_scores_the_ceiling_and_no_generation_the_floor():
    # dense enough that each object is one 26-connected instance at the 0.10 m voxel
    tasks, points, ids = make_example(num_tasks=2, num_worlds=1, seed=1, density=400.0)
    n = 2
    m = max(t.gt_points.shape[0] for t in tasks)
    oracle = np.stack([pad_clouds([t.gt_points] * n, m) for t in tasks])
    r = evaluate_gen(tasks, Worlds.from_numpy(oracle), task_ids=ids, config=dataclasses.replace(CFG, ks=(1, 2)),
                     progress=False)
    agg = r["aggregate"]
    assert agg["p_det"] == 1.0 and np.all(np.asarray(agg["mOPR"]) == 1) and np.all(np.asarray(agg["bOPR"]) == 1)
    assert agg["chamfer"] == pytest.approx(0.0, abs=1e-6) and agg["energy"] == pytest.approx(0.0, abs=1e-5)
    empty = np.zeros((len(tasks), n, 8, 4), np.float32)
    empty[..., 3] = -1  # all-padding worlds are valid: nothing detected
    r0 = evaluate_gen(tasks, Worlds.from_numpy(empty), task_ids=ids, config=dataclasses.replace(CFG, ks=(1, 2)),
                      progress=False)
    a0 = r0["aggregate"]
    assert a0["p_det"] == 0.0 and np.all(np.asarray(a0["bOPR"]) == 0)
    assert a0["energy"] is None and a0["chamfer"] is None  # undefined, never 0
    assert all(v is None for t in r0["tasks"].values() for v in t["d"])


def test_padding_chunking_and_world_permutation_invariance(example, result):
    tasks, points, ids = example
    padded = np.concatenate([points, np.tile(np.array([0, 0, 0, -1], np.float32), points.shape[:2] + (300, 1))], 2)
    r_pad = evaluate_gen(tasks, Worlds.from_numpy(padded), task_ids=ids,
                         config=dataclasses.replace(CFG, task_batch=3), progress=False)
    for key in ("p_det", "mOPR", "bOPR", "energy", "chamfer", "chamfer_min", "D_sem"):
        np.testing.assert_allclose(r_pad["aggregate"][key], result["aggregate"][key], rtol=1e-5)
    rng = np.random.default_rng(0)
    perm = rng.permutation(points.shape[1])
    r_perm = evaluate_gen(tasks, Worlds.from_numpy(points[:, perm]), task_ids=ids, config=CFG, progress=False)
    for key in ("p_det", "energy", "chamfer", "chamfer_min", "D_sem"):  # order-free metrics
        np.testing.assert_allclose(r_perm["aggregate"][key], result["aggregate"][key], rtol=1e-5)
    # bOPR at K = N does not depend on the order either
    np.testing.assert_allclose(r_perm["aggregate"]["bOPR"][-1], result["aggregate"]["bOPR"][-1])


def test_task_order_follows_the_worlds_file(example, result):
    tasks, points, ids = example
    r = evaluate_gen(list(reversed(tasks)), Worlds.from_numpy(points), task_ids=ids, config=CFG, progress=False)
    assert r["tasks"] == result["tasks"]


@pytest.mark.parametrize("cfg,match", [
    (GenConfig(ks=(1, 7)), "K"),
    (GenConfig(ks=(0,)), "K"),
    (GenConfig(ks=(1,), taus=(-0.1,)), "tau"),
    (GenConfig(ks=(1,), delta=1.5), "delta"),
    (GenConfig(ks=(1,), chamfer="fast"), "chamfer"),
])
def test_bad_settings_raise_before_any_work(example, cfg, match):
    tasks, points, ids = example
    with pytest.raises(ValueError, match=match):
        evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=cfg, progress=False)


def test_task_id_mismatch_is_named(example):
    tasks, points, ids = example
    with pytest.raises(ValueError, match="task_ids"):
        evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=["x", "y", "z"], config=CFG, progress=False)


def test_registered_metric_appears_with_interval_and_sweep(example):
    """The README's worked example of a user metric."""
    tasks, points, ids = example
    registry = MetricRegistry(tuple(METRICS))

    @registry.register("target_high", reduction="mean", indicator=True, direction="higher")
    def target_high(points, task: TaskContext):
        """1[some target point lies above 0.5 m]."""
        lab = jnp.round(points[:, 3]).astype(jnp.int32)
        return jnp.any((lab == task.label) & (points[:, 2] > 0.5))

    r = evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=CFG, registry=registry, progress=False)
    m = r["aggregate"]["metrics"]["target_high"]
    ref = np.mean([[(points[t, i][np.round(points[t, i, :, 3]) == tasks[t].label, 2] > 0.5).any()
                    for i in range(points.shape[1])] for t in range(len(tasks))])
    assert m["value"] == pytest.approx(ref)
    assert m["interval"]["lo"] <= m["value"] <= m["interval"]["hi"]
    assert len(m["by_K"]) == len(CFG.ks)
    for tid in ids:
        assert "interval" in r["tasks"][tid]["metrics"]["target_high"]
    with pytest.raises(ValueError, match="already registered"):
        registry.register("target_high")(target_high)


def test_second_evaluation_with_the_same_shapes_does_not_recompile(example):
    from mdjax import generative

    tasks, points, ids = example
    evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=CFG, progress=False)
    sizes = (generative._placement._cache_size(), generative._summaries._cache_size())
    shifted = points.copy()
    shifted[..., :2] += np.where(shifted[..., 3:4] >= 0, 0.01, 0.0)[..., 0:1]
    evaluate_gen(tasks, Worlds.from_numpy(shifted), task_ids=ids, config=CFG, progress=False)
    assert (generative._placement._cache_size(), generative._summaries._cache_size()) == sizes
