"""The planner's speed paths give the results of the plain ones, bit for bit (issue 11).

* Bucketed grid shapes (:func:`mdjax.collide.grid_bucket`, bounded recompiles):
  a roadmap built on the bucketed grid equals the one on the tight grid
  (nodes, edges, edge and goal bits); so do pose verdicts.
* Bucketed point rows, chunk tables and pose buffers: covered by the same
  comparison (the tight build pads nothing past the old sizes).
* Riders (:func:`mdjax.collide.build_roadmap_and_riders`): the single-world
  priors stacked in one C-space, and a C-space of 35 worlds, checked in the
  roadmap's own edge pass, equal one :func:`mdjax.collide.recheck_roadmap`
  each, and the roadmap itself is unchanged.
* :func:`mdjax.collide.path_edges` without an index equals the dict lookup.
"""

from __future__ import annotations

import numpy as np
import pytest

import planner_worlds as pw
from mdjax import collide as C
from mdjax import planning as P
from mdjax.tasks import SearchVolume

TARGET = 7
VOL = SearchVolume(np.array([[0.3, 0.3], [4.7, 0.3], [4.7, 2.9], [0.3, 2.9]], np.float32),
                   np.array([0.0, 2.0], np.float32))
START = np.array([0.6, 0.6, 0.3], np.float32)


def _tight(h, w):
    return h, w


@pytest.fixture(scope="module")
def worlds():
    return pw.worlds(5, 4, num_points=2500, num_boxes=4)


def _roadmap(w):
    cs = C.build_cspace(w, VOL, label=TARGET)
    return cs, C.build_roadmap(cs, START, num_nodes=120, k=8, seed=3)


def test_bucketed_grid_changes_no_bit(worlds, monkeypatch):
    cs_b, rm_b = _roadmap(worlds)
    with monkeypatch.context() as m:
        m.setattr(C, "grid_bucket", _tight)
        cs_t, rm_t = _roadmap(worlds)
    assert cs_b.shape != cs_t.shape  # the comparison is between two different grids
    np.testing.assert_array_equal(np.asarray(rm_b.nodes), np.asarray(rm_t.nodes))
    np.testing.assert_array_equal(np.asarray(rm_b.edges), np.asarray(rm_t.edges))
    np.testing.assert_array_equal(np.asarray(rm_b.edge_free), np.asarray(rm_t.edge_free))
    np.testing.assert_array_equal(np.asarray(rm_b.goal), np.asarray(rm_t.goal))
    poses = np.concatenate(C.edge_poses(rm_b, np.arange(rm_b.num_edges)), 0)
    np.testing.assert_array_equal(C.collides(poses, cs_b), C.collides(poses, cs_t))


def test_riders_equal_one_recheck_per_space(worlds):
    """The single-world priors stacked in one C-space and a 35-world C-space (two words) riding on a
    roadmap's own edge pass: each gets the bits of its own recheck_roadmap, and the roadmap is unchanged."""
    cs, rm = _roadmap(worlds)
    kw = dict(robot=C.RobotConfig(), grid=C.GridConfig(), vocab=P.DEFAULT_VOCAB)
    world_of = {"uniform": worlds[3:4, :1700], "one_sample": worlds[:1], "gt_oracle": worlds[2:3]}
    singles = P._singles_cspace(list(world_of), world_of, VOL, TARGET, kw)
    many = C.build_cspace(pw.worlds(6, 35, num_points=2000, num_boxes=5), VOL, label=TARGET, require_floor=False)
    rm2, (r_singles, r_many) = C.build_roadmap_and_riders(cs, START, num_nodes=120, k=8, seed=3,
                                                          riders=(singles, many))
    for f in ("nodes", "edges", "edge_mask", "edge_free", "goal", "length", "rotation", "steps"):
        np.testing.assert_array_equal(np.asarray(getattr(rm2, f)), np.asarray(getattr(rm, f)), err_msg=f)
    alone = C.recheck_roadmap(rm, many)
    assert r_many.num_worlds == alone.num_worlds == 35 and np.asarray(r_many.edge_free).shape[1] == 2
    np.testing.assert_array_equal(np.asarray(r_many.edge_free), np.asarray(alone.edge_free))
    np.testing.assert_array_equal(np.asarray(r_many.goal), np.asarray(alone.goal))
    assert 0 < np.asarray(alone.edge_free).mean() and np.asarray(alone.edge_free)[:, 1].max() < 2 ** 3
    split = P._split_singles(r_singles, list(world_of), 0.0)
    for m, w in world_of.items():
        alone = C.recheck_roadmap(rm, C.build_cspace(w, VOL, label=TARGET, require_floor=False))
        assert split[m][0].num_worlds == alone.num_worlds == 1
        np.testing.assert_array_equal(np.asarray(split[m][0].edge_free), np.asarray(alone.edge_free))
        np.testing.assert_array_equal(np.asarray(split[m][0].goal), np.asarray(alone.goal))


