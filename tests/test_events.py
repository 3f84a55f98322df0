"""Event kernels and the estimators facade against numpy loops and scipy."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, Delaunay

from mdjax_kernels import events
from mdjax_kernels.common import label_mask
from mdjax import estimators
from mdjax.tasks import SearchVolume
from mdjax.worlds import Worlds


def random_worlds(rng, shape, *, pad_frac=0.3, extent=4.0):
    """f32[... M 4] with labels in {-1, 0..11}; pad rows have xyz 0."""
    pts = rng.uniform(-extent / 2, extent / 2, (*shape, 4)).astype(np.float32)
    lab = rng.integers(0, 12, shape)
    lab = np.where(rng.uniform(size=shape) < pad_frac, -1, lab)
    pts[..., 3] = lab
    pts[lab == -1, :3] = 0.0
    return pts


def random_convex_polygon(rng, count=12, scale=2.0):
    """CCW convex polygon: the hull of random points (scipy orders 2-D hull vertices CCW)."""
    xy = rng.uniform(-scale, scale, (count, 2))
    return xy[ConvexHull(xy).vertices].astype(np.float32)


# -- reference loops ----------------------------------------------------------
def ref_in_aabb(p, box):
    return all(box[a] <= p[a] <= box[a + 3] for a in range(3))


def ref_detected(world, label, inside=lambda p: True):
    return any(row[3] == label and inside(row[:3]) for row in world)


# -- membership ---------------------------------------------------------------
def test_in_aabb_matches_loop():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    box = np.array([-0.3, -0.5, -0.2, 0.4, 0.6, 0.9], np.float32)
    got = np.asarray(events.in_aabb(jnp.asarray(xyz), jnp.asarray(box)))
    assert got.tolist() == [ref_in_aabb(p, box) for p in xyz]
    # Inclusive boundary.
    assert bool(events.in_aabb(jnp.asarray(box[:3]), jnp.asarray(box)))


def test_in_convex_prism_matches_scipy_delaunay():
    rng = np.random.default_rng(1)
    for _ in range(5):
        poly = random_convex_polygon(rng)
        xyz = rng.uniform(-2.5, 2.5, (800, 3)).astype(np.float32)
        z = np.array([-0.5, 1.0], np.float32)
        ref = (Delaunay(poly.astype(np.float64)).find_simplex(xyz[:, :2].astype(np.float64)) >= 0)
        ref &= (xyz[:, 2] >= z[0]) & (xyz[:, 2] <= z[1])
        got = np.asarray(events.in_convex_prism(jnp.asarray(xyz), jnp.asarray(poly), jnp.asarray(z)))
        assert (got == ref).mean() >= 0.999  # only points within float error of an edge may differ
        assert (got == ref).sum() >= len(ref) - 1


_in_polygon = jax.jit(events.in_convex_polygon)
_p_det_aabb = jax.jit(events.p_det_aabb)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), extra=st.sampled_from([0, 1, 5]))
def test_polygon_padding_invariance(seed, extra):
    rng = np.random.default_rng(seed)
    poly = random_convex_polygon(rng, count=int(rng.integers(3, 10)))
    padded = events.pad_polygon(poly, size=poly.shape[0] + extra)
    xy = jnp.asarray(rng.uniform(-2.5, 2.5, (200, 2)).astype(np.float32))
    np.testing.assert_array_equal(_in_polygon(xy, jnp.asarray(poly)), _in_polygon(xy, padded))
    # Vertices themselves are inside (inclusive test), also after padding.
    assert bool(jnp.all(_in_polygon(padded, padded)))


# -- predicates and rates -------------------------------------------------------
def test_detected_and_rates_match_loops():
    rng = np.random.default_rng(2)
    w = random_worlds(rng, (20, 40))
    box = np.array([-1, -1, -1, 0.5, 0.5, 0.5], np.float32)
    poly = random_convex_polygon(rng)
    z = np.array([-1.0, 1.0], np.float32)
    inside_poly = Delaunay(poly.astype(np.float64))
    for label in (1, 5, 11):
        ref = [ref_detected(x, label) for x in w]
        ref_box = [ref_detected(x, label, lambda p: ref_in_aabb(p, box)) for x in w]
        ref_poly = [ref_detected(x, label, lambda p: inside_poly.find_simplex(p[:2]) >= 0 and z[0] <= p[2] <= z[1])
                    for x in w]
        got = jax.vmap(events.detected, in_axes=(0, None))(jnp.asarray(w), label)
        assert np.asarray(got).tolist() == ref
        assert float(events.p_det(jnp.asarray(w), label)) == pytest.approx(np.mean(ref))
        assert float(events.p_det_aabb(jnp.asarray(w), label, jnp.asarray(box))) == pytest.approx(np.mean(ref_box))
        assert float(events.p_det_prism(jnp.asarray(w), label, jnp.asarray(poly), jnp.asarray(z))) == \
            pytest.approx(np.mean(ref_poly))


def test_jit_equals_eager_and_no_retrace():
    rng = np.random.default_rng(3)
    w = jnp.asarray(random_worlds(rng, (8, 30)))
    eager = events.p_det(w, 3)
    jitted = jax.jit(events.p_det)
    assert float(jitted(w, 3)) == float(eager)
    jitted(w, 4)  # a different label is a traced value
    assert jitted._cache_size() == 1


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), extra=st.sampled_from([1, 13]))
def test_padding_and_world_permutation_invariance(seed, extra):
    rng = np.random.default_rng(seed)
    w = random_worlds(rng, (10, 25))
    pad = np.zeros((10, extra, 4), np.float32)
    pad[..., 3] = -1
    wp = np.concatenate([w, pad], axis=1)
    perm = rng.permutation(10)
    box = jnp.asarray(np.array([-1, -1, -1, 1, 1, 1], np.float32))
    for label in (0, 2, 11):
        a = float(_p_det_aabb(jnp.asarray(w), label, box))
        assert float(_p_det_aabb(jnp.asarray(wp), label, box)) == a
        assert float(_p_det_aabb(jnp.asarray(w[perm]), label, box)) == a
        assert 0.0 <= a <= 1.0


def test_all_padding_world_is_never_detected():
    w = np.zeros((3, 10, 4), np.float32)
    w[..., 3] = -1
    assert float(events.p_det(jnp.asarray(w), 0)) == 0.0
    assert estimators.p_det(w, "bed").value == 0.0


# -- facade ---------------------------------------------------------------------
def test_facade_p_det_per_task_labels():
    rng = np.random.default_rng(4)
    w = random_worlds(rng, (3, 15, 20))
    labels = ["bed", "tv", 7]
    ests = estimators.p_det(Worlds.from_numpy(w), labels, method="clopper_pearson", delta=0.1)
    for t, (e, lab) in enumerate(zip(ests, [1, 10, 7])):
        k = sum(ref_detected(x, lab) for x in w[t])
        assert e.value == pytest.approx(k / 15) and e.n == 15 and e.method == "clopper_pearson"
        assert e.lo <= e.value <= e.hi and e.delta == 0.1
    single = estimators.p_det(w[0], "bed")
    assert single.value == ests[0].value
    json.dumps([e.to_json() for e in ests])
    size = estimators._detected_tn._cache_size()
    estimators.p_det(w, ["tv", "sink", "bed"])          # same shapes, other labels: no recompilation
    assert estimators._detected_tn._cache_size() == size


def test_facade_p_det_reg_aabb_and_volume():
    rng = np.random.default_rng(5)
    w = random_worlds(rng, (2, 30, 25))
    box = [-1.0, -1.0, -1.0, 0.5, 0.5, 1.0]
    vol = SearchVolume.parse({"polygon": [[-1, -1], [1, -1], [1, 1], [-1, 1]][::-1], "z": [-0.5, 0.5]})
    e_box = estimators.p_det_reg(w, 2, box)
    e_vol = estimators.p_det_reg(w, 2, vol)
    e_dict = estimators.p_det_reg(w, 2, [vol.to_json(), {"polygon": [[-2, -2], [2, -2], [0, 2]], "z": [-2, 2]}])
    for t in range(2):
        k_box = sum(ref_detected(x, 2, lambda p: ref_in_aabb(p, box)) for x in w[t])
        k_vol = sum(ref_detected(x, 2, lambda p: -1 <= p[0] <= 1 and -1 <= p[1] <= 1 and -0.5 <= p[2] <= 0.5)
                    for x in w[t])
        assert e_box[t].value == pytest.approx(k_box / 30)
        assert e_vol[t].value == pytest.approx(k_vol / 30)
    assert e_dict[0].value == e_vol[0].value


def chair_above_half_metre(points, height):
    """A user predicate: some chair point above ``height``."""
    return jnp.any(label_mask(points, 3) & (points[:, 2] > height))


def test_empirical_prior_generic_predicate_and_cache():
    rng = np.random.default_rng(6)
    w = random_worlds(rng, (4, 12, 30))
    ests = estimators.empirical_prior(chair_above_half_metre, w, 0.5, method="wilson")
    for t in range(4):
        k = sum(any(r[3] == 3 and r[2] > 0.5 for r in x) for x in w[t])
        assert ests[t].value == pytest.approx(k / 12)
    per_task = estimators.empirical_prior(chair_above_half_metre, w, jnp.array([0.5, 0.0, 0.5, 2.0]),
                                          per_task=True)
    assert per_task[0].value == ests[0].value and per_task[3].value == 0.0
    fn = estimators._lift(chair_above_half_metre, 1, False)
    before = fn._cache_size()
    estimators.empirical_prior(chair_above_half_metre, w, 0.7)
    assert fn._cache_size() == before  # same shapes: no recompilation


# -- bad input ------------------------------------------------------------------
def _w():
    return random_worlds(np.random.default_rng(7), (5, 10))


@pytest.mark.parametrize("call, field", [
    (lambda: estimators.p_det(_w(), "bed", delta=0.0), "delta"),
    (lambda: estimators.p_det(_w(), "bed", delta=1.2), "delta"),
    (lambda: estimators.p_det(_w(), "bed", method="exact"), "method"),
    (lambda: estimators.p_det(_w(), "unicorn"), "label"),
    (lambda: estimators.p_det(_w(), 12), "label"),
    (lambda: estimators.p_det(_w(), -1), "label"),
    (lambda: estimators.p_det(_w(), 1.5), "label"),
    (lambda: estimators.p_det(np.zeros((0, 10, 4), np.float32), 1), r"worlds.shape\[0\]"),
    (lambda: estimators.p_det(np.zeros((5, 10, 3), np.float32), 1), "worlds"),
    (lambda: estimators.p_det(np.full((5, 10, 4), np.nan, np.float32), 1), "worlds"),
    (lambda: estimators.p_det(_w()[None].repeat(2, 0), [1, 2, 3]), "label"),
    (lambda: estimators.p_det_reg(_w(), 1, [0, 0, 0, 1, 1]), "region"),
    (lambda: estimators.p_det_reg(_w(), 1, [1, 0, 0, 0, 1, 1]), "region"),
    (lambda: estimators.p_det_reg(_w(), 1, {"polygon": [[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], "z": [0, 1]}),
     "region.polygon"),
    (lambda: estimators.p_det_reg(_w(), 1, {"polygon": [[0, 0], [1, 0]], "z": [0, 1]}), "region.polygon"),
    (lambda: estimators.p_det_reg(_w(), 1, {"polygon": [[0, 0], [1, 0], [0, 1]], "z": [1, 0]}), "region.z"),
    (lambda: estimators.empirical_prior(lambda p: jnp.sum(p), _w()), "predicate"),
    (lambda: estimators.empirical_prior(chair_above_half_metre, _w()[None].repeat(2, 0), jnp.zeros(3),
                                        per_task=True), r"args\[0\]"),
    (lambda: estimators.empirical_prior(chair_above_half_metre, _w(), 0.5, tv=2.0), "tv"),
    (lambda: estimators.p_det(_w()[:1], 1, method="bernstein"), "n"),
])
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValueError, match=rf"^{field}"):
        call()
