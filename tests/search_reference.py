"""Test-only reference for the jitted max-success search: a numpy + heap greedy.

The same algorithm and tie-breaking as :func:`mdjax_kernels.search.greedy_search`,
written with Python loops and ``heapq`` so the jitted solver has an
independent implementation to be compared with.
"""

from __future__ import annotations

import heapq

import numpy as np

from mdjax_kernels import search as S


def greedy_search_host(nbr, eid, edge_bits, edge_len, goal_bits, init_bits, *, start: int = 0,
                       refine: int = 2) -> S.PathResult:
    """Host (numpy + heap) implementation of :func:`mdjax_kernels.search.greedy_search`.

    Same algorithm and tie-breaking; kept as a reference and for timing.
    """
    nbr, eid = np.asarray(nbr), np.asarray(eid)
    edge_bits = np.asarray(edge_bits, np.uint32)
    edge_len = np.asarray(edge_len, np.float32)
    goal_bits = np.asarray(goal_bits, np.uint32)
    init_bits = np.asarray(init_bits, np.uint32)
    v_count, w = goal_bits.shape[0], init_bits.shape[0]
    best = (0, np.inf, None)
    for p, init in enumerate(S._candidate_inits(goal_bits, init_bits, refine)):
        floor = best[0] if p > 0 else 0
        if p > 0 and int(np.bitwise_count(init).sum()) <= floor:
            continue
        labels = np.zeros((v_count, w), np.uint32)
        count = np.full(v_count, -1, np.int64)
        dist = np.full(v_count, np.inf, np.float32)
        parent = np.full(v_count, -1, np.int32)
        pedge = np.full(v_count, -1, np.int32)
        done = np.zeros(v_count, bool)
        labels[start], count[start], dist[start] = init, np.bitwise_count(init).sum(), 0.0
        heap = [(-int(count[start]), 0.0, int(start))]
        inc = 0
        while heap:
            negc, d0, v = heapq.heappop(heap)
            if done[v] or -negc != count[v] or d0 != dist[v]:
                continue
            if count[v] <= 0 or count[v] < inc or count[v] <= floor:
                break
            done[v] = True
            inc = max(inc, int(np.bitwise_count(labels[v] & goal_bits[v]).sum()))
            m = nbr[v] >= 0
            u, e = nbr[v][m], eid[v][m]
            new = labels[v] & edge_bits[e]
            c = np.bitwise_count(new).sum(-1).astype(np.int64)
            d = (dist[v] + edge_len[e]).astype(np.float32)
            better = ~done[u] & ((c > count[u]) | ((c == count[u]) & (d < dist[u])))
            u, e, new, c, d = u[better], e[better], new[better], c[better], d[better]
            labels[u], count[u], dist[u], parent[u], pedge[u] = new, c, d, v, e
            for uu, cc, dd in zip(u.tolist(), c.tolist(), d.tolist()):
                heapq.heappush(heap, (-cc, dd, uu))
        succ = np.where(count >= 0, np.bitwise_count(labels & goal_bits).sum(-1).astype(np.int64), -1)
        top = succ.max()
        if top <= 0:
            continue
        cand = np.flatnonzero(succ == top)
        t = int(cand[np.argmin(dist[cand])])
        if top > best[0] or (top == best[0] and dist[t] < best[1]):
            nodes, edges = S.trace_path(parent, pedge, t)
            best = (int(top), float(dist[t]), S.PathResult(nodes, edges, labels[t] & goal_bits[t], int(top),
                                                         float(dist[t])))
    return best[2] if best[2] is not None else S.no_path(w)
