"""The compiled host twin of the placement (:mod:`mdjax_kernels.instances_numba`) against the jitted
kernel (:func:`mdjax.generative._placement`, i.e. :func:`mdjax_kernels.instances.placement_batch`), bit
for bit in every :class:`~mdjax_kernels.instances.Placement` field (NaN centres and the sign of zero
included): seeded random blocks (several instances, touching and diagonal voxels, points on voxel
boundaries, negative coordinates, empty and one-point worlds, other labels and padding between the
targets, masked GT boxes), hypothesis worlds on a half-voxel lattice, planted ties (the centre distance
and the slot labels decide, also where the kernel's hash grid wraps and its losers relabel a component,
packed and unpacked tables), the FMA order of the kernel's sums, real scans and the benchmark rooms;
the same aliasing, blocks and size growth in :class:`mdjax.generative._Buffers`; and the end-to-end
statistics of :func:`mdjax.generative.per_sample_statistics` with either backend."""

from __future__ import annotations

import dataclasses
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import mdjax.generative as G
from mdjax_kernels.instances import DEFAULT_GRID, Placement
from tests.conftest import ROOT, shared_data

pytest.importorskip("numba")
from mdjax_kernels import instances_numba as IN  # noqa: E402

VOXEL = 0.1


def sizes(targets, grid=None, losers=None):
    """The hash grid and loser slots of a block (by default the first ones of its capacity)."""
    return grid or G._grid_for(targets.shape[1]), losers or G.LOSER_SLOTS


def kernel(targets, label, boxes, mask, *, grid=None, losers=None) -> Placement:
    """The jitted kernel on a block."""
    g, l = sizes(targets, grid, losers)
    out = G._placement(targets, label, boxes, mask, jnp.float32(VOXEL), grid=g, losers=l)
    return Placement(*(np.asarray(a) for a in out))


def twin(targets, label, boxes, mask, *, grid=None, losers=None, **kw) -> Placement:
    """The host twin on a block, with the kernel's sizes (``grid=False``: none)."""
    g, l = (None, 0) if grid is False else sizes(targets, grid, losers)
    return Placement(*IN.placement_block(targets, label, boxes, mask, np.float32(VOXEL), grid=g, losers=l, **kw))


def assert_same(a: Placement, b: Placement, where=""):
    for name, x, y in zip(Placement._fields, a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, (where, name)
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y, err_msg=f"{where} {name}")          # NaN-aware
            assert np.array_equal(np.signbit(x), np.signbit(y)), (where, name)      # -0 vs +0
        else:
            np.testing.assert_array_equal(x, y, err_msg=f"{where} {name}")


def check(targets, label, boxes, mask, where="", **kw) -> Placement:
    ref = kernel(targets, label, boxes, mask, **kw)
    assert not ref.aliased.any(), "the test needs a kernel result that is valid"
    got = twin(targets, label, boxes, mask, **kw)
    assert_same(got, ref, where)
    return got


def random_block(rng, w, c, *, spread=1.0):
    """``(targets f32[w c 4], label, boxes f32[w 3 6], mask)``: worlds of 0..c rows."""
    t = np.zeros((w, c, 4), np.float32)
    t[..., 3] = -1
    lab = rng.integers(0, 3, w).astype(np.int32)
    for i in range(w):
        n = int(rng.choice([0, 1, 2, int(rng.integers(0, c + 1)), c]))
        k = int(rng.integers(1, 6))
        cs = rng.uniform(-1, 1, (k, 3)) * rng.choice([0.3, 1.0, 3.0]) * spread
        pts = cs[rng.integers(0, k, n)] + rng.normal(0, rng.choice([0.02, 0.1, 0.3]), (n, 3))
        if rng.random() < 0.4:           # on voxel boundaries (and -0.0 where a coordinate rounds to 0)
            pts = np.round(pts / VOXEL) * VOXEL
        if rng.random() < 0.2:           # a lattice of diagonal neighbours and gaps of one voxel
            pts = rng.integers(-4, 5, (n, 3)) * (VOXEL * rng.choice([1.0, 2.0])) + 0.05
        t[i, :n, :3] = pts
        t[i, :n, 3] = lab[i]
        if rng.random() < 0.2:           # other labels and padding between the targets
            t[i, :n, 3] = rng.integers(-1, 3, n)
    lo = rng.uniform(-1, 1, (w, 3, 3)).astype(np.float32)
    boxes = np.concatenate([lo, lo + rng.uniform(0, 1, (w, 3, 3)).astype(np.float32)], -1)
    mask = rng.random((w, 3)) < 0.6      # no real box at all in some worlds: d = inf, every component ties
    return t, lab, boxes, mask


