"""Max-success search: greedy vs exact vs brute force on random small graphs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mdjax_kernels import search as S
from tests.search_reference import greedy_search_host


def random_graph(rng, num_nodes, num_edges, num_worlds, *, p_edge=0.85, p_goal=0.2, tree=False):
    """Connected random graph (a random spanning tree plus extra edges) with
    random per-edge / per-node world bitsets."""
    pairs = {(int(rng.integers(0, v)), v) for v in range(1, num_nodes)}
    if not tree:
        max_e = num_nodes * (num_nodes - 1) // 2
        while len(pairs) < min(num_edges, max_e):
            a, b = sorted(rng.choice(num_nodes, 2, replace=False).tolist())
            pairs.add((a, b))
    edges = np.array(sorted(pairs), np.int32).reshape(-1, 2)
    edge_bits = S.pack_bits_np(rng.random((len(edges), num_worlds)) < p_edge)
    goal_bits = S.pack_bits_np(rng.random((num_nodes, num_worlds)) < p_goal)
    edge_len = rng.uniform(0.1, 1.0, len(edges)).astype(np.float32)
    return edges, edge_bits, goal_bits, edge_len


def brute_force_best(edges, edge_bits, goal_bits, init, num_nodes, start=0):
    """Max success count over every simple path from ``start`` (plain DFS)."""
    adj = [[] for _ in range(num_nodes)]
    for k, (a, b) in enumerate(edges.tolist()):
        adj[a].append((b, k))
        adj[b].append((a, k))
    best = 0

    def dfs(v, bits, seen):
        nonlocal best
        best = max(best, int(np.bitwise_count(bits & goal_bits[v]).sum()))
        for u, k in adj[v]:
            if u not in seen:
                dfs(u, bits & edge_bits[k], seen | {u})

    dfs(start, init, {start})
    return best


def brute_force_success(nodes, edges_of_path, edge_free, goal, start_free):
    """Per-world check of a path with plain Python loops over worlds."""
    n = start_free.shape[0]
    out = np.zeros(n, bool)
    for i in range(n):
        ok = bool(start_free[i]) and bool(goal[nodes[-1], i])
        for e in edges_of_path:
            ok = ok and bool(edge_free[e, i])
        out[i] = ok
    return out


def check_path(res, edges, edge_bits, goal_bits, init, start=0):
    """The result is a real walk in the graph and its bits are recomputed exactly."""
    if not res.found:
        assert res.nodes.size == 0 and res.count == 0 and not res.bits.any()
        return
    assert res.nodes[0] == start
    assert len(res.edges) == len(res.nodes) - 1
    for k, e in enumerate(res.edges):
        assert {int(edges[e, 0]), int(edges[e, 1])} == {int(res.nodes[k]), int(res.nodes[k + 1])}
    assert len(set(res.nodes.tolist())) == len(res.nodes)  # simple path
    bits = S.path_bits(res.edges, res.nodes[-1], edge_bits, goal_bits, init)
    np.testing.assert_array_equal(bits, res.bits)
    assert int(np.bitwise_count(bits).sum()) == res.count


def test_pack_roundtrip():
    rng = np.random.default_rng(0)
    for n in (1, 31, 32, 33, 100):
        m = rng.random((5, n)) < 0.5
        w = S.pack_bits_np(m)
        assert w.shape == (5, S.num_words(n))
        np.testing.assert_array_equal(S.unpack_bits_np(w, num_worlds=n), m)
        np.testing.assert_array_equal(np.asarray(S.pack_bits(m)), w)
        np.testing.assert_array_equal(np.asarray(S.unpack_bits(w, num_worlds=n)), m)
        np.testing.assert_array_equal(np.asarray(S.popcount(w)), m.sum(-1))
        # bits past N stay 0
        assert int(np.bitwise_count(S.full_bits_np(n)).sum()) == n


def test_greedy_vs_exact_gap_distribution():
    """Greedy ≤ exact = brute force on 300 random small graphs; print the gap."""
    rng = np.random.default_rng(1234)
    gaps = {0: [], 2: []}
    rel = []
    skipped = 0
    for trial in range(300):
        if trial < 200:  # small sparse graphs
            v = int(rng.integers(2, 10))
            e = int(rng.integers(v - 1, 2 * v + 1))
            n = int(rng.integers(1, 70))
            edges, eb, gb, el = random_graph(rng, v, e, n)
        else:  # larger, denser, more worlds, more goal nodes
            v = int(rng.integers(10, 17))
            n = int(rng.integers(32, 97))
            edges, eb, gb, el = random_graph(rng, v, 2 * v, n, p_edge=0.8, p_goal=0.3)
        init = S.full_bits_np(n)
        nbr, eid = S.adjacency(edges, num_nodes=v)
        try:  # bounded: a graph that needs more labels is skipped (and counted)
            exact = S.exact_search(edges, eb, el, gb, init, max_labels=20_000)
        except S.LabelBudgetExceeded:
            skipped += 1
            continue
        if trial < 200:  # enumerating simple paths is exponential: small graphs only
            assert exact.count == brute_force_best(edges, eb, gb, init, v)
        check_path(exact, edges, eb, gb, init)
        for refine in gaps:
            g = S.greedy_search(nbr, eid, eb, el, gb, init, refine=refine)
            check_path(g, edges, eb, gb, init)
            assert g.count <= exact.count
            gaps[refine].append(exact.count - g.count)
            if refine == 2 and exact.count:
                rel.append((exact.count - g.count) / exact.count)
    for refine, gap in gaps.items():
        gap = np.asarray(gap)
        print(f"\ngreedy(refine={refine}) vs exact over {gap.size} graphs: optimal in {np.mean(gap == 0):.1%}, "
              f"gap histogram {np.bincount(gap).tolist()}, mean {gap.mean():.3f}, max {gap.max()}")
    print(f"refine=2 relative gap: mean {np.mean(rel):.4f}, max {np.max(rel):.3f}; "
          f"{skipped} graphs over the exact label budget skipped")
    assert skipped <= 10
    # refinement passes never hurt (pass 0 is the plain greedy)
    assert all(a >= b for a, b in zip(gaps[0], gaps[2]))


def test_greedy_equals_exact_on_trees():
    rng = np.random.default_rng(7)
    for _ in range(100):
        v = int(rng.integers(1, 14))
        n = int(rng.integers(1, 80))
        edges, eb, gb, el = random_graph(rng, v, 0, n, tree=True)
        init = S.full_bits_np(n)
        nbr, eid = S.adjacency(edges, num_nodes=v)
        g = S.greedy_search(nbr, eid, eb, el, gb, init, refine=0)
        x = S.exact_search(edges, eb, el, gb, init)
        assert g.count == x.count
        check_path(g, edges, eb, gb, init)


def test_host_twin_matches_jit():
    rng = np.random.default_rng(3)
    for _ in range(40):
        v = int(rng.integers(2, 30))
        n = int(rng.integers(1, 100))
        edges, eb, gb, el = random_graph(rng, v, 3 * v, n)
        init = S.full_bits_np(n)
        nbr, eid = S.adjacency(edges, num_nodes=v)
        a = S.greedy_search(nbr, eid, eb, el, gb, init, refine=1)
        b = greedy_search_host(nbr, eid, eb, el, gb, init, refine=1)
        assert a.count == b.count
        assert a.length == pytest.approx(b.length, rel=1e-5)


def test_host_twin_same_path_with_length_ties():
    """The jitted greedy settles nodes in the twin's heap order, (count max, length min, node id min),
    also through its per-block selection (graphs of up to 300 nodes: several blocks) and with many
    equal lengths (integer edge lengths): the same path, count and length as the heap twin."""
    rng = np.random.default_rng(11)
    for i in range(40):
        v = int(rng.integers(2, 300))
        n = int(rng.integers(1, 70))
        edges, eb, gb, _ = random_graph(rng, v, 3 * v, n, p_goal=0.05)
        el = rng.integers(1, 4, len(edges)).astype(np.float32)
        init = S.full_bits_np(n)
        nbr, eid = S.adjacency(edges, num_nodes=v)
        start = int(rng.integers(0, v))
        a = S.greedy_search(nbr, eid, eb, el, gb, init, start=start, refine=1)
        b = greedy_search_host(nbr, eid, eb, el, gb, init, start=start, refine=1)
        assert (a.count, a.length) == (b.count, b.length), i
        np.testing.assert_array_equal(a.nodes, b.nodes, err_msg=str(i))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), v=st.integers(1, 9), n=st.integers(1, 40),
       p_edge=st.floats(0.3, 1.0), p_goal=st.floats(0.0, 0.6), p_start=st.floats(0.0, 1.0))
def test_property_bits_equal_brute_force_and_pplan_le_pdet(seed, v, n, p_edge, p_goal, p_start):
    rng = np.random.default_rng(seed)
    edges, eb, gb, el = random_graph(rng, v, 2 * v, n, p_edge=p_edge, p_goal=p_goal)
    start_free = rng.random(n) < p_start
    init = S.pack_bits_np(start_free)
    nbr, eid = S.adjacency(edges, num_nodes=v)
    goal = S.unpack_bits_np(gb, num_worlds=n)
    edge_free = S.unpack_bits_np(eb, num_worlds=n)
    # p_det here: worlds whose target is reachable by some node at all
    p_det = goal.any(0).mean()
    for res in (S.greedy_search(nbr, eid, eb, el, gb, init, refine=2), S.exact_search(edges, eb, el, gb, init)):
        check_path(res, edges, eb, gb, init)
        success = S.unpack_bits_np(res.bits, num_worlds=n)
        if res.found:
            np.testing.assert_array_equal(success, brute_force_success(res.nodes, res.edges, edge_free, goal,
                                                                        start_free))
        p_plan = success.mean()
        assert 0.0 <= p_plan <= p_det
        assert not (success & ~start_free).any()


def test_no_path_results():
    edges = np.array([[0, 1], [1, 2]], np.int32)
    n = 5
    eb = S.pack_bits_np(np.ones((2, n), bool))
    el = np.ones(2, np.float32)
    init = S.full_bits_np(n)
    nbr, eid = S.adjacency(edges, num_nodes=3)
    # no goal anywhere
    gb = S.pack_bits_np(np.zeros((3, n), bool))
    for res in (S.greedy_search(nbr, eid, eb, el, gb, init), greedy_search_host(nbr, eid, eb, el, gb, init),
                S.exact_search(edges, eb, el, gb, init)):
        assert not res.found and res.nodes.size == 0 and res.count == 0
    # goal only behind an edge that is blocked in every world
    g = np.zeros((3, n), bool)
    g[2] = True
    gb = S.pack_bits_np(g)
    eb2 = S.pack_bits_np(np.array([np.ones(n, bool), np.zeros(n, bool)]))
    for res in (S.greedy_search(nbr, eid, eb2, el, gb, init), S.exact_search(edges, eb2, el, gb, init)):
        assert not res.found
    # the start itself reaches the goal: a zero-length path
    g = np.zeros((3, n), bool)
    g[0, :3] = True
    res = S.greedy_search(nbr, eid, eb, el, S.pack_bits_np(g), init)
    assert res.count == 3 and res.nodes.tolist() == [0] and res.edges.size == 0 and res.length == 0.0


def test_single_node_graph():
    n = 3
    res = S.greedy_search(*S.adjacency(np.zeros((0, 2), np.int32), num_nodes=1), np.zeros((0, 1), np.uint32),
                          np.zeros(0, np.float32), S.pack_bits_np(np.ones((1, n), bool)), S.full_bits_np(n))
    assert res.count == 3 and res.nodes.tolist() == [0]


def test_prefers_more_worlds_over_shorter():
    # 0-1-3 short but blocked in half the worlds; 0-2-3 long and free
    edges = np.array([[0, 1], [1, 3], [0, 2], [2, 3]], np.int32)
    n = 4
    free = np.ones((4, n), bool)
    free[1, :2] = False
    el = np.array([1, 1, 5, 5], np.float32)
    g = np.zeros((4, n), bool)
    g[3] = True
    args = (S.pack_bits_np(free), el, S.pack_bits_np(g), S.full_bits_np(n))
    res = S.greedy_search(*S.adjacency(edges, num_nodes=4), *args)
    assert res.nodes.tolist() == [0, 2, 3] and res.count == 4 and res.length == pytest.approx(10)
    res = S.exact_search(edges, *args)
    assert res.nodes.tolist() == [0, 2, 3] and res.count == 4
    # with the long path also blocked in one world the short one (2 worlds) loses to the long (3 worlds)
    free[3, 0] = False
    args = (S.pack_bits_np(free),) + args[1:]
    assert S.greedy_search(*S.adjacency(edges, num_nodes=4), *args).count == 3


def test_label_budget_error():
    rng = np.random.default_rng(0)
    edges, eb, gb, el = random_graph(rng, 12, 40, 64, p_edge=0.9, p_goal=0.3)
    with pytest.raises(S.LabelBudgetExceeded, match="max_labels=5"):
        S.exact_search(edges, eb, el, gb, S.full_bits_np(64), max_labels=5)


def test_no_retrace_second_call():
    rng = np.random.default_rng(5)
    edges, eb, gb, el = random_graph(rng, 8, 16, 20)
    nbr, eid = S.adjacency(edges, num_nodes=8)
    S.greedy_search(nbr, eid, eb, el, gb, S.full_bits_np(20))
    before = S.greedy_labels._cache_size()
    gb2 = S.pack_bits_np(rng.random((8, 20)) < 0.5)
    S.greedy_search(nbr, eid, eb, el, gb2, S.full_bits_np(20))
    assert S.greedy_labels._cache_size() == before


def test_greedy_loop_updates_labels_in_place():
    """Performance guard: the while body must not copy the u32[V W] label buffer
    (a copy per iteration made the search O(V·N) per step; see greedy_labels)."""
    import jax.numpy as jnp

    v, d, e, w = 64, 8, 128, 4
    args = (jnp.zeros((v, d), jnp.int32), jnp.zeros((v, d), jnp.int32), jnp.zeros((e, w), jnp.uint32),
            jnp.ones(e, jnp.float32), jnp.zeros((v, w), jnp.uint32), jnp.zeros(w, jnp.uint32), jnp.int32(0),
            jnp.int32(0))
    hlo = S.greedy_labels.lower(*args).compile().as_text()
    assert f"u32[{v},{w}]{{1,0}} copy(" not in hlo
