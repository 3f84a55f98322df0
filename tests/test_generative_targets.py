"""Host-side target extraction for the placement: the new path against brute-force loops and the old
path (the kernel on the full worlds), bit for bit, with the edge cases of the buffer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdjax.generative as G
from mdjax_kernels.instances import Placement, placement_batch
from tests.conftest import blob

VOXEL = 0.1


def brute_targets(points, label):
    """Loop reference of :func:`mdjax.generative.target_rows`: rows of each world with its task's label."""
    t, n = points.shape[:2]
    rows = [[points[i, j][np.round(points[i, j, :, 3]) == label[i]] for j in range(n)] for i in range(t)]
    return rows


def worlds(rng, t=3, n=5, m=700, counts=None):
    """``f32[t n m 4]`` with targets of label ``i + 1`` for task i, other labels, padding rows after the
    cloud; ``counts[i][j]`` target points in world (i, j) (blobs in two instances), rows shuffled."""
    out = np.zeros((t, n, m, 4), np.float32)
    out[..., 3] = -1
    for i in range(t):
        for j in range(n):
            k = int(rng.integers(0, 120)) if counts is None else counts[i][j]
            a = k // 2
            parts = [blob(rng, (1, 1, 0.5), (0.3, 0.3, 0.3), a, i + 1),
                     blob(rng, (3, 2, 0.4), (0.2, 0.2, 0.2), k - a, i + 1),
                     blob(rng, (2, 2, 0.5), (1.5, 1.5, 0.5), 200, 0),
                     blob(rng, (2, 1, 0.5), (0.5, 0.5, 0.5), 50, (i + 2) % 10 + 1)]
            w = np.concatenate(parts)
            w = w[rng.permutation(len(w))]
            out[i, j, : len(w)] = w
    return out, np.arange(1, t + 1, dtype=np.int32)


def context(t, g=4, seed=0):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(0, 3, (t, g, 3)).astype(np.float32)
    boxes = np.concatenate([lo, lo + rng.uniform(0.2, 1.0, (t, g, 3)).astype(np.float32)], axis=-1)
    mask = np.zeros((t, g), bool)
    mask[:, 0] = True
    return G.TaskContext(label=None, gt_boxes=boxes, gt_mask=mask, score_region=None, polygon=None, z=None,
                         has_volume=None, floor_label=None)


def with_label(ctx, label):
    import dataclasses

    return dataclasses.replace(ctx, label=label)


def old_path(points, ctx, capacity, grid, losers):
    """The previous path: the kernel's prefix-sum compaction over all M rows of every world."""
    out = jax.jit(placement_batch, static_argnames=("capacity", "presorted", "grid", "map_batch", "losers"))(
        jnp.asarray(points), jnp.asarray(ctx.label), jnp.asarray(ctx.gt_boxes), jnp.asarray(ctx.gt_mask),
        voxel=jnp.float32(VOXEL), capacity=capacity, presorted=False, grid=grid, losers=losers)
    return Placement(*(np.asarray(a) for a in out))


