"""The greedy max-success pass and the adjacency build compiled by numba: the CPU twin of
:func:`mdjax_kernels.search.greedy_labels` (and of :func:`mdjax_kernels.search.adjacency`).

Why a second implementation: the greedy pass settles one node per step, up to V steps in sequence
(V = 1500-3000 roadmap nodes). Under XLA each step is one iteration of a ``lax.while_loop`` with a few
scatters and a block rescan, a few microseconds each on CPU; here each step is a heap pop and a loop
over the node's neighbours. On the quick and full reproduce roadmaps (27 and 26 captured passes) one
pass took 3.4-7.6 ms under XLA and 0.44-1.15 ms here, with every output bit-identical.

Same algorithm, same order: a node is settled in the order (count max, then length min, then the
lowest node id), exactly the order of the jitted kernel's block bests (its ``best_of``); a binary heap
of (count, length, node) entries with stale entries skipped on pop yields that order, because an entry
is current exactly when it equals the node's stored key and keys only improve. Lengths are float32
sums in the same order (``dist[v] + edge_len[e]``), so they round the same. The tests compare every
output array with the jitted kernel's bit for bit (``tests/test_search_numba.py``).

Host code, not a jit/vmap kernel: :func:`mdjax_kernels.search.greedy_search` calls it on the CPU
backend (``backend="auto"``) and keeps the jitted kernel for accelerators and ``backend="jax"``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _pop(x):
    """Set bits of one uint32 word."""
    x = np.uint32(x)
    x = x - ((x >> np.uint32(1)) & np.uint32(0x55555555))
    x = (x & np.uint32(0x33333333)) + ((x >> np.uint32(2)) & np.uint32(0x33333333))
    x = (x + (x >> np.uint32(4))) & np.uint32(0x0F0F0F0F)
    return np.int32(((np.uint64(x) * np.uint64(0x01010101)) >> np.uint64(24)) & np.uint64(0xFF))


@numba.njit(cache=True, nogil=True, inline="always")
def _before(c1, d1, i1, c2, d2, i2):
    """(c1, d1, i1) is settled before (c2, d2, i2): count max, then length min, then node id min."""
    if c1 != c2:
        return c1 > c2
    if d1 != d2:
        return d1 < d2
    return i1 < i2


@numba.njit(cache=True, nogil=True, inline="always")
def _swap(hc, hd, hi, a, b):
    """Swaps heap entries ``a`` and ``b`` (count, length and node arrays)."""
    hc[a], hc[b] = hc[b], hc[a]
    hd[a], hd[b] = hd[b], hd[a]
    hi[a], hi[b] = hi[b], hi[a]


@numba.njit(cache=True, nogil=True)
def greedy_labels(nbr, eid, edge_bits, edge_len, goal_bits, init_bits, start, floor):
    """:func:`mdjax_kernels.search.greedy_labels` on numpy arrays (the same arguments, unpadded allowed);
    returns ``(labels u32[V W], count i32[V], dist f32[V], parent i32[V], parent_edge i32[V])``."""
    v_count, deg = nbr.shape
    w = edge_bits.shape[1]
    labels = np.zeros((v_count, w), np.uint32)
    count = np.full(v_count, -1, np.int32)
    dist = np.full(v_count, np.inf, np.float32)
    parent = np.full(v_count, -1, np.int32)
    pedge = np.full(v_count, -1, np.int32)
    done = np.zeros(v_count, np.bool_)
    c0 = np.int32(0)
    for k in range(w):
        c0 += _pop(init_bits[k])
    count[start] = c0
    dist[start] = np.float32(0.0)
    # the heap: one entry per key improvement (at most 1 + 2E), stale entries skipped when popped
    size = 1 + nbr.size
    hc = np.empty(size, np.int32)
    hd = np.empty(size, np.float32)
    hi = np.empty(size, np.int32)
    hc[0], hd[0], hi[0] = c0, np.float32(0.0), start
    n = 1
    inc = 0
    lv = np.empty(w, np.uint32)
    while n > 0:
        c, d, v = hc[0], hd[0], hi[0]
        n -= 1
        if n > 0:  # the last entry to the root, sifted down
            hc[0], hd[0], hi[0] = hc[n], hd[n], hi[n]
            j = 0
            while True:
                a = 2 * j + 1
                if a >= n:
                    break
                b = a
                if a + 1 < n and _before(hc[a + 1], hd[a + 1], hi[a + 1], hc[a], hd[a], hi[a]):
                    b = a + 1
                if not _before(hc[b], hd[b], hi[b], hc[j], hd[j], hi[j]):
                    break
                _swap(hc, hd, hi, j, b)
                j = b
        if done[v] or count[v] != c or dist[v] != d:
            continue
        # the kernel's loop condition on the best open label (the heap top is that label)
        if not (c > 0 and c >= inc and c > floor):
            break
        p = parent[v]
        if p >= 0:
            e0 = pedge[v]
            for k in range(w):
                lv[k] = labels[p, k] & edge_bits[e0, k]
        else:
            for k in range(w):
                lv[k] = init_bits[k]
        g = 0
        for k in range(w):
            labels[v, k] = lv[k]
            g += _pop(lv[k] & goal_bits[v, k])
        done[v] = True
        if g > inc:
            inc = g
        dv = dist[v]
        for jj in range(deg):
            u = nbr[v, jj]
            if u < 0 or done[u]:
                continue
            e = eid[v, jj]
            cu = np.int32(0)
            for k in range(w):
                cu += _pop(lv[k] & edge_bits[e, k])
            du = np.float32(dv + edge_len[e])
            if cu > count[u] or (cu == count[u] and du < dist[u]):
                count[u], dist[u], parent[u], pedge[u] = cu, du, v, e
                j = n
                n += 1
                hc[j], hd[j], hi[j] = cu, du, u
                while j > 0:  # sift up
                    q = (j - 1) // 2
                    if not _before(hc[j], hd[j], hi[j], hc[q], hd[q], hi[q]):
                        break
                    _swap(hc, hd, hi, j, q)
                    j = q
    # tentative nodes: their label rebuilt from the (settled) parent, as the kernel does after its loop
    for u in range(v_count):
        if not done[u] and count[u] >= 0:
            p = parent[u]
            if p >= 0:
                e0 = pedge[u]
                for k in range(w):
                    labels[u, k] = labels[p, k] & edge_bits[e0, k]
            else:
                for k in range(w):
                    labels[u, k] = init_bits[k]
    return labels, count, dist, parent, pedge


@numba.njit(cache=True, nogil=True)
def adjacency(edges, num_nodes):
    """:func:`mdjax_kernels.search.adjacency` (``edges: i64[E 2]``): the same ``(nbr, eid)``, each node's
    entries in the same order (a stable counting sort of the directed pairs by source)."""
    e = edges.shape[0]
    deg = np.zeros(num_nodes, np.int64)
    for k in range(e):
        a, b = edges[k, 0], edges[k, 1]
        if a != b:
            deg[a] += 1
            deg[b] += 1
    d = 1
    for v in range(num_nodes):
        if deg[v] > d:
            d = deg[v]
    nbr = np.full((num_nodes, d), -1, np.int32)
    eid = np.full((num_nodes, d), -1, np.int32)
    fill = np.zeros(num_nodes, np.int64)
    # the directed pairs in the reference's order: every (a -> b) first, then every (b -> a)
    for k in range(e):
        a, b = edges[k, 0], edges[k, 1]
        if a != b:
            nbr[a, fill[a]] = b
            eid[a, fill[a]] = k
            fill[a] += 1
    for k in range(e):
        a, b = edges[k, 0], edges[k, 1]
        if a != b:
            nbr[b, fill[b]] = a
            eid[b, fill[b]] = k
            fill[b] += 1
    return nbr, eid
