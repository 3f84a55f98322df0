"""Misspecified and continuation samplers, and the metric-validity study's pieces."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mdjax.sources import SOURCES
from mdjax.synthdoor import continuation as C
from mdjax.synthdoor import generator as G
from mdjax.synthdoor import layout as L
from mdjax.synthdoor import misspecified as M
from mdjax.synthdoor import validity as VA
from mdjax.synthdoor.prior import prior_matrix
from mdjax.synthdoor.sampler import load_benchmark
from mdjax.vocab import DEFAULT_VOCAB as V


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    d = tmp_path_factory.mktemp("sd3")
    G.write_benchmark(d, contexts=3, seed=1, config=G.GeneratorConfig(width=96, height=80), progress=False)
    return load_benchmark(d)


def test_shuffled_table_is_a_columnwise_derangement():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = M.derangement(7, rng)
        assert sorted(p.tolist()) == list(range(7)) and all(p[i] != i for i in range(7))
    pi, alt = prior_matrix(), M.shuffled_table()
    np.testing.assert_allclose(np.sort(alt, 0), np.sort(pi, 0))
    assert not np.allclose(alt, pi)
    np.testing.assert_array_equal(M.shuffled_table(), alt)  # seeded
    np.testing.assert_allclose(M.mixture_table(0.0), pi)
    np.testing.assert_allclose(M.mixture_table(1.0), alt)
    np.testing.assert_allclose(M.mixture_table(0.25), 0.75 * pi + 0.25 * alt)
    for bad in (-0.1, 1.5, "x", None):
        with pytest.raises(ValueError, match="lam"):
            M.mixture_table(bad)
    assert M.source_label(0.25) == "misspecified(0.25)"


def test_lambda_zero_is_the_room_prior(bench):
    tasks, ctx = bench
    t = tasks[0]
    a = SOURCES.worlds("misspecified", t, ctx[t.context], 3, np.random.default_rng(5), lam=0.0)
    b = SOURCES.worlds("room_prior", t, ctx[t.context], 3, np.random.default_rng(5))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = SOURCES.worlds("misspecified", t, ctx[t.context], 3, np.random.default_rng(5), lam=1.0)
    assert any(len(x) != len(y) or not np.array_equal(x, y) for x, y in zip(a, c))


def test_wall_prob_controls_wall_placement():
    shell = L.Shell(6.0, 5.0, 2.6, 0.1, (0.5, 1.4, 2.1))
    pi = np.ones((10, 5)) * 0.9
    rng = np.random.default_rng(2)
    walls0 = [i.wall for _ in range(20) for i in L.sample_layout(shell, "kitchen", rng, prior=pi, wall_prob=0.0)]
    assert walls0 and all(w is None for w in walls0)
    walls1 = [(i.name, i.wall) for _ in range(20) for i in L.sample_layout(shell, "kitchen", rng, prior=pi)]
    assert all(w is not None for n, w in walls1 if n in L.WALL_CLASSES and n != "tv")
    with pytest.raises(ValueError, match="wall_prob"):
        L.sample_layout(shell, "kitchen", rng, prior=pi, wall_prob=2.0)


def test_visible_instances_and_continuation():
    rng = np.random.default_rng(0)
    chair, table = V.label_of("chair"), V.label_of("table")
    a = np.c_[rng.uniform([1.0, 1.0, 0.0], [1.4, 1.3, 0.9], (200, 3)), np.full(200, chair)]
    b = np.c_[rng.uniform([3.0, 1.0, 0.0], [3.3, 1.2, 0.9], (200, 3)), np.full(200, chair)]
    c = np.c_[rng.uniform([2.0, 2.0, 0.7], [2.1, 2.1, 0.75], (5, 3)), np.full(5, table)]  # too few: noise
    got = C.visible_instances(np.concatenate([a, b, c]).astype(np.float32))
    assert [lab for lab, _ in got] == [chair, chair]
    boxes = sorted((tuple(np.round(bx, 6)) for _, bx in got))
    ref = sorted(tuple(np.round(np.r_[p[:, :3].min(0), p[:, :3].max(0)], 6)) for p in (a, b))
    np.testing.assert_allclose(boxes, ref, atol=1e-5)
    box = np.array([1.0, 1.0, 0.0, 1.2, 1.1, 0.9])
    for side in ("left", "right"):
        for _ in range(20):
            g = C.continue_box(box, chair, side, rng)
            assert (g[:3] <= box[:3] + 1e-12).all() and (g[3:] >= box[3:] - 1e-12).all()  # keeps what was seen
            assert (g[0] == box[0]) if side == "right" else (g[3] == box[3])  # grows towards the completion side
            assert g[1] == box[1] and g[3] - g[0] <= max(0.6, 0.2) + 1e-9


def test_continuation_source_runs(bench):
    tasks, ctx = bench
    t = tasks[0]
    ws = SOURCES.worlds("continuation", t, ctx[t.context], 2, np.random.default_rng(1))
    assert len(ws) == 2 and all(w.shape[1] == 4 and (w[:, 3] == t.label).any() for w in ws)


def test_study_helpers_against_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(100):
        a, b = np.sort(rng.uniform(0, 3, (2, 2, 3)), 1).reshape(2, 6)
        a, b = np.r_[a[:3], a[3:]], np.r_[b[:3], b[3:]]
        a = np.r_[np.minimum(a[:3], a[3:]), np.maximum(a[:3], a[3:])]
        b = np.r_[np.minimum(b[:3], b[3:]), np.maximum(b[:3], b[3:])]
        g = np.linspace(0, 1, 9)
        pa = np.array(list(itertools.product(*[a[i] + g * (a[i + 3] - a[i]) for i in range(3)])))
        pb = np.array(list(itertools.product(*[b[i] + g * (b[i + 3] - b[i]) for i in range(3)])))
        brute = np.linalg.norm(pa[:, None] - pb[None], axis=-1).min()
        assert VA.box_gap(a, b) <= brute + 1e-9 and brute - VA.box_gap(a, b) < 0.5
    x = np.array([[1, 0] + [0] * 8, [1, 0] + [0] * 8, [0] * 10], bool)
    y = np.array([[0] * 10, [0] * 10], bool)
    assert VA.presence_tv(x, y) == pytest.approx(0.5 * (abs(2 / 3 - 0) + abs(1 / 3 - 1)))
    assert VA.hoeffding_eps(100, 0.05) == pytest.approx(np.sqrt(np.log(40) / 200))
    c = rng.normal(size=(5, 3))
    gt = np.zeros(3)
    e = np.mean([np.linalg.norm(ci) for ci in c]) - sum(np.linalg.norm(ci - cj) for ci in c for cj in c) / 50
    assert VA.energy(np.r_[c, np.full((2, 3), np.nan)], gt) == pytest.approx(e)
    assert np.isnan(VA.energy(np.full((2, 3), np.nan), gt))


def test_reference_draws_condition_on_the_observed_classes(bench):
    tasks, ctx = bench
    rec = ctx[tasks[0].context]
    r = VA.reference_draws(rec, 5, np.random.default_rng(0), max_attempts=5000)
    assert r["accepted"] == 5 and r["attempts"] >= 5
    want = sorted({i["label"] for i in rec["instances"] if i["name"] in set(V.names[1:11])
                   and i["split"] == "partially_in_crop"})
    assert r["observed_classes"] == want
    K, pose, crop = (np.asarray(rec["camera"]["K"]), np.asarray(rec["camera"]["cam_to_world"]),
                     np.asarray(rec["crop"]))
    for draw in r["hidden"]:  # an accepted draw contributes only what is not in the crop
        assert all(G.visibility_split(b, K, pose, crop) == "not_in_crop" for _, b in draw)


def test_composition_counts_match_the_files(bench, tmp_path):
    from mdjax.synthdoor import composition as CO

    tasks, _ = bench
    d = tmp_path / "c"
    _, ctx = bench  # the fixture's directory, through a context record
    bench_dir = next(iter(ctx.values()))["bench_dir"]
    files = CO.write_composition(bench_dir, d)
    comp = CO.composition(CO.read_queries(bench_dir))
    assert comp["total"]["instances"] == len(tasks)
    for room, row in comp["by_room"].items():  # brute force from the tasks
        assert row["instances"] == sum(t.room == room for t in tasks)
        assert row["partially_in_crop"] == sum(t.room == room and t.split == "partially_in_crop" for t in tasks)
    for obj, row in comp["by_object"].items():
        assert row["queries"] == 3 and row["instances"] == sum(t.object == obj for t in tasks)
    assert comp["matterdoor"]["kitchen"] == {"contexts": 18, "queries": 180, "gt_queries": 41, "instances": 56}
    assert "| kitchen |" in open(files["table"]).read()


def test_continuation_draws_keep_the_observed_instances(bench):
    tasks, ctx = bench
    rec = ctx[tasks[0].context]
    seen = C.visible_instances(rec["visible_points"])
    draws = VA.continuation_draws(rec, tasks[0].object, 2, np.random.default_rng(0), conditioned=False)
    assert len(draws) == 2
    for draw in draws:  # every observed instance is continued: some box of its class contains it
        for lab, b in seen:
            assert any(lb == lab and (bb[:3] <= b[:3] + 1e-9).all() and (bb[3:] >= b[3:] - 1e-9).all()
                       for lb, bb in draw)


def test_sweep_sources_equal_the_parametrised_source(bench):
    """misspecified_025 … misspecified_100 are the parametrised source at that λ, bit for bit."""
    tasks, ctx = bench
    t = tasks[0]
    for lam in M.LAMBDAS[1:]:
        name = M.sweep_name(lam)
        assert name in SOURCES.names()
        a = SOURCES.worlds(name, t, ctx[t.context], 2, np.random.default_rng(7))
        b = SOURCES.worlds("misspecified", t, ctx[t.context], 2, np.random.default_rng(7), lam=lam)
        assert len(a) == len(b) == 2 and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert M.sweep_name(0.25) == "misspecified_025" and M.sweep_name(1) == "misspecified_100"
