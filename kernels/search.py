"""Max-success search over a roadmap with per-edge world bitsets (SPEC §5).

Conventions (shared with :mod:`kernels.roadmap`):

- Worlds are packed into bitsets ``u32[... W]`` with ``W = ceil(N / 32)``;
  bit ``i`` of word ``w`` is world ``32 w + i``. Bits at or past ``N`` are 0.
- ``edge_bits: u32[E W]``: world set in which every checked configuration of
  the (undirected) edge is free. ``goal_bits: u32[V W]``: world set whose
  target the node reaches. ``init_bits: u32[W]``: worlds that take part (the
  start pose's free set, restricted to the planning worlds).
- A path ``π = (v_0 = start, …, v_K)`` succeeds in world ``i`` iff bit ``i`` is
  set in ``init ∧ ⋀_{e ∈ π} edge_bits[e] ∧ goal_bits[v_K]`` — the joint event
  of eq. (pplan_main), evaluated inside each world, never a product of
  marginals. The objective is its popcount (number of worlds).

The problem is minimum-constraint-removal-like (Hauser 2014) and NP-hard in
general. Two solvers:

* :func:`greedy_search` — best-first label propagation with **one surviving
  world set per node**, the analogue of Hauser's greedy MCR and of the paper's
  greedy A*. Nodes are settled in lexicographic order of (surviving-world
  count ↓, path length ↑), exactly like Dijkstra with that key: since the
  count never increases and the length strictly increases along an edge, a
  settled node's label is never improved later, so every node is expanded at
  most once (``≤ V`` iterations). Two exact-preserving refinements make the
  greedy goal-aware: the initial set is masked by the union of all goal sets
  (a world no node reaches can never count), and ``refine`` extra passes are
  run with the initial set masked by the goal set of one candidate terminal
  (for a fixed terminal ``t`` the objective is ``|⋀π ∧ goal[t]|``, so masking
  by ``goal[t]`` makes the greedy's priority equal that terminal's objective).
  The best terminal over all passes is returned. Each pass is one jitted
  ``lax.while_loop``; passes run one after another (vmapping them was
  slower on CPU) and a refinement pass stops as soon as no open label can
  beat the incumbent of the earlier passes, so refinement usually costs a
  fraction of a pass. A numpy + heap twin of the same algorithm, used as a
  reference by the tests, lives in ``tests/search_reference.py``.
* :func:`exact_search` — label-setting with dominance pruning: a node keeps
  every non-dominated surviving-world set (a label is dominated when a
  superset label exists at the same node; its extensions can never do
  better). Labels are expanded best-first by count, so the search stops as
  soon as no open label can beat the incumbent. Exponential in the worst case:
  ``max_labels`` bounds the work and :class:`LabelBudgetExceeded` is raised
  when it is hit. For small instances and tests.

Ties: both solvers maximise the count; the greedy prefers shorter paths among
equal counts at each node, the exact solver returns the shortest path among
the optimal labels it keeps (not necessarily the shortest optimal path).
"""

from __future__ import annotations

import heapq  # exact_search's label heap
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels import bitset
from mdjax_kernels.common import TWIN_BACKENDS, host_twin

WORD = bitset.WORD


class LabelBudgetExceeded(RuntimeError):
    """The exact search created more labels than ``max_labels``."""


class PathResult(NamedTuple):
    """A searched path.

    Attributes:
      nodes: i32[K+1] node ids from the start to the terminal; ``i32[0]`` when
        no path succeeds in any world ("no path").
      edges: i32[K] edge ids along ``nodes``.
      bits: u32[W] worlds in which the path succeeds (all 0 for no path).
      count: number of set bits in ``bits``.
      length: path length (sum of edge lengths), 0 for no path.
    """

    nodes: np.ndarray
    edges: np.ndarray
    bits: np.ndarray
    count: int
    length: float

    @property
    def found(self) -> bool:
        return self.count > 0


# -- bitsets: the codec of mdjax_kernels.bitset, under this module's names -------

num_words = bitset.num_words
pack_bits = bitset.pack
unpack_bits = bitset.unpack
popcount = bitset.popcount
pack_bits_np = bitset.pack_np
unpack_bits_np = bitset.unpack_np
full_bits_np = bitset.full_np


# -- graph helpers (host) ----------------------------------------------------

