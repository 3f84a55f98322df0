"""Instance splitting and d against scipy.ndimage.label and brute-force loops."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import ndimage

from mdjax_kernels.instances import placement, placement_batch, target_extent
from tests.conftest import blob

VOXEL = 0.1


def reference_placement(points, label, gt_boxes, voxel=VOXEL):
    """numpy/scipy reference: 26-connected components on a dense voxel grid."""
    lab = np.round(points[:, 3]).astype(int)
    x = points[lab == label, :3].astype(np.float64)
    if len(x) == 0:
        return np.inf, None, 0
    v = np.floor(x.astype(np.float32) / np.float32(voxel)).astype(np.int64)
    v -= v.min(0)
    grid = np.zeros(v.max(0) + 1, bool)
    grid[tuple(v.T)] = True
    comp, n = ndimage.label(grid, np.ones((3, 3, 3)))
    pl = comp[tuple(v.T)]
    best = (np.inf, np.inf, None)
    gt0c = 0.5 * (gt_boxes[0, :3] + gt_boxes[0, 3:])
    for c in range(1, n + 1):
        pts = x[pl == c]
        box = np.r_[pts.min(0), pts.max(0)]
        gaps = []
        for g in gt_boxes:
            gap = np.maximum(0, np.maximum(box[:3] - g[3:], g[:3] - box[3:]))
            gaps.append(np.linalg.norm(gap))
        d = min(gaps)
        centre = 0.5 * (box[:3] + box[3:])
        cd = np.linalg.norm(centre - gt0c)
        if (d, cd) < best[:2]:
            best = (d, cd, centre)
    return best[0], best[2], n


def scene(rng, m=2048, label=3):
    parts = [blob(rng, (1, 1, 0.5), (0.3, 0.3, 0.3), 200, label),
             blob(rng, (3, 2, 0.4), (0.4, 0.2, 0.3), 150, label),
             blob(rng, (2, 3, 0.5), (1.5, 1.5, 0.5), 600, 0),
             blob(rng, (3.2, 2.1, 0.4), (0.05, 0.05, 0.05), 3, label)]
    w = np.concatenate(parts)
    w = w[rng.permutation(len(w))]
    out = np.zeros((m, 4), np.float32)
    out[:, 3] = -1
    out[: len(w)] = w
    return out


GT = np.array([[2.5, 1.5, 0.0, 2.8, 1.9, 1.0], [9, 9, 0, 10, 10, 1]], np.float32)


_placement = jax.jit(placement, static_argnames=("capacity", "presorted", "grid"))


def run(points, label=3, gt=GT, capacity=512, presorted=False, grid=(32, 32, 16)):
    return _placement(jnp.asarray(points), jnp.int32(label), jnp.asarray(gt), jnp.ones(len(gt), bool), voxel=VOXEL,
              capacity=capacity, presorted=presorted, grid=grid)


@pytest.mark.parametrize("seed", range(6))
def test_placement_matches_scipy_reference(seed):
    rng = np.random.default_rng(seed)
    w = scene(rng)
    out = run(w)
    d_ref, c_ref, n_ref = reference_placement(w, 3, GT)
    assert int(out.num_instances) == n_ref
    np.testing.assert_allclose(float(out.d), d_ref, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.centre), c_ref, atol=1e-5)


def test_random_clouds_component_count_matches_scipy():
    rng = np.random.default_rng(7)
    for trial in range(10):
        n = int(rng.integers(1, 400))
        w = np.zeros((512, 4), np.float32)
        w[:, 3] = -1
        w[:n, :3] = rng.uniform(0, 1.5, (n, 3))
        w[:n, 3] = 5
        out = run(w, label=5)
        _, _, n_ref = reference_placement(w, 5, GT)
        assert int(out.num_instances) == n_ref, trial


def test_presorted_path_equals_compaction_path():
    rng = np.random.default_rng(3)
    w = scene(rng)
    order = np.argsort(w[:, 3], kind="stable")
    a, b = run(w), run(w[order], presorted=True)
    np.testing.assert_allclose(float(a.d), float(b.d))
    np.testing.assert_allclose(np.asarray(a.centre), np.asarray(b.centre))
    assert int(a.num_instances) == int(b.num_instances)


def test_no_target_points_gives_inf_and_nan_centre():
    w = np.zeros((64, 4), np.float32)
    w[:, 3] = -1
    out = run(w)
    assert np.isinf(float(out.d)) and not bool(out.detected)
    assert np.all(np.isnan(np.asarray(out.centre)))


def test_overlap_gives_zero_distance():
    rng = np.random.default_rng(0)
    w = blob(rng, (2.65, 1.7, 0.5), (0.1, 0.1, 0.1), 50, 3)
    assert float(run(w).d) == 0.0


def test_aliasing_is_resolved_by_the_second_table_or_reported():
    rng = np.random.default_rng(0)
    # two blobs exactly 32 voxels apart in x and y share probe-1 cells of the default grid
    w = np.concatenate([blob(rng, (0.05, 0.05, 0.05), (0.04,) * 3, 10, 3),
                        blob(rng, (3.25, 3.25, 0.05), (0.04,) * 3, 10, 3)])
    _, _, n_ref = reference_placement(w, 3, GT)
    out = run(w)
    assert not bool(out.aliased) and int(out.num_instances) == n_ref == 2 and int(out.extent[0]) > 32
    # a grid far too small for the cloud: both tables overflow, which must be reported
    dense = blob(rng, (1, 1, 0.5), (0.5, 0.5, 0.3), 400, 3)
    tiny = run(dense, grid=(2, 2, 2))
    assert bool(tiny.aliased)
    ok = run(dense, grid=(32, 32, 16))
    assert not bool(ok.aliased) and int(ok.num_instances) == reference_placement(dense, 3, GT)[2]
    far = np.concatenate([blob(rng, (0, 0, 0), (0.05,) * 3, 10, 3), blob(rng, (5, 0, 0), (0.05,) * 3, 10, 3)])
    assert not bool(run(far).aliased) and int(run(far).num_instances) == 2  # extent > grid alone is fine
    cnt, ext = target_extent(jnp.asarray(w), 3, VOXEL)
    assert int(cnt) == 20 and int(ext[0]) == int(out.extent[0])


@pytest.mark.parametrize("seed", range(4))
def test_far_apart_instances_match_scipy_with_the_default_grid(seed):
    """Instances spread over a 7 m room (the benchmark's layout) need the second table."""
    rng = np.random.default_rng(100 + seed)
    parts = [blob(rng, (rng.uniform(0, 7), rng.uniform(0, 6), 0.5), (0.4, 0.4, 0.4), 120, 3) for _ in range(4)]
    w = np.concatenate(parts)
    out = run(w)
    d_ref, c_ref, n_ref = reference_placement(w, 3, GT)
    assert not bool(out.aliased)
    assert int(out.num_instances) == n_ref
    np.testing.assert_allclose(float(out.d), d_ref, atol=1e-5)


@given(st.integers(0, 2**31 - 1), st.integers(0, 300))
def test_padding_and_point_permutation_invariance(seed, pad):
    rng = np.random.default_rng(seed)
    w = scene(rng, m=1200)
    valid = w[w[:, 3] >= 0]
    padded = np.tile(np.array([[7, 7, 7, -1]], np.float32), (1600, 1))  # fixed shape: no recompiles
    padded[pad: pad + len(valid)] = valid[rng.permutation(len(valid))]
    a, b = run(w, capacity=512), run(padded, capacity=512)
    np.testing.assert_allclose(float(a.d), float(b.d), atol=1e-6)
    assert int(a.num_instances) == int(b.num_instances)


@pytest.mark.parametrize("map_batch", [None, 1, 4, 6])
def test_batch_vmap_equals_loop_and_eager(map_batch):
    # map_batch: worlds per lax.map step (6 = all of them: one vmap); None = the backend default.
    rng = np.random.default_rng(11)
    pts = np.stack([np.stack([scene(rng) for _ in range(3)]) for _ in range(2)])
    labels = np.array([3, 0], np.int32)
    gt = np.stack([GT, GT])
    mask = np.ones((2, 2), bool)
    fn = jax.jit(placement_batch, static_argnames=("capacity", "presorted", "grid", "map_batch"))
    out = fn(jnp.asarray(pts), jnp.asarray(labels), jnp.asarray(gt), jnp.asarray(mask), voxel=VOXEL, capacity=512,
             map_batch=map_batch)
    for t in range(2):
        for i in range(3):
            one = run(pts[t, i], label=int(labels[t]), gt=gt[t], capacity=512)
            np.testing.assert_allclose(float(out.d[t, i]), float(one.d))
            assert int(out.num_instances[t, i]) == int(one.num_instances)


def test_jit_equals_eager():
    rng = np.random.default_rng(5)
    w = np.concatenate([blob(rng, (1, 1, 0.5), (0.1,) * 3, 12, 3), blob(rng, (3, 2, 0.5), (0.1,) * 3, 8, 3)])
    jitted = run(w, capacity=32)
    with jax.disable_jit():
        eager = placement(jnp.asarray(w), jnp.int32(3), jnp.asarray(GT), jnp.ones(2, bool), voxel=VOXEL,
                          capacity=32)
    np.testing.assert_allclose(float(jitted.d), float(eager.d))
    np.testing.assert_allclose(np.asarray(jitted.centre), np.asarray(eager.centre))
    assert int(jitted.num_instances) == int(eager.num_instances) == 2


@pytest.mark.parametrize("map_batch", [2, 5])  # a group with one loser world and one without; all in one
def test_batches_with_and_without_losers_match_scipy(map_batch):
    """A batch takes the loser-free propagation unless one of its worlds has a loser: mixed batches
    (worlds wrapping the grid next to worlds that do not) must each match scipy."""
    from mdjax_kernels.instances import voxel_graph, target_slots

    rng = np.random.default_rng(3)
    worlds = []
    for i in range(5):
        if i in (1, 4):  # instances 3.2 m apart along x and y: on a (32, 32, 16) grid some voxels lose their cell
            parts = [blob(rng, (0.3, 0.3, 0.3), (0.3, 0.3, 0.3), 60, 3), blob(rng, (3.5, 3.5, 0.3), (0.3, 0.3, 0.3), 60, 3)]
        else:
            parts = [blob(rng, (1 + 0.5 * i, 1, 0.4), (0.3, 0.3, 0.3), 80, 3), blob(rng, (2.5, 2, 0.4), (0.2,) * 3, 40, 3)]
        w = np.full((256, 4), 0, np.float32)
        w[:, 3] = -1
        pts = np.concatenate(parts)
        w[: len(pts)] = pts
        worlds.append(w)
    pts = np.stack(worlds)[None]
    losers = []
    for w in worlds:
        idx, live, _ = target_slots(jnp.asarray(w), 3, capacity=256, presorted=False)
        losers.append(int(voxel_graph(jnp.asarray(w)[idx, :3], live, VOXEL, grid=(32, 32, 16)).num_losers))
    assert [n > 0 for n in losers] == [False, True, False, False, True]  # the planted layout
    fn = jax.jit(placement_batch, static_argnames=("capacity", "presorted", "grid", "map_batch"))
    out = fn(jnp.asarray(pts), jnp.array([3], jnp.int32), jnp.asarray(GT)[None], jnp.ones((1, 2), bool), voxel=VOXEL,
             capacity=256, grid=(32, 32, 16), map_batch=map_batch)
    for i, w in enumerate(worlds):
        d_ref, _, n_ref = reference_placement(w, 3, GT)
        assert not bool(out.aliased[0, i])
        assert int(out.num_instances[0, i]) == n_ref
        np.testing.assert_allclose(float(out.d[0, i]), d_ref, atol=1e-5)


def test_label_range_equals_numpy_searchsorted():
    """The presorted path's two-level search gives numpy's searchsorted bounds of the rounded labels,
    for column lengths around the block size and every label value (absent ones too)."""
    import jax
    import jax.numpy as jnp

    from mdjax_kernels.instances import RANGE_BLOCK, _label_range

    rng = np.random.default_rng(2)
    f = jax.jit(jax.vmap(_label_range, in_axes=(None, 0)))
    values = np.arange(-2, 14, dtype=np.int32)
    b = RANGE_BLOCK
    for m in (1, 2, 3, b - 1, b, b + 1, 2 * b - 1, 2 * b, 2 * b + 1, 1000, 20000):
        for _ in range(5):
            lab = np.sort(rng.integers(-1, 12, m)).astype(np.float32)
            lab += rng.uniform(-0.3, 0.3, m).astype(np.float32)     # rounding decides, as in the kernel
            lo, hi = (np.asarray(x) for x in f(jnp.asarray(lab), jnp.asarray(values)))
            r = np.round(lab)
            np.testing.assert_array_equal(lo, np.searchsorted(r, values, side="left"), err_msg=str(m))
            np.testing.assert_array_equal(hi, np.searchsorted(r, values, side="right"), err_msg=str(m))