def test_rider_of_another_volume_is_refused(worlds):
    cs, _ = _roadmap(worlds)
    vol = SearchVolume(np.array([[0.3, 0.3], [6.7, 0.3], [6.7, 4.9], [0.3, 4.9]], np.float32),
                       np.array([0.0, 2.0], np.float32))
    other = C.build_cspace(worlds, vol, label=TARGET, require_floor=False)
    assert other.shape != cs.shape
    with pytest.raises(ValueError, match="riders"):
        C.build_roadmap_and_riders(cs, START, num_nodes=120, k=8, seed=3, riders=(other,))


def test_path_edges_lookup_equals_dict(worlds):
    _, rm = _roadmap(worlds)
    ed = np.asarray(rm.edges)[: rm.num_edges]
    rng = np.random.default_rng(0)
    path = [0]
    for _ in range(12):  # a random walk on the roadmap
        nb = np.concatenate([ed[ed[:, 0] == path[-1], 1], ed[ed[:, 1] == path[-1], 0]])
        path.append(int(rng.choice(nb)))
    fast = C.path_edges(rm, path)
    slow = C.path_edges(rm, path, index=C.edge_index(rm))
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])
    np.testing.assert_array_equal(C.path_poses(rm, path), C.path_poses(rm, path, index=C.edge_index(rm)))
    with pytest.raises(ValueError, match="joined by a roadmap edge"):
        missing = next(j for j in range(1, rm.num_nodes) if not ((ed[:, 0] == 0) & (ed[:, 1] == j)).any())
        C.path_edges(rm, [0, missing])


def test_chunked_edge_checks_equal_the_one_call_kernel(worlds):
    """check_edges (fixed-size kernel calls, per-edge OR on the host) == kernels.roadmap.edge_free_words."""
    import jax.numpy as jnp

    from mdjax_kernels import roadmap as kr

    cs, rm = _roadmap(worlds)
    steps = np.asarray(rm.steps)
    mask = np.asarray(rm.edge_mask)
    ce, cst, table = kr.chunk_table(steps, mask, chunk=C.CHUNK, block=C.CHUNK_BLOCK)
    ref = kr.edge_free_words(rm.nodes, rm.edges, jnp.asarray(mask), jnp.asarray(ce), jnp.asarray(cst),
                             jnp.asarray(table), check=cs.check_words, chunk=C.CHUNK, trans_step=rm.trans_step,
                             rot_step=rm.rot_step, num_worlds=cs.num_worlds, block=C.CHUNK_BLOCK)
    np.testing.assert_array_equal(np.asarray(rm.edge_free), np.asarray(ref))
    assert np.asarray(rm.edge_free).any()


def test_second_roadmap_of_another_task_compiles_nothing(worlds):
    """Another volume, point count and edge count: the same executables (bounded recompiles)."""
    _roadmap(worlds)
    sizes = lambda: tuple(f._cache_size() for f in (C._chunk_hits_jit, C._goal_jit, C._nodes_jit, C._knn_rows_jit,
                                                    C._build_cspace_jit,
                                                    C._scatter_chunk_jit, C._edge_geometry_jit))
    before = sizes()
    vol = SearchVolume(np.array([[0.4, 0.3], [4.4, 0.3], [4.4, 3.1], [0.4, 3.1]], np.float32),
                       np.array([0.0, 2.0], np.float32))
    cs = C.build_cspace(pw.worlds(9, 4, num_points=3500, num_boxes=3), vol, label=TARGET)
    rm = C.build_roadmap(cs, START, num_nodes=120, k=8, seed=4)
    assert rm.num_edges > 0 and sizes() == before