@pytest.mark.parametrize("seed", range(4))
def test_random_blocks_equal_the_kernel_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for trial in range(4):
        c = int(rng.choice([64, 128, 256]))
        check(*random_block(rng, 32, c), where=f"seed {seed} trial {trial}")


def test_random_blocks_with_a_wrapping_grid_equal_the_kernel():
    """A small hash grid (voxels wrap onto each other's cells, many go to the loser list): the kernel's
    components are the same, and so is every output (no exact ties here)."""
    rng = np.random.default_rng(7)
    t, lab, boxes, mask = random_block(rng, 32, 128, spread=3.0)
    check(t, lab, boxes, mask, grid=(8, 8, 4), losers=128)


def test_empty_and_one_point_worlds_are_the_kernels():
    t = np.zeros((4, 64, 4), np.float32)
    t[..., 3] = -1
    t[1, 0] = (-0.35, 2.0, 0.1, 2)               # one point
    t[2, 5] = (0.3, -0.0, 0.0, 2)                # one point after padding rows
    t[3, :3] = [(0, 0, 0, 1), (1, 1, 1, 1), (2, 2, 2, 1)]   # rows of another label only
    lab = np.full(4, 2, np.int32)
    boxes = np.tile(np.array([0, 0, 0, 1, 1, 1], np.float32), (4, 1, 1))
    got = check(t, lab, boxes, np.ones((4, 1), bool))
    empty = G.empty_placement(1)
    assert_same(Placement(*(a[[0, 3]] for a in got)), Placement(*(np.repeat(a, 2, 0) for a in empty)))
    assert list(got.count) == [0, 1, 1, 0] and list(got.num_instances) == [0, 1, 1, 0]


def test_signed_zeros_follow_the_kernels_min_and_max():
    """XLA's float min/max order -0 below +0: a component whose coordinates are -0.0 and +0.0 has the
    box (-0, +0) and the centre +0, whichever comes first; only -0 alone gives -0."""
    seqs = [[-0.0, 0.0], [0.0, -0.0], [-0.0, -0.0], [0.0], [-0.0], [-0.0, 0.0, -0.0]]
    t = np.zeros((len(seqs), 64, 4), np.float32)
    t[..., 3] = -1
    for i, s in enumerate(seqs):
        for k, x in enumerate(s):
            t[i, k] = (x, 0.05, -0.0, 1)
    lab = np.ones(len(seqs), np.int32)
    boxes = np.tile(np.array([0, 0, 0, 0.5, 0.5, 0.5], np.float32), (len(seqs), 1, 1))
    got = check(t, lab, boxes, np.ones((len(seqs), 1), bool))
    assert list(np.signbit(got.centre[:, 0])) == [False, False, True, False, True, False]


def test_distances_round_as_the_kernels_fused_multiply_adds():
    """Both sums of squares of the kernel are contracted by XLA:CPU into FMAs, in one order
    (``fma(x2, x2, fma(x0, x0, x1 * x1))``): single points placed so that the plain float32 sums,
    the other FMA order and the kernel's differ, for ``d`` (gap to the GT box) and for the centre
    distance (two components at permuted offsets from the GT centre, equal d = 0: the plain sums
    tie, the FMAs do not)."""
    rng = np.random.default_rng(3)
    w = 64
    t = np.zeros((w, 64, 4), np.float32)
    t[..., 3] = -1
    t[:, 0, :3] = rng.uniform(-2, 2, (w, 3))
    t[:, 0, 3] = 1
    lab = np.ones(w, np.int32)
    boxes = np.zeros((w, 1, 6), np.float32)
    boxes[:, 0, 3:] = 0.5
    got = check(t, lab, boxes, np.ones((w, 1), bool))
    s = np.maximum(np.maximum(t[:, 0, :3] - boxes[:, 0, 3:], boxes[:, 0, :3] - t[:, 0, :3]), np.float32(0))
    plain = np.sqrt((s[:, 0] * s[:, 0] + s[:, 1] * s[:, 1]) + s[:, 2] * s[:, 2])
    assert (plain != got.d).any()        # the data tells the orders apart
    # the centre distance: (a, b, c) and (b, a, c) about the GT centre (2, 2, 2), far apart
    t = np.zeros((w, 64, 4), np.float32)
    t[..., 3] = -1
    c0 = np.float32(2.0)
    for i in range(w):
        while True:
            e = rng.uniform(-1.5, 1.5, 3).astype(np.float32)
            p, q = c0 + e, c0 + e[[1, 0, 2]]
            if np.abs(np.floor(p / np.float32(VOXEL)) - np.floor(q / np.float32(VOXEL))).max() > 1:
                break
        t[i, 0, :3], t[i, 1, :3] = p, q
        t[i, :2, 3] = 1
    boxes = np.tile(np.array([0, 0, 0, 4, 4, 4], np.float32), (w, 1, 1))
    got = check(t, lab, boxes, np.ones((w, 1), bool))
    assert (got.centre == t[:, 1, :3]).all(axis=1).any()   # the second component (larger slot) wins somewhere


