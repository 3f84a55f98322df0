"""The compiled host twin of the greedy pass (:mod:`mdjax_kernels.search_numba`) against the jitted
kernel, bit for bit: every output array of one pass, and the whole :func:`greedy_search` result, on
random graphs with length ties (integer lengths), duplicate goal sets, several words, a floor, an
empty start set, unreachable nodes and padded inputs; and its adjacency against the numpy one."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mdjax_kernels import search as S
from tests.search_reference import greedy_search_host
from tests.test_search import random_graph

pytest.importorskip("numba")
from mdjax_kernels import search_numba as SN  # noqa: E402


def same_bits(a, b):
    for name, x, y in zip(S.GreedyLabels._fields, a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def graph_case(rng, v, e, n, *, ties: bool):
    edges, eb, gb, el = random_graph(rng, v, e, n, p_edge=float(rng.uniform(0.5, 0.98)),
                                     p_goal=float(rng.uniform(0.05, 0.5)))
    if ties:   # few distinct lengths: equal counts and equal lengths meet, the node id decides
        el = rng.integers(1, 4, len(el)).astype(np.float32)
    return edges, eb, gb, el


@pytest.mark.parametrize("seed", range(6))
def test_one_pass_equals_the_jitted_kernel_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for trial in range(25):
        v = int(rng.integers(1, 120))
        e = int(rng.integers(max(v - 1, 0), 4 * v + 1))
        n = int(rng.choice([1, 5, 32, 33, 70, 100]))
        edges, eb, gb, el = graph_case(rng, v, e, n, ties=trial % 2 == 0)
        nbr, eid = S.adjacency(edges, num_nodes=v, backend="jax")
        w = eb.shape[1] if eb.size else S.num_words(n)
        init = S.pack_bits_np(rng.random(n) < rng.uniform(0.0, 1.0))
        floor = int(rng.integers(0, 4)) if trial % 3 == 0 else 0
        start = int(rng.integers(0, v))
        if eb.shape[0] == 0:
            eb, el = np.zeros((1, w), np.uint32), np.ones(1, np.float32)
        # the kernel on padded inputs (as greedy_search pads them), the twin on the unpadded ones
        vp, dp, ep, wp = (S._bucket(x) for x in (v, nbr.shape[1], eb.shape[0], w))
        args = (S._pad(nbr, (vp, dp), -1), S._pad(eid, (vp, dp), -1), S._pad(eb, (ep, wp), 0),
                S._pad(el, (ep,), 1.0), S._pad(gb, (vp, wp), 0), S._pad(init, (wp,), 0))
        ref = S.greedy_labels(*(jnp.asarray(a) for a in args), jnp.int32(start), jnp.int32(floor))
        ref = S.GreedyLabels(*(np.asarray(a) for a in ref))
        got = S.GreedyLabels(*SN.greedy_labels(nbr, eid, np.ascontiguousarray(eb), el, np.ascontiguousarray(gb),
                                               init, start, floor))
        ref = S.GreedyLabels(ref.labels[:v, :w], ref.count[:v], ref.dist[:v], ref.parent[:v], ref.parent_edge[:v])
        same_bits(got, ref)
        # and the twin on the padded inputs too
        pad = S.GreedyLabels(*SN.greedy_labels(*args, start, floor))
        same_bits(S.GreedyLabels(pad.labels[:v, :w], pad.count[:v], pad.dist[:v], pad.parent[:v],
                                 pad.parent_edge[:v]), ref)


@pytest.mark.parametrize("refine", [0, 1, 2, 4])
def test_greedy_search_backends_agree_and_match_the_heap_reference(refine):
    rng = np.random.default_rng(100 + refine)
    for trial in range(30):
        v = int(rng.integers(2, 200))
        e = int(rng.integers(v - 1, 5 * v))
        n = int(rng.choice([3, 32, 64, 100]))
        edges, eb, gb, el = graph_case(rng, v, e, n, ties=trial % 2 == 1)
        init = S.pack_bits_np(rng.random(n) < 0.9)
        nbr, eid = S.adjacency(edges, num_nodes=v)
        a = S.greedy_search(nbr, eid, eb, el, gb, init, refine=refine, backend="jax")
        b = S.greedy_search(nbr, eid, eb, el, gb, init, refine=refine, backend="numba")
        c = greedy_search_host(nbr, eid, eb, el, gb, init, refine=refine)
        for x in (b, c):
            np.testing.assert_array_equal(x.nodes, a.nodes)
            np.testing.assert_array_equal(x.edges, a.edges)
            np.testing.assert_array_equal(x.bits, a.bits)
            assert x.count == a.count and np.float32(x.length) == np.float32(a.length)


def test_adjacency_twin_equals_numpy():
    rng = np.random.default_rng(7)
    for trial in range(40):
        v = int(rng.integers(1, 60))
        e = int(rng.integers(0, 3 * v + 1))
        edges = rng.integers(0, v, (e, 2)).astype(np.int32)   # self loops and repeated pairs included
        a = S.adjacency(edges, num_nodes=v, backend="jax")
        b = S.adjacency(edges, num_nodes=v, backend="numba")
        for x, y in zip(a, b):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)


def test_no_edges_and_an_empty_start_set():
    nbr, eid = S.adjacency(np.zeros((0, 2), np.int32), num_nodes=3)
    gb = S.pack_bits_np(np.ones((3, 5), bool))
    for init in (S.full_bits_np(5), np.zeros(1, np.uint32)):
        a = S.greedy_search(nbr, eid, np.zeros((0, 1), np.uint32), np.zeros(0, np.float32), gb, init, backend="jax")
        b = S.greedy_search(nbr, eid, np.zeros((0, 1), np.uint32), np.zeros(0, np.float32), gb, init,
                            backend="numba")
        assert a.count == b.count and a.nodes.tolist() == b.nodes.tolist()


def test_a_bad_backend_is_named():
    with pytest.raises(ValueError, match="backend"):
        S.greedy_search(*S.adjacency(np.array([[0, 1]]), num_nodes=2), np.ones((1, 1), np.uint32),
                        np.ones(1, np.float32), np.ones((2, 1), np.uint32), np.ones(1, np.uint32), backend="gpu")