def assert_same(a: Placement, b: Placement):
    for name, x, y in zip(Placement._fields, a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name   # bit for bit (NaN centres included)


@pytest.mark.parametrize("presorted", [False, True])
def test_target_rows_equal_a_loop_with_padding_and_capacity_boundaries(presorted):
    rng = np.random.default_rng(0)
    # counts 0 (empty), 63, 64 (exactly the smallest capacity), 1 and a world of padding only
    pts, label = worlds(rng, t=2, n=3, counts=[[0, 63, 64], [1, 0, 17]])
    pts[1, 1] = 0
    pts[1, 1, :, 3] = -1
    if presorted:
        pts = np.take_along_axis(pts, np.argsort(pts[..., 3], axis=-1, kind="stable")[..., None], axis=2)
    targets, count = G.target_rows(pts, label, presorted=presorted)
    assert targets.shape == (2, 3, 64, 4) and targets.dtype == np.float32   # 64 rows hold a count of 64
    ref = brute_targets(pts, label)
    for i in range(2):
        for j in range(3):
            k = len(ref[i][j])
            assert count[i, j] == k
            np.testing.assert_array_equal(targets[i, j, :k], ref[i][j])     # row order kept
            assert np.all(targets[i, j, k:] == np.array([0, 0, 0, -1], np.float32))
    # one more target point than the capacity: the next power of two
    pts2, label2 = worlds(rng, t=1, n=2, counts=[[65, 3]])
    targets2, count2 = G.target_rows(pts2, label2, presorted=False)
    assert targets2.shape[2] == 128 and list(count2[0]) == [65, 3]
    # a larger least capacity is kept; all worlds empty: the least capacity
    assert G.target_rows(pts2, label2, capacity=256)[0].shape[2] == 256
    empty, c0 = G.target_rows(pts2, np.array([9], np.int32))
    assert empty.shape[2] == 64 and not c0.any() and np.all(empty[..., 3] == -1)


@pytest.mark.parametrize("presorted", [False, True])
def test_new_path_equals_the_kernel_on_full_worlds_bit_for_bit(presorted):
    rng = np.random.default_rng(1)
    # 3 tasks x 6 worlds = 18 worlds: three blocks of 8 (the last padded with empty worlds); the second
    # block (task 1's last 2 worlds, task 2's first 6) and task 1's worlds have no target, one world
    # holds exactly 128 targets (the capacity)
    counts = [[5, 90, 128, 0, 33, 1], [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]]
    counts[2][4:] = [60, 2]
    pts, label = worlds(rng, t=3, n=6, counts=counts)
    if presorted:
        pts = np.take_along_axis(pts, np.argsort(pts[..., 3], axis=-1, kind="stable")[..., None], axis=2)
    ctx = with_label(context(3), label)
    G._PLACEMENT_SIZES.clear()
    buffers = G._Buffers()
    new = buffers.placement(pts, ctx, jnp.float32(VOXEL), presorted)
    # 18 worlds: one block of 32 (14 padding worlds first) at the capacity of its largest count
    assert buffers.used == {128: 1}
    # one capacity for every world (the previous path): the same bits
    old = old_path(pts, ctx, 128, *G.sizes_of(128))
    assert_same(new, old)
    assert not new.detected[1].any() and np.isinf(new.d[1]).all()
    # and against the brute-force instance count / detections
    ref = brute_targets(pts, label)
    assert [[len(r) for r in row] for row in ref] == counts
    np.testing.assert_array_equal(new.detected, np.array(counts) > 0)


def test_a_block_without_targets_is_the_kernels_result():
    ctx = context(1)
    empty = np.zeros((1, G.PLACEMENT_BLOCK, 100, 4), np.float32)
    empty[..., 3] = -1
    empty[0, :, :10, 3] = 0          # other-structure rows, no target
    label = np.array([4], np.int32)
    kernel = old_path(empty, with_label(ctx, label), 64, G._grid_for(64), G.LOSER_SLOTS)
    assert_same(Placement(*(a[None] for a in G.empty_placement(G.PLACEMENT_BLOCK))), kernel)


def test_placement_compiles_once_for_any_world_width():
    rng = np.random.default_rng(2)
    G._PLACEMENT_SIZES.clear()
    a, label = worlds(rng, t=2, n=4, m=700)
    b, _ = worlds(rng, t=2, n=4, m=1500)      # another M (another source or shard): the same executable
    ctx = with_label(context(2), label)
    G._Buffers().placement(a, ctx, jnp.float32(VOXEL), False)
    size = G._placement._cache_size()
    buffers = G._Buffers()
    out = buffers.placement(b, ctx, jnp.float32(VOXEL), False)
    assert G._placement._cache_size() == size
    (cap,) = buffers.used
    assert_same(out, old_path(b, ctx, cap, *G.sizes_of(cap)))


def test_blocks_get_their_own_capacity_and_the_same_bits():
    """Worlds of very different target counts: each block of the count-sorted worlds runs at its own
    capacity (a power of two >= its largest count), and the result equals one large capacity for every
    world, bit for bit, in the callers' world order."""
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 300, (4, 40))
    counts[1, :5] = [0, 700, 3, 64, 65]
    pts, label = worlds(rng, t=4, n=40, counts=counts.tolist(), m=1000)
    ctx = with_label(context(4), label)
    G._PLACEMENT_SIZES.clear()
    buffers = G._Buffers()
    new = buffers.placement(pts, ctx, jnp.float32(VOXEL), False)
    # 160 worlds, 3 blocks of 64 (32 padding worlds first): the largest block needs 1024 (700 targets),
    # the others fit far smaller capacities
    assert max(buffers.used) == 1024 and min(buffers.used) <= 256 and sum(buffers.used.values()) == 3
    assert_same(new, old_path(pts, ctx, 1024, *G.sizes_of(1024)))
    np.testing.assert_array_equal(new.count, counts)


def test_block_sizes_are_few_and_split_evenly_over_devices():
    if jax.default_backend() != "cpu":
        pytest.skip("CPU block sizes")
    assert G.placement_block(256, 1) == G.placement_block(G.PLACEMENT_BLOCK, 1) == G.PLACEMENT_BLOCK
    assert G.placement_block(8, 1) == 8
    assert G.placement_block(3, 1) == 4                       # a smaller chunk: the next power of two
    assert G.placement_block(800, 2) == 2 * G.MESH_BLOCK and G.placement_block(8, 2) == 8
    assert G.placement_block(1, 2) == 2


def test_sorted_bound_equals_searchsorted():
    """The vectorised bisection of the presorted path against numpy's searchsorted, row by row (ties,
    values below, above and between the rows' labels, one-row and one-column worlds)."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        w, m = int(rng.integers(1, 30)), int(rng.integers(1, 200))
        col = np.sort(rng.integers(-1, 8, (w, m)).astype(np.float32), axis=1)
        v = rng.integers(-2, 10, w).astype(np.float32)
        for side in ("left", "right"):
            ref = np.array([np.searchsorted(c, x, side) for c, x in zip(col, v)])
            np.testing.assert_array_equal(G._sorted_bound(col, v, right=side == "right"), ref)