def test_planted_ties_go_to_the_component_with_the_smaller_label():
    """Two components mirrored about the GT centre (x = -0.47 and x = +0.47, one voxel each), both
    overlapping the GT box: d = 0 and bitwise equal centre distances, so the kernel takes the component
    of the smaller label, the smallest over its voxels of the voxel's largest slot (not its smallest
    slot: the third case holds slot 0 in the losing component)."""
    cases = [([0], [1]), ([1], [0]), ([0, 5], [1, 2]), ([1, 2], [0, 5]), ([0, 3], [1, 2, 4]), ([2, 3], [0, 1])]
    w = len(cases)
    t = np.zeros((w, 64, 4), np.float32)
    t[..., 3] = -1
    for i, (a, b) in enumerate(cases):
        t[i, a] = (-0.47, 0.55, 0.55, 3)      # voxel (-5, 5, 5)
        t[i, b] = (0.47, 0.55, 0.55, 3)       # voxel (4, 5, 5)
    lab = np.full(w, 3, np.int32)
    boxes = np.tile(np.array([-1.0, 0.0, 0.0, 1.0, 1.1, 1.1], np.float32), (w, 1, 1))   # centre x = 0
    got = check(t, lab, boxes, np.ones((w, 1), bool))
    assert (got.d == 0).all() and (got.num_instances == 2).all()
    assert list(got.centre[:, 0] < 0) == [max(a) < max(b) for a, b in cases]


def test_a_tie_where_the_kernels_grid_wraps_follows_the_kernels_losers():
    """A third component wraps onto a tied component's hash cell and wins it, so that component's points
    become the kernel's losers, each labelled by its own slot: the kernel then orders the tie by the
    smallest slot and takes the other centre than with a grid where nothing wraps. The twin, given the
    same grid, follows the kernel in both; without a grid it is the non-wrapping kernel."""
    t = np.zeros((1, 64, 4), np.float32)
    t[..., 3] = -1
    t[0, [0, 3]] = (-0.47, 0.55, 0.55, 3)   # A: voxel (-5, 5, 5), slots 0 and 3 (label 3 without losers)
    t[0, [1, 2]] = (0.47, 0.55, 0.55, 3)    # B: voxel (4, 5, 5), slots 1 and 2 (label 2)
    t[0, 4] = (2.75, 0.55, 0.55, 3)         # C: voxel (27, 5, 5), 32 voxels from A: A's cell in (32, 32, 16)
    lab = np.full(1, 3, np.int32)
    boxes = np.array([[[-1.0, 0.0, 0.0, 1.0, 1.1, 1.1]]], np.float32)
    mask = np.ones((1, 1), bool)
    big = check(t, lab, boxes, mask, grid=(64, 64, 16))          # nothing wraps
    assert big.centre[0, 0] == np.float32(0.47)                  # B (label 2 < 3)
    wrapped = check(t, lab, boxes, mask, grid=DEFAULT_GRID, losers=64)
    assert wrapped.centre[0, 0] == np.float32(-0.47)             # A (losers 0 and 3)
    assert_same(twin(t, lab, boxes, mask, grid=False), big)
    # one loser slot for two losing points: aliased, as the kernel reports it
    assert kernel(t, lab, boxes, mask, grid=DEFAULT_GRID, losers=1).aliased[0]
    assert twin(t, lab, boxes, mask, grid=DEFAULT_GRID, losers=1).aliased[0]


