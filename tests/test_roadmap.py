"""PRM roadmap, all-edge × all-world bits, goal bits; solvability vs OMPL (issue 3 §3 tests)."""

from __future__ import annotations

import math
import os
import sys
from collections import deque
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import planner_worlds as pw  # noqa: E402

from mdjax import collide as C  # noqa: E402
from mdjax.tasks import SearchVolume  # noqa: E402

TARGET = 7


def _volume(x0, y0, x1, y1):
    return SearchVolume(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32), np.array([0, 2], np.float32))


@pytest.fixture(scope="module")
def task():
    w = pw.worlds(7, 40, num_points=6000, num_boxes=6)
    vol = _volume(0.3, 0.3, 4.7, 3.7)
    cs = C.build_cspace(w, vol, label=TARGET)
    start = np.array([0.6, 0.6, 0.3], np.float32)
    # a start free in at least one world
    for x in np.linspace(0.5, 4.5, 9):
        for y in np.linspace(0.5, 3.5, 7):
            if not C.collides([[x, y, 0.3]], cs).all():
                start = np.array([x, y, 0.3], np.float32)
                break
        else:
            continue
        break
    rm = C.build_roadmap(cs, start, num_nodes=800, k=12, seed=3)
    return w, vol, cs, rm, start


def test_roadmap_structure_and_determinism(task):
    w, vol, cs, rm, start = task
    np.testing.assert_array_equal(np.asarray(rm.nodes[0]), start)
    nodes = np.asarray(rm.nodes)
    assert nodes.shape == (800, 3)
    poly = np.asarray(vol.polygon)
    assert C._inside_polygon_np(nodes[:, :2].astype(np.float64), poly.astype(np.float64)).all()
    ff = np.asarray(cs.free_floor)
    ij = np.floor(nodes[1:, :2] / 0.05).astype(int) - np.asarray(cs.origin)
    assert ff[ij[:, 0], ij[:, 1]].all()  # every sampled node lies on a C_F cell
    assert (nodes[:, 2] >= -math.pi).all() and (nodes[:, 2] < math.pi).all()
    ed = np.asarray(rm.edges)[: rm.num_edges]
    assert (ed[:, 0] < ed[:, 1]).all() and len(np.unique(ed, axis=0)) == rm.num_edges
    assert (ed == 0).any(axis=1).sum() >= 12  # start joined to its k nearest
    assert not np.asarray(rm.edge_free)[rm.num_edges:].any()
    rm2 = C.build_roadmap(cs, start, num_nodes=800, k=12, seed=3)
    for f in ("nodes", "edges", "edge_free", "goal"):
        np.testing.assert_array_equal(np.asarray(getattr(rm, f)), np.asarray(getattr(rm2, f)))
    rm3 = C.build_roadmap(cs, start, num_nodes=800, k=12, seed=4)
    assert not np.array_equal(np.asarray(rm.nodes), np.asarray(rm3.nodes))
    # pad worlds (40..63) never set
    words = np.asarray(rm.edge_free)
    assert not (words[:, 1] >> np.uint32(8)).any()


def test_edge_bits_equal_brute_force(task):
    w, vol, cs, rm, start = task
    rng = np.random.default_rng(0)
    ids = rng.choice(rm.num_edges, size=min(400, rm.num_edges), replace=False)
    poses = C.edge_poses(rm, ids)
    got = rm.edge_free_mask()[ids]
    for e, p in zip(range(len(ids)), poses):
        exp = ~C.collides(p, cs, check_volume=False).any(0)
        np.testing.assert_array_equal(got[e], exp)
    assert 0.05 < got.mean() < 0.99