#: Values of ``backend`` in :func:`greedy_search` and :func:`adjacency`: ``"auto"`` is the compiled
#: host twin (:mod:`mdjax_kernels.search_numba`) on the CPU backend when numba is installed, else the
#: jitted kernel; both give the same bits.
BACKENDS = TWIN_BACKENDS


def _host_twin(backend: str):
    """The numba module when ``backend`` resolves to it, else None (a ValueError names a bad value)."""
    return host_twin(backend, module="search_numba")


def adjacency(edges: np.ndarray, *, num_nodes: int, backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Padded undirected adjacency of an edge list.

    Args:
      edges: i32[E 2] node pairs (undirected; no duplicates assumed).
      num_nodes: V.
      backend: :data:`BACKENDS` (``"jax"`` here: the numpy sort; the numba twin is a counting sort with
        the same output).

    Returns:
      ``(nbr, eid)``: i32[V D] neighbour ids and i32[V D] edge ids, ``-1``
      padded, ``D`` = max degree (at least 1); each node's entries in edge order, its
      ``(a, b)`` pairs as ``a`` first, then those as ``b``.
    """
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    twin = _host_twin(backend)
    if twin is not None:
        return twin.adjacency(np.ascontiguousarray(edges), int(num_nodes))
    e = edges.shape[0]
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    ids = np.concatenate([np.arange(e), np.arange(e)])
    keep = src != dst
    src, dst, ids = src[keep], dst[keep], ids[keep]
    order = np.argsort(src, kind="stable")
    src, dst, ids = src[order], dst[order], ids[order]
    deg = np.bincount(src, minlength=num_nodes)
    d = max(int(deg.max()) if deg.size else 0, 1)
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    slot = np.arange(src.size) - start[src]
    nbr = np.full((num_nodes, d), -1, np.int32)
    eid = np.full((num_nodes, d), -1, np.int32)
    nbr[src, slot] = dst
    eid[src, slot] = ids
    return nbr, eid


def trace_path(parent: np.ndarray, parent_edge: np.ndarray, terminal) -> tuple[np.ndarray, np.ndarray]:
    """Follows parent pointers from ``terminal`` back to the root.

    Args:
      parent: i32[V] parent node per node (−1 at the root / unreached).
      parent_edge: i32[V] edge to the parent.
      terminal: i32[] the node to start from.

    Returns ``(nodes i32[K+1], edges i32[K])`` from the root to ``terminal``.
    """
    nodes, edges = [int(terminal)], []
    v = int(terminal)
    for _ in range(parent.shape[0]):
        p = int(parent[v])
        if p < 0:
            break
        edges.append(int(parent_edge[v]))
        nodes.append(p)
        v = p
    return np.asarray(nodes[::-1], np.int32), np.asarray(edges[::-1], np.int32)


def path_bits(edge_ids: np.ndarray, terminal, edge_bits, goal_bits, init_bits) -> np.ndarray:
    """Success set of a given path: ``init ∧ ⋀ edge_bits[edge_ids] ∧ goal[terminal]``.

    Args:
      edge_ids: i32[K] edges along the path (may be empty).
      terminal: i32[] the terminal node id.
      edge_bits: u32[E W]; goal_bits: u32[V W]; init_bits: u32[W].

    Returns:
      u32[W].
    """
    acc = np.asarray(init_bits, np.uint32) & np.asarray(goal_bits, np.uint32)[int(terminal)]
    eb = np.asarray(edge_bits, np.uint32)
    for e in np.asarray(edge_ids, np.int64):
        acc = acc & eb[e]
    return acc


# -- greedy (jitted kernel) --------------------------------------------------

class GreedyLabels(NamedTuple):
    """One label per node after a greedy pass.

    Attributes:
      labels: u32[V W] surviving worlds on the tree path to each node.
      count: i32[V] popcount of ``labels``; -1 for nodes never reached.
      dist: f32[V] path length to each node; inf when never reached.
      parent: i32[V] predecessor node; -1 for the root and unreached nodes.
      parent_edge: i32[V] edge to the predecessor; -1 likewise.
    """

    labels: jax.Array
    count: jax.Array
    dist: jax.Array
    parent: jax.Array
    parent_edge: jax.Array


@jax.jit
def greedy_labels(nbr, eid, edge_bits, edge_len, goal_bits, init_bits, start, floor=0):
    """Best-first one-label-per-node propagation (see module docstring).

    Args:
      nbr: i32[V D] neighbour ids, -1 padded (:func:`adjacency`).
      eid: i32[V D] edge ids matching ``nbr``.
      edge_bits: u32[E W] free-world set per edge.
      edge_len: f32[E] edge lengths (positive).
      goal_bits: u32[V W] worlds whose target each node reaches.
      init_bits: u32[W] worlds at the start.
      start: i32[] start node.
      floor: i32[] a success already achieved elsewhere (e.g. by an earlier
        pass); the pass stops once no open label can exceed it.

    Returns:
      :class:`GreedyLabels`. Nodes are settled in order of
      (count ↓, length ↑); nodes whose best count is 0 are not expanded, and
      the loop stops once the best open count is below the best success of a
      settled node (no open label can match it). Unsettled nodes may hold
      tentative labels; their success never exceeds the incumbent.
    """
    # Only settled nodes store their label (one row written per iteration);
    # a tentative label is implied by (parent, parent_edge) and rebuilt when
    # the node is settled, so the loop never scatters D label rows.
    # The next node is chosen from per-block bests (blocks of ~sqrt(V) nodes,
    # :func:`_blocks`) instead of a scan of all V nodes per iteration (75 % of
    # the loop's time at V = 3000): keys only improve, so an improved
    # neighbour is merged into its block's best, and only the settled node's
    # block is rescanned. The order (count max, then length min, then the
    # lowest node id, as ``jnp.argmin`` breaks ties) is the same, so every
    # output is the same as the full scan's.
    v_count, _ = nbr.shape
    w = edge_bits.shape[1]
    bsize, nblk = _blocks(v_count)
    iota_b = jnp.arange(bsize, dtype=jnp.int32)
    labels = jnp.zeros((v_count, w), jnp.uint32)
    count = jnp.full((v_count,), -1, jnp.int32).at[start].set(popcount(init_bits))
    dist = jnp.full((v_count,), jnp.inf, jnp.float32).at[start].set(0.0)
    parent = jnp.full((v_count,), -1, jnp.int32)
    pedge = jnp.full((v_count,), -1, jnp.int32)
    done = jnp.zeros((v_count,), bool)

    def label_of(v, labels, parent, pedge):
        p = parent[v]
        from_parent = labels[jnp.maximum(p, 0)] & edge_bits[jnp.maximum(pedge[v], 0)]
        return jnp.where(p >= 0, from_parent, init_bits)

    def best_of(score, d, idx):
        """(score, dist, index) of the lexicographic best along the last axis: score max, then dist min,
        then index min (jnp.argmin's first-index rule)."""
        s = jnp.max(score, axis=-1)
        dd = jnp.where(score == s[..., None], d, jnp.inf)
        m = jnp.min(dd, axis=-1)
        i = jnp.min(jnp.where(dd == m[..., None], idx, jnp.int32(v_count)), axis=-1)
        return s, m, i

    def block_best(count, dist, done, b):
        lo = b * bsize
        sc = jnp.where(jax.lax.dynamic_slice(done, (lo,), (bsize,)), -1,
                       jax.lax.dynamic_slice(count, (lo,), (bsize,)))
        return best_of(sc, jax.lax.dynamic_slice(dist, (lo,), (bsize,)), lo + iota_b)

    def select(blk):
        bc, bd, bi = blk
        s, _, v = best_of(bc, bd, bi)
        return v, s

    def cond(state):
        # stop when no open label can reach the incumbent: a label's count
        # bounds every success below it (strict, so length ties are kept)
        return (state[-2] > 0) & (state[-2] >= state[-1]) & (state[-2] > floor)

    def body(state):
        # ``lv`` (the label of ``v``) was read at the end of the previous
        # iteration, after its writes: every buffer here is written before it
        # is read, so XLA updates the loop carries in place (no copies).
        labels, count, dist, parent, pedge, done, blk, v, lv, _, inc = state
        labels = jax.lax.dynamic_update_slice(labels, lv[None], (v, jnp.int32(0)))
        done = done.at[v].set(True)
        inc = jnp.maximum(inc, popcount(lv & goal_bits[v]))
        u, e = nbr[v], eid[v]
        valid = u >= 0
        ui = jnp.where(valid, u, 0)
        ei = jnp.where(valid, e, 0)
        c = popcount(lv[None, :] & edge_bits[ei])
        d = dist[v] + edge_len[ei]
        better = valid & ~done[ui] & ((c > count[ui]) | ((c == count[ui]) & (d < dist[ui])))
        idx = jnp.where(better, ui, v_count)
        count = count.at[idx].set(c, mode="drop")
        dist = dist.at[idx].set(d, mode="drop")
        parent = parent.at[idx].set(v.astype(jnp.int32), mode="drop")
        pedge = pedge.at[idx].set(ei, mode="drop")
        # block bests: an improved node only betters its block's best (merged in); the settled node's
        # block is rescanned (its best may have been v)
        bc, bd, bi = blk
        nb = jnp.where(better, ui // bsize, nblk)
        c_new, d_new = count[ui], dist[ui]             # the stored keys (one per node, whichever write won)
        bc2 = bc.at[nb].max(jnp.where(better, c_new, -1), mode="drop")
        top = better & (c_new == bc2[jnp.minimum(nb, nblk - 1)])
        md = jnp.full((nblk,), jnp.inf, jnp.float32).at[nb].min(jnp.where(top, d_new, jnp.inf), mode="drop")
        raised = bc2 > bc
        bd2 = jnp.where(raised, md, jnp.minimum(bd, md))
        top2 = top & (d_new == bd2[jnp.minimum(nb, nblk - 1)])
        mi = jnp.full((nblk,), v_count, jnp.int32).at[nb].min(jnp.where(top2, ui, v_count), mode="drop")
        bi2 = jnp.where(raised | (bd2 < bd), mi, jnp.minimum(bi, mi))
        b = v // bsize
        s0, d0, i0 = block_best(count, dist, done, b)
        blk = (bc2.at[b].set(s0), bd2.at[b].set(d0), bi2.at[b].set(i0))
        v2, best = select(blk)
        return labels, count, dist, parent, pedge, done, blk, v2, label_of(v2, labels, parent, pedge), best, inc

    sc0 = jnp.where(done, -1, count).reshape(nblk, bsize)
    blk0 = best_of(sc0, dist.reshape(nblk, bsize), jnp.arange(v_count, dtype=jnp.int32).reshape(nblk, bsize))
    v0, best0 = select(blk0)
    state = (labels, count, dist, parent, pedge, done, blk0, v0, init_bits, best0, jnp.int32(0))
    labels, count, dist, parent, pedge, done, *_ = jax.lax.while_loop(cond, body, state)
    # tentative nodes: rebuild their label from the (settled) parent
    rebuilt = labels[jnp.maximum(parent, 0)] & edge_bits[jnp.maximum(pedge, 0)]
    rebuilt = jnp.where((parent >= 0)[:, None], rebuilt, init_bits[None])
    labels = jnp.where((done | (count < 0))[:, None], labels, rebuilt)
    return GreedyLabels(labels, count, dist, parent, pedge)


def _blocks(v: int):
    """(block size, blocks): about sqrt(V) each, powers of two when V is one."""
    b = 1 << ((max(int(v), 1).bit_length()) // 2)
    while v % b:
        b //= 2
    return b, v // b


def _candidate_inits(goal_bits: np.ndarray, init_bits: np.ndarray, refine: int) -> np.ndarray:
    """Pass 0: init ∧ ⋁goal; passes 1..refine: init ∧ goal[t] for the
    ``refine`` distinct goal sets of largest popcount."""
    union = np.bitwise_or.reduce(goal_bits, axis=0) if goal_bits.shape[0] else np.zeros_like(init_bits)
    inits = [init_bits & union]
    if refine > 0:
        g = goal_bits & init_bits[None]
        cnt = np.bitwise_count(g).sum(-1).astype(np.int64)
        seen = set()
        for v in np.argsort(-cnt, kind="stable"):
            if cnt[v] == 0 or len(inits) > refine:
                break
            key = g[v].tobytes()
            if key in seen:
                continue
            seen.add(key)
            inits.append(g[v])
    return np.stack(inits).astype(np.uint32)


def greedy_search(nbr, eid, edge_bits, edge_len, goal_bits, init_bits, *, start: int = 0,
                  refine: int = 2, backend: str = "auto") -> PathResult:
    """Greedy max-success path (host wrapper around the jitted kernel).

    Args:
      nbr: i32[V D] neighbour ids, -1 padded (:func:`adjacency`).
      eid: i32[V D] edge ids matching ``nbr``.
      edge_bits: u32[E W] free-world set per edge.
      edge_len: f32[E] edge lengths.
      goal_bits: u32[V W] worlds whose target each node reaches.
      init_bits: u32[W] participating worlds (e.g. start free ∧ planning split).
      start: start node id.
      refine: number of extra goal-masked passes (0 = plain greedy).
      backend: :data:`BACKENDS`: each pass by the jitted :func:`greedy_labels` or by its compiled host
        twin (:func:`mdjax_kernels.search_numba.greedy_labels`, the default on CPU); the same bits.

    Returns:
      :class:`PathResult`; ``count == 0`` and empty ``nodes`` for no path.
    """
    goal_bits = np.asarray(goal_bits, np.uint32)
    init_bits = np.asarray(init_bits, np.uint32)
    v_count, w = goal_bits.shape[0], init_bits.shape[0]
    inits = _candidate_inits(goal_bits, init_bits, refine)
    twin = _host_twin(backend)
    if twin is not None:
        nbr, eid = np.ascontiguousarray(nbr, np.int32), np.ascontiguousarray(eid, np.int32)
        ebits = np.ascontiguousarray(np.asarray(edge_bits, np.uint32).reshape(-1, w))
        elen = np.ascontiguousarray(np.asarray(edge_len, np.float32).reshape(-1))
        goal_c = np.ascontiguousarray(goal_bits)
        if ebits.shape[0] == 0:   # no edge: one empty row, never read (eid is all -1)
            ebits, elen = np.zeros((1, w), np.uint32), np.ones(1, np.float32)

        def run(init, floor):
            return GreedyLabels(*twin.greedy_labels(nbr, eid, ebits, elen, goal_c, np.ascontiguousarray(init),
                                                    int(start), int(floor)))
        return _best_of_passes(run, inits, goal_bits, v_count, w)
    # Pad every axis to a power of two (pad nodes unreachable, pad edges and
    # words empty) so that graphs of similar size share one compilation.
    nbr, eid = np.asarray(nbr, np.int32), np.asarray(eid, np.int32)
    ebits = np.asarray(edge_bits, np.uint32).reshape(-1, w)
    elen = np.asarray(edge_len, np.float32).reshape(-1)
    vp, dp, ep, wp = (_bucket(x) for x in (v_count, nbr.shape[1], ebits.shape[0], w))
    graph = (jnp.asarray(_pad(nbr, (vp, dp), -1)), jnp.asarray(_pad(eid, (vp, dp), -1)),
             jnp.asarray(_pad(ebits, (ep, wp), 0)), jnp.asarray(_pad(elen, (ep,), 1.0)))
    goal_j = jnp.asarray(_pad(goal_bits, (vp, wp), 0))

    def run(init, floor):
        return greedy_labels(*graph, goal_j, jnp.asarray(_pad(init, (wp,), 0)), jnp.int32(start), jnp.int32(floor))
    return _best_of_passes(run, inits, goal_bits, v_count, w)


def _best_of_passes(run, inits, goal_bits, v_count: int, w: int) -> PathResult:
    """The best terminal over the passes ``run(init, floor) -> GreedyLabels`` (rows past ``v_count`` and
    words past ``w`` are padding) of :func:`greedy_search`."""
    best, best_len, found = 0, np.inf, None
    # Passes run one after another (measured faster on CPU than vmapping
    # them); a later pass only looks for strictly better terminals, so it
    # stops as soon as its open counts drop to the incumbent.
    for p, init in enumerate(inits):
        if p > 0 and int(np.bitwise_count(init).sum()) <= best:
            continue
        out = run(init, best if p > 0 else 0)
        count = np.asarray(out.count)[:v_count]
        labels = np.asarray(out.labels)[:v_count, :w]
        dist = np.asarray(out.dist)[:v_count]
        succ = np.where(count >= 0, np.bitwise_count(labels & goal_bits).sum(-1).astype(np.int64), -1)
        top = int(succ.max())
        if top <= 0:
            continue
        cand = np.flatnonzero(succ == top)
        t = int(cand[np.argmin(dist[cand])])
        if top > best or (top == best and dist[t] < best_len):
            best, best_len, found = top, float(dist[t]), (out, t)
    if found is None:
        return no_path(w)
    out, t = found
    nodes, edges = trace_path(np.asarray(out.parent), np.asarray(out.parent_edge), t)
    bits = np.asarray(out.labels)[t, :w] & goal_bits[t]  # indexed on the host (no eager per-shape compile)
    return PathResult(nodes, edges, bits, int(best), best_len)


def _bucket(n: int, minimum: int = 4) -> int:
    return max(minimum, 1 << max(int(n) - 1, 0).bit_length())


def _pad(a: np.ndarray, shape: tuple[int, ...], value) -> np.ndarray:
    out = np.full(shape, value, a.dtype)
    out[tuple(slice(0, k) for k in a.shape)] = a
    return out


def no_path(w: int) -> PathResult:
    """The defined "no path" result over ``w`` words."""
    return PathResult(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(w, np.uint32), 0, 0.0)


# -- exact (host) ------------------------------------------------------------

def _to_int(row: np.ndarray) -> int:
    return int.from_bytes(np.ascontiguousarray(row, dtype="<u4").tobytes(), "little")


def _from_int(x: int, w: int) -> np.ndarray:
    return np.frombuffer(x.to_bytes(4 * w, "little"), dtype="<u4").astype(np.uint32)


def exact_search(edges, edge_bits, edge_len, goal_bits, init_bits, *, start: int = 0,
                 max_labels: int = 200_000) -> PathResult:
    """Exact max-success path by label setting with dominance pruning.

    Args:
      edges: i32[E 2] undirected edges.
      edge_bits: u32[E W]; edge_len: f32[E]; goal_bits: u32[V W];
      init_bits: u32[W]; start: start node.
      max_labels: label budget.

    Returns:
      :class:`PathResult` with the maximum count over all paths from
      ``start``.

    Raises:
      LabelBudgetExceeded: more than ``max_labels`` labels were created.
    """
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    goal_bits = np.asarray(goal_bits, np.uint32)
    init_bits = np.asarray(init_bits, np.uint32)
    edge_len = np.asarray(edge_len, np.float64)
    v_count, w = goal_bits.shape[0], init_bits.shape[0]
    eb = [_to_int(r) for r in np.asarray(edge_bits, np.uint32)]
    gb = [_to_int(r) for r in goal_bits]
    union = 0
    for g in gb:
        union |= g
    adj: list[list[tuple[int, int]]] = [[] for _ in range(v_count)]
    for k, (a, b) in enumerate(edges.tolist()):
        if a != b:
            adj[a].append((b, k))
            adj[b].append((a, k))
    init = _to_int(init_bits) & union
    # label: (bits, length, node, parent label, edge)
    lab_bits, lab_len, lab_node, lab_par, lab_edge = [init], [0.0], [int(start)], [-1], [-1]
    alive = [True]
    at_node: list[list[int]] = [[] for _ in range(v_count)]
    at_node[start].append(0)
    heap = [(-init.bit_count(), 0.0, 0)]
    best_count, best_len, best_lab = 0, np.inf, -1
    while heap:
        negc, length, i = heapq.heappop(heap)
        if not alive[i]:
            continue
        if -negc < best_count or (-negc == best_count and best_count > 0 and length >= best_len):
            break
        v, bits = lab_node[i], lab_bits[i]
        s = (bits & gb[v]).bit_count()
        if s > best_count or (s == best_count and s > 0 and length < best_len):
            best_count, best_len, best_lab = s, length, i
        for u, k in adj[v]:
            nb = bits & eb[k]
            if nb == 0:
                continue
            here = at_node[u]
            if any(alive[j] and (lab_bits[j] | nb) == lab_bits[j] for j in here):
                continue
            keep = []
            for j in here:
                if alive[j] and (lab_bits[j] | nb) == nb:
                    alive[j] = False
                elif alive[j]:
                    keep.append(j)
            if len(lab_bits) >= max_labels:
                raise LabelBudgetExceeded(
                    f"exact_search: label budget max_labels={max_labels} exceeded "
                    f"(V={v_count}, E={edges.shape[0]}, N≤{32 * w}); use greedy_search or raise the budget")
            j = len(lab_bits)
            lab_bits.append(nb)
            lab_len.append(length + float(edge_len[k]))
            lab_node.append(u)
            lab_par.append(i)
            lab_edge.append(k)
            alive.append(True)
            keep.append(j)
            at_node[u] = keep
            heapq.heappush(heap, (-nb.bit_count(), lab_len[j], j))
    if best_count == 0:
        return no_path(w)
    nodes, eids = [], []
    j = best_lab
    while j >= 0:
        nodes.append(lab_node[j])
        if lab_edge[j] >= 0:
            eids.append(lab_edge[j])
        j = lab_par[j]
    bits = _from_int(lab_bits[best_lab] & gb[lab_node[best_lab]], w)
    return PathResult(np.asarray(nodes[::-1], np.int32), np.asarray(eids[::-1], np.int32), bits,
                      best_count, float(best_len))