def test_unpacked_hash_tables_follow_the_kernel():
    """A capacity whose slot bits and quotient bits do not fit 32 bits together: the kernel's table holds
    slots only (the voxel of a cell's largest slot wins it); random wrapping worlds and the planted tie."""
    grid = (2, 4, 2)
    assert not IN._hash_params(grid, 64, 64)[9] and IN._hash_params((4, 4, 2), 64, 64)[9]   # 26 + 7 > 32
    rng = np.random.default_rng(13)
    for _ in range(3):
        check(*random_block(rng, 32, 64, spread=2.0), grid=grid, losers=64)
    t = np.zeros((1, 64, 4), np.float32)
    t[..., 3] = -1
    t[0, [0, 3]] = (-0.47, 0.55, 0.55, 3)
    t[0, [1, 2]] = (0.47, 0.55, 0.55, 3)
    t[0, 4] = (2.75, 0.55, 0.55, 3)
    check(t, np.full(1, 3, np.int32), np.array([[[-1.0, 0.0, 0.0, 1.0, 1.1, 1.1]]], np.float32),
          np.ones((1, 1), bool), grid=grid, losers=64)


def test_the_twin_compacts_like_the_kernel_on_raw_worlds():
    """Rows of other labels and padding anywhere: slot k is the k-th matching row, as the kernel's
    prefix-sum compaction has it (``placement_batch`` with ``presorted=False`` on whole worlds)."""
    rng = np.random.default_rng(11)
    t, lab, boxes, mask = random_block(rng, 16, 128)
    perm = np.stack([rng.permutation(128) for _ in range(16)])
    check(np.take_along_axis(t, perm[..., None], 1), lab, boxes, mask)


def test_hypothesis_lattice_worlds_equal_the_kernel():
    hyp = pytest.importorskip("hypothesis")
    st = pytest.importorskip("hypothesis.strategies")
    coord = st.integers(-12, 12).map(lambda k: np.float32(k * 0.05))      # half-voxel lattice: boundaries too
    point = st.tuples(coord, coord, coord, st.sampled_from([1.0, 1.0, 1.0, 2.0, -1.0]))

    @hyp.settings(max_examples=60, deadline=None)
    @hyp.given(pts=st.lists(point, max_size=64), box=st.tuples(coord, coord, coord, coord, coord, coord),
               real=st.booleans())
    def run(pts, box, real):
        t = np.zeros((1, 64, 4), np.float32)
        t[..., 3] = -1
        if pts:
            t[0, :len(pts)] = np.array(pts, np.float32)
        b = np.array(box, np.float32)
        b = np.concatenate([np.minimum(b[:3], b[3:]), np.maximum(b[:3], b[3:])])[None, None]
        check(t, np.ones(1, np.int32), b, np.array([[real]]))

    run()


def test_benchmark_rooms_equal_the_kernel():
    """``experiments/bench_metrics.py``'s synthetic rooms (0-3 instances per world, 20 000 points)."""
    sys.path.insert(0, str(ROOT))
    from experiments.bench_metrics import make_chunk

    rng = np.random.default_rng(0)
    pts, labels, gt = make_chunk(rng, 2, 32, 20000)
    targets, _ = G.target_rows(pts, labels)
    w = targets.shape[0] * targets.shape[1]
    check(targets.reshape(w, -1, 4), np.repeat(labels, 32), np.repeat(gt, 32, 0), np.ones((w, 1), bool))


def test_real_scans_equal_the_kernel():
    """SUN RGB-D lidar frames (../shared/data/sunrgbd): each annotated object's points (its axis-aligned
    3D box) get its class, jittered copies of the frame are the worlds, and the task box is the object's."""
    root = shared_data("sunrgbd")
    frames = sorted((root / "lidar").glob("*.npz"))
    if not frames:
        pytest.skip(f"no lidar frames under {root}")
    rng = np.random.default_rng(0)
    for f in frames:
        pc = np.load(f)["pc"][:, :3].astype(np.float32)
        rows = [ln.split() for ln in (root / "label" / f"{f.stem}.txt").read_text().splitlines() if ln.strip()]
        for obj in rows[:3]:
            c = np.array(obj[5:8], np.float32)
            half = np.array(obj[8:11], np.float32)
            r = float(np.max(half)) * np.float32(1.2)   # the yawed box inside an upright cube about it
            inside = np.all(np.abs(pc - c) <= r, axis=1)
            if not inside.any():
                continue
            sel = pc[inside][:1024]
            w = 8
            t = np.zeros((w, 1024, 4), np.float32)
            t[..., 3] = -1
            for i in range(w):
                keep = rng.random(len(sel)) < rng.uniform(0.3, 1.0)
                n = int(keep.sum())
                t[i, :n, :3] = sel[keep] + rng.normal(0, 0.01, (n, 3)).astype(np.float32) * (i % 2)
                t[i, :n, 3] = 5
            box = np.concatenate([c - half, c + half]).astype(np.float32)
            check(t, np.full(w, 5, np.int32), np.tile(box, (w, 1, 1)), np.ones((w, 1), bool), where=f.name)