def test_interpolation_steps_and_wrap(task):
    _, _, _, rm, _ = task
    rng = np.random.default_rng(1)
    ids = rng.choice(rm.num_edges, size=200, replace=False)
    nodes = np.asarray(rm.nodes, np.float64)
    ed = np.asarray(rm.edges)
    for e, p in zip(ids, C.edge_poses(rm, ids)):
        a, b = nodes[ed[e, 0]], nodes[ed[e, 1]]
        np.testing.assert_allclose(p[0], a, atol=1e-5)
        np.testing.assert_allclose(p[-1, :2], b[:2], atol=1e-5)
        assert abs((p[-1, 2] - b[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-5
        step_xy = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
        dth = np.abs((np.diff(p[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
        assert step_xy.max() <= 0.05 + 1e-5 and dth.max() <= 0.10 + 1e-5
        # shortest rotation: total turn equals the wrapped difference
        total = np.sum(dth)
        assert total <= math.pi + 1e-4
        np.testing.assert_allclose(total, abs((b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi), atol=1e-4)
    np.testing.assert_allclose(np.asarray(rm.length)[ids],
                               np.linalg.norm(nodes[ed[ids, 1], :2] - nodes[ed[ids, 0], :2], axis=1), rtol=1e-5)


def test_goal_bits_equal_brute_force(task):
    w, _, cs, rm, _ = task
    nodes = np.asarray(rm.nodes, np.float64)
    got = rm.goal_mask()
    for n in range(0, w.shape[0], 7):
        tgt = w[n][w[n][:, 3] == TARGET][:, :2]
        cells = np.unique(np.floor(tgt / 0.05).astype(np.int64), axis=0)
        lo = cells * 0.05
        gap = np.maximum(np.maximum(lo[None] - nodes[:, None, :2], nodes[:, None, :2] - lo[None] - 0.05), 0)
        exp = (np.sqrt((gap ** 2).sum(-1)) <= 0.25).any(1)
        np.testing.assert_array_equal(got[:, n], exp)
    assert got.any()


def test_path_poses_travel_order(task):
    _, _, cs, rm, _ = task
    ed = np.asarray(rm.edges)[: rm.num_edges]
    e0 = ed[0]
    nbr = ed[(ed[:, 0] == e0[1]) | (ed[:, 1] == e0[1])]
    nxt = [int(x) for x in nbr[0] if x != e0[1]][0]
    path = [int(e0[0]), int(e0[1]), nxt]
    p = C.path_poses(rm, path)
    nodes = np.asarray(rm.nodes)
    np.testing.assert_allclose(p[0], nodes[path[0]], atol=1e-5)
    np.testing.assert_allclose(p[-1, :2], nodes[path[-1], :2], atol=1e-5)
    ids, fwd = C.path_edges(rm, path)
    parts = C.edge_poses(rm, ids)
    assert len(p) == sum(len(x) for x in parts) - (len(parts) - 1)
    rev = C.path_poses(rm, path[::-1])
    np.testing.assert_array_equal(rev, p[::-1])
    with pytest.raises(ValueError, match="no edge"):
        far = int(np.setdiff1d(np.arange(rm.num_nodes), np.r_[ed[ed[:, 0] == 0, 1], ed[ed[:, 1] == 0, 0], 0])[0])
        C.path_poses(rm, [0, far])


def test_recheck_roadmap_equals_single_world(task):
    w, vol, cs, rm, _ = task
    one = C.build_cspace(w[5:6], vol, label=TARGET)
    r1 = C.recheck_roadmap(rm, one)
    np.testing.assert_array_equal(r1.edge_free_mask()[:, 0], rm.edge_free_mask()[:, 5])
    np.testing.assert_array_equal(r1.goal_mask()[:, 0], rm.goal_mask()[:, 5])


def test_roadmap_bad_input(task):
    w, vol, cs, rm, start = task
    with pytest.raises(ValueError, match=r"start\[0\]: expected finite"):
        C.build_roadmap(cs, [np.nan, 1.0, 0.0])
    with pytest.raises(ValueError, match="inside the search polygon"):
        C.build_roadmap(cs, [9.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="k"):
        C.build_roadmap(cs, start, num_nodes=10, k=10)
    blocked = w.copy()
    # a wall of points around the start in every world: the start collides everywhere
    ring = np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 9), np.linspace(-0.1, 0.1, 9)), -1).reshape(-1, 2)
    pts = np.concatenate([ring + start[:2], np.full((len(ring), 1), 0.8), np.zeros((len(ring), 1))], 1)
    blocked[:, : len(pts)] = pts.astype(np.float32)
    cs_b = C.build_cspace(blocked, vol, label=TARGET)
    with pytest.raises(ValueError, match="collides in all"):
        C.build_roadmap(cs_b, start)


def test_default_roadmap_size():
    """3000 nodes and the default k give about 5·10⁴ edges."""
    w = pw.worlds(8, 2, num_points=6000)
    cs = C.build_cspace(w, _volume(0.3, 0.3, 4.7, 3.7), label=TARGET)
    rm = C.build_roadmap(cs, [2.5, 2.0, 0.0])
    assert rm.num_nodes == 3000
    assert 4.0e4 <= rm.num_edges <= 6.0e4, rm.num_edges


# -- solvability vs OMPL -----------------------------------------------------------

def _door_world(seed, gap):
    """4 x 3 m room, wall at x = 2 with a door gap, two boxes, a flat target beyond the wall."""
    rng = np.random.default_rng(seed)
    room = pw.room(seed, size=(4.0, 3.0), num_points=9000, num_boxes=2, door=None, rotated=True,
                   target_label=3)
    lo = rng.uniform(0.6, 2.4 - gap)
    ys = np.concatenate([np.arange(0, lo, 0.02), np.arange(lo + gap, 3.0, 0.02)])
    zs = np.arange(0.25, 1.3, 0.1)
    wall = np.stack(np.meshgrid(ys, zs, indexing="ij"), -1).reshape(-1, 2)
    wall = np.concatenate([np.full((len(wall), 1), 2.0), wall, np.zeros((len(wall), 1))], 1)
    goal = np.array([3.3, rng.uniform(0.7, 2.3)])
    tgt = np.concatenate([goal + rng.normal(0, 0.02, (30, 2)), np.full((30, 1), 0.1), np.full((30, 1), TARGET)], 1)
    pts = np.concatenate([room, wall, tgt], 0).astype(np.float32)
    return pts, goal


def _ompl_solves(points, cs, start, goal, *, time_s):
    from ompl import base as ob
    from ompl import geometric as og

    ref = pw.FclColumns(cs.occupied_mask()[0], cs)
    poly = np.asarray(cs.polygon, np.float64)
    lo, hi = poly.min(0), poly.max(0)
    space = ob.SE2StateSpace()
    b = ob.RealVectorBounds(2)
    for axis in (0, 1):
        b.setLow(axis, float(lo[axis]))
        b.setHigh(axis, float(hi[axis]))
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: not ref.collides((s.getX(), s.getY(), s.getYaw())))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.004)
    s0, g = space.allocState(), space.allocState()
    for st, (x, y, th) in ((s0, start), (g, (goal[0], goal[1], 0.0))):
        st.setX(float(x))
        st.setY(float(y))
        st.setYaw(float(th))
    ss.setStartAndGoalStates(s0, g, 0.1)
    ss.setPlanner(og.PRM(si))
    ss.solve(time_s)
    return bool(ss.haveExactSolutionPath())


def _we_solve(rm):
    free = rm.edge_free_mask()[:, 0]
    goal = rm.goal_mask()[:, 0]
    ed = np.asarray(rm.edges)[: rm.num_edges][free]
    adj = [[] for _ in range(rm.num_nodes)]
    for a, b in ed:
        adj[a].append(b)
        adj[b].append(a)
    seen, q = {0}, deque([0])
    while q:
        u = q.popleft()
        if goal[u]:
            return True
        for v in adj[u]:
            if v not in seen:
                seen.add(v)
                q.append(v)
    return False


@pytest.mark.slow
def test_solvable_where_ompl_solves():
    vol = _volume(0.15, 0.15, 3.85, 2.85)
    rows = []
    for seed in range(6):
        gap = 0.8 if seed % 3 else 0.25
        pts, goal = _door_world(100 + seed, gap)
        cs = C.build_cspace(pts[None], vol, label=TARGET)
        start = None
        for y in np.linspace(0.4, 2.6, 12):
            cand = np.array([0.6, y, 0.0], np.float32)
            if not C.collides(cand, cs)[0, 0]:
                start = cand
                break
        if start is None:
            continue
        ompl = _ompl_solves(pts, cs, start, goal, time_s=1.5)
        rm = C.build_roadmap(cs, start, num_nodes=1500, k=20, seed=seed)
        ours = _we_solve(rm)
        rows.append((seed, gap, ompl, ours))
    print("\n[ompl] (seed, gap, ompl_solved, we_solved):", rows)
    assert all(ours for _, _, ompl, ours in rows if ompl)
    assert sum(ompl for _, _, ompl, _ in rows) >= 2
    assert not any(ours for _, gap, _, ours in rows if gap < 0.33)  # a closed door stays closed


def test_roadmap_knn_rows_over_two_devices_equal_one_call():
    """mdjax.collide.roadmap_knn deals the k-NN rows out over the host devices: the same neighbours as
    one knn call (run in a child with two host devices; the test workers have one)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import os, numpy as np, jax, jax.numpy as jnp
        from mdjax import collide as C
        from mdjax_kernels.roadmap import knn
        assert len(jax.devices()) == 2
        rng = np.random.default_rng(5)
        for v, k in ((701, 12), (64, 5), (5, 3)):
            nodes = np.c_[rng.uniform(0, 6, v), rng.uniform(0, 5, v), rng.uniform(-3.14, 3.14, v)].astype(np.float32)
            nodes[v // 2:v // 2 + min(20, v // 3)] = nodes[:min(20, v // 3)]
            ref = np.asarray(jax.jit(knn, static_argnames="k")(jnp.asarray(nodes), k=k, rot_weight=np.float32(0.5)))
            got = C.roadmap_knn(jnp.asarray(nodes), k, np.float32(0.5))
            assert got.shape == ref.shape and np.array_equal(got, ref), v
        print("ok")
    """)
    env = {**os.environ, "MDJAX_CPU_DEVICES": "2"}
    env.pop("XLA_FLAGS", None)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


@pytest.mark.parametrize("seed", range(3))
def test_knn_equals_numpy_bruteforce_bit_for_bit(seed):
    """k nearest under the SE(2) distance: the same neighbours, in the same order, as a numpy float32
    loop (products rounded one by one, ties by the lower index, as lax.top_k), also with exact ties."""
    import jax
    import jax.numpy as jnp

    from mdjax_kernels.roadmap import knn, pair_distances

    rng = np.random.default_rng(seed)
    v, k = 700, 15
    nodes = np.c_[rng.uniform(0, 6, v), rng.uniform(0, 5, v), rng.uniform(-math.pi, math.pi, v)].astype(np.float32)
    nodes[v // 2:v // 2 + 40] = nodes[:40]  # duplicated poses: exact distance ties
    w = np.float32([0.5, 0.0, 1.3][seed])
    got = np.asarray(jax.jit(knn, static_argnames="k")(jnp.asarray(nodes), k=k, rot_weight=w))
    dist = np.asarray(jax.jit(pair_distances)(jnp.asarray(nodes), rot_weight=w))
    x, y, th = nodes[:, 0], nodes[:, 1], nodes[:, 2]
    for i in range(v):
        dx, dy = x[i] - x, y[i] - y
        dth = np.abs(th[i] - th)
        d = np.sqrt(dx * dx + dy * dy) + w * np.minimum(dth, np.float32(2 * math.pi) - dth)
        d[i] = np.inf
        assert np.array_equal(dist[i].view(np.uint32), d.view(np.uint32)), i  # no fused multiply-add
        ref = np.lexsort((np.arange(v), d))[:k]
        assert np.array_equal(got[i], ref), i