def test_backend_values():
    assert G._placement_twin("jax") is None
    assert G._placement_twin("numba") is IN
    with pytest.raises(ValueError, match="backend"):
        G._Buffers(backend="xla")


@pytest.mark.parametrize("d_target", ["instance", "class"])
def test_end_to_end_statistics_are_the_same_with_either_backend(monkeypatch, d_target):
    from mdjax import Worlds
    from mdjax.example import make_example

    tasks, points, ids = make_example(num_tasks=3, num_worlds=6, seed=1, density=25.0)
    worlds = Worlds.from_numpy(points, on_device=False)
    cfg = G.GenConfig(ks=(1, 2, 4), chamfer="none", task_batch=2, d_target=d_target)
    out = {}
    calls = []
    orig = G._placement_twin

    def spy(backend):
        mod = orig(backend)
        calls.append(mod is not None)
        return mod

    monkeypatch.setattr(G, "_placement_twin", spy)
    for backend in ("jax", "auto"):
        monkeypatch.setattr(G, "PLACEMENT_BACKEND", backend)
        calls.clear()
        out[backend] = G.per_sample_statistics(tasks, worlds, cfg, (), progress=False)
        assert calls and all(calls) == (backend == "auto")
    assert set(out["jax"]) == set(out["auto"])
    for key, a in out["jax"].items():
        b = out["auto"][key]
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), key
        else:
            assert a == b, key
    assert out["auto"]["detected"].any() and np.isfinite(out["auto"]["d"]).any()


def test_buffers_with_the_twin_count_the_same_blocks_and_grow_the_same_sizes():
    from tests.test_generative_targets import context, with_label, worlds

    rng = np.random.default_rng(5)
    counts = rng.integers(0, 300, (4, 40))
    counts[1, :3] = [0, 700, 65]
    pts, label = worlds(rng, t=4, n=40, counts=counts.tolist(), m=1000)
    ctx = with_label(context(4), label)
    pts[0, :4, 200:300, :2] *= 8.0        # targets spanning far more voxels than the grid: losers, growth
    res = {}
    for backend in ("jax", "numba"):
        G._PLACEMENT_SIZES.clear()
        buffers = G._Buffers(backend=backend)
        out = buffers.placement(pts, ctx, jnp.float32(VOXEL), False)
        res[backend] = (out, dict(buffers.used), dict(G._PLACEMENT_SIZES))
    assert res["jax"][1] == res["numba"][1]
    assert res["jax"][2] == res["numba"][2]
    assert_same(res["numba"][0], res["jax"][0])


def test_an_extent_beyond_the_packed_range_fails_as_with_the_kernel():
    ctx = G.TaskContext(label=np.array([1], np.int32), gt_boxes=np.zeros((1, 1, 6), np.float32),
                        gt_mask=np.ones((1, 1), bool), score_region=None, polygon=None, z=None,
                        has_volume=None, floor_label=None)
    pts = np.zeros((1, 2, 8, 4), np.float32)
    pts[..., 3] = -1
    pts[0, :, :2] = [(0, 0, 0, 1), (150.0, 0, 0, 1)]      # 1501 voxels along x
    for backend in ("jax", "numba"):
        with pytest.raises(ValueError, match="1021 instance voxels"):
            G._Buffers(backend=backend).placement(pts, dataclasses.replace(ctx), jnp.float32(VOXEL), False)


def test_threads_do_not_change_the_results():
    rng = np.random.default_rng(9)
    t, lab, boxes, mask = random_block(rng, 40, 128)
    ref = IN.placement_block(t, lab, boxes, mask, np.float32(VOXEL), threads=1)
    for threads in (2, 3, 64):
        out = IN.placement_block(t, lab, boxes, mask, np.float32(VOXEL), threads=threads)
        assert_same(Placement(*out), Placement(*ref), f"{threads} threads")
