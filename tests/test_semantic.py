"""D_sem against numpy loops and scipy.stats.entropy (KL)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import entropy

from mdjax_kernels import semantic

OBJECTS = tuple(range(1, 11))
R, O = 5, 10


def ref_d_sem(gt, model, mask, alpha=1.0):
    """Python loop over rooms, scipy's entropy(p, q) = KL(p ‖ q) in nats."""
    per_room = []
    for r in range(gt.shape[0]):
        p = (gt[r] + alpha) / (gt[r].sum() + alpha * gt.shape[1])
        q = (model[r] + alpha) / (model[r].sum() + alpha * model.shape[1])
        per_room.append(entropy(p, q))
    per_room = np.array(per_room)
    return per_room[mask].mean(), per_room


def random_worlds(rng, t, n, m):
    pts = rng.uniform(-2, 2, (t, n, m, 4)).astype(np.float32)
    # Sparse classes so presence varies between samples.
    lab = rng.choice(np.arange(-1, 12), size=(t, n, m), p=np.r_[0.3, 0.3, [0.03] * 10, 0.1])
    pts[..., 3] = lab
    pts[lab == -1, :3] = 0
    return pts


_d_sem = jax.jit(semantic.d_sem)


def test_d_sem_matches_scipy_loop():
    rng = np.random.default_rng(0)
    for alpha in (1.0, 0.5):
        gt = rng.integers(0, 20, (R, O)).astype(np.float32)
        model = rng.uniform(0, 8, (R, O)).astype(np.float32)
        mask = np.array([True, True, False, True, True])
        d, per = _d_sem(jnp.asarray(gt), jnp.asarray(model), jnp.asarray(mask), alpha=alpha)
        ref_d, ref_per = ref_d_sem(gt, model, mask, alpha)
        assert float(d) == pytest.approx(ref_d, rel=1e-5)
        np.testing.assert_allclose(np.asarray(per)[mask], ref_per[mask], rtol=1e-5)
        assert np.isnan(np.asarray(per)[2])


def test_uniform_reference_and_zero_for_identical():
    rng = np.random.default_rng(1)
    gt = rng.integers(0, 20, (R, O)).astype(np.float32)
    mask = jnp.ones(R, bool)
    d_u, per_u = semantic.d_sem_uniform(jnp.asarray(gt), mask)
    for const in (0.0, 3.0):  # equal counts smooth to the uniform distribution
        d_c, _ = semantic.d_sem(jnp.asarray(gt), jnp.full((R, O), const), mask)
        assert float(d_c) == pytest.approx(float(d_u), rel=1e-5)
    ref = np.mean([entropy((g + 1) / (g.sum() + O), np.full(O, 1 / O)) for g in gt])
    assert float(d_u) == pytest.approx(ref, rel=1e-5)
    d0, per0 = semantic.d_sem(jnp.asarray(gt), jnp.asarray(gt), mask)
    assert float(d0) == pytest.approx(0.0, abs=1e-6)
    d_none, _ = semantic.d_sem(jnp.asarray(gt), jnp.asarray(gt), jnp.zeros(R, bool))
    assert np.isnan(float(d_none))


def test_presence_rates_and_room_counts_match_loops():
    rng = np.random.default_rng(2)
    t, n, m = 6, 7, 30
    pts = random_worlds(rng, t, n, m)
    rooms = np.array([0, 1, 1, 3, 4, 0])
    rates = np.asarray(jax.jit(semantic.presence_rates)(jnp.asarray(pts)))
    ref = np.zeros((t, O))
    for i in range(t):
        for j, o in enumerate(OBJECTS):
            ref[i, j] = np.mean([np.any(pts[i, s, :, 3] == o) for s in range(n)])
    np.testing.assert_allclose(rates, ref, rtol=1e-6)
    counts = np.asarray(semantic.room_counts(jnp.asarray(rates), jnp.asarray(rooms), num_rooms=R))
    ref_counts = np.zeros((R, O))
    for i in range(t):
        ref_counts[rooms[i]] += ref[i]
    np.testing.assert_allclose(counts, ref_counts, rtol=1e-6)
    present = np.asarray(semantic.rooms_present(jnp.asarray(rooms), num_rooms=R))
    assert present.tolist() == [True, True, False, True, True]


def test_end_to_end_generated_worlds():
    # GT presence flags from GT rooms, model from generated presence rates.
    rng = np.random.default_rng(3)
    t, n, m = 8, 5, 40
    gen = random_worlds(rng, t, n, m)
    gt_flags = rng.uniform(size=(t, O)) < 0.4
    rooms = rng.integers(0, R, t)
    model = semantic.room_counts(semantic.presence_rates(jnp.asarray(gen)), jnp.asarray(rooms), num_rooms=R)
    gt = semantic.room_counts(jnp.asarray(gt_flags, jnp.float32), jnp.asarray(rooms), num_rooms=R)
    mask = semantic.rooms_present(jnp.asarray(rooms), num_rooms=R)
    d, _ = semantic.d_sem(gt, model, mask)
    ref_model = np.zeros((R, O))
    ref_gt = np.zeros((R, O))
    for i in range(t):
        ref_gt[rooms[i]] += gt_flags[i]
        for j, o in enumerate(OBJECTS):
            ref_model[rooms[i], j] += np.mean([np.any(gen[i, s, :, 3] == o) for s in range(n)])
    ref_d, _ = ref_d_sem(ref_gt, ref_model, np.bincount(rooms, minlength=R) > 0)
    assert float(d) == pytest.approx(ref_d, rel=1e-5)


_presence = jax.jit(semantic.presence)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_presence_padding_and_permutation_invariance(seed):
    rng = np.random.default_rng(seed)
    pts = random_worlds(rng, 1, 6, 20)[0]
    pad = np.zeros((6, 9, 4), np.float32)
    pad[..., 3] = -1
    base = np.asarray(_presence(jnp.asarray(pts)))
    padded = np.asarray(_presence(jnp.asarray(np.concatenate([pts, pad], axis=1))))
    shuffled = np.asarray(_presence(jnp.asarray(pts[:, rng.permutation(20)])))
    np.testing.assert_array_equal(base, padded)
    np.testing.assert_array_equal(base, shuffled)
    rates = np.asarray(semantic.presence_rates(jnp.asarray(pts[rng.permutation(6)])))
    np.testing.assert_allclose(rates, base.mean(0), rtol=1e-6)
    assert ((0 <= rates) & (rates <= 1)).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_kl_is_nonnegative(seed):
    rng = np.random.default_rng(seed)
    gt = rng.integers(0, 50, (R, O)).astype(np.float32)
    model = rng.uniform(0, 50, (R, O)).astype(np.float32)
    per = np.asarray(semantic.kl_by_room(jnp.asarray(gt), jnp.asarray(model)))
    assert (per >= -1e-6).all()


# -- facade -------------------------------------------------------------------
def test_facade_semantic_kl_matches_kernel_loop():
    from mdjax import estimators

    rng = np.random.default_rng(4)
    t = 6
    gen = random_worlds(rng, t, 5, 30)
    gt_flags = (rng.uniform(size=(t, O)) < 0.4).astype(float)
    rooms = ["bedroom", "kitchen", "kitchen", "office", "bedroom", "bathroom"]
    out = estimators.semantic_kl(gen, rooms, gt_flags)
    idx = np.array([estimators.ROOMS.index(r) for r in rooms])
    ref_model = np.zeros((R, O))
    ref_gt = np.zeros((R, O))
    for i in range(t):
        ref_gt[idx[i]] += gt_flags[i]
        for j, o in enumerate(OBJECTS):
            ref_model[idx[i], j] += np.mean([np.any(gen[i, s, :, 3] == o) for s in range(5)])
    mask = np.bincount(idx, minlength=R) > 0
    ref_d, ref_per = ref_d_sem(ref_gt, ref_model, mask)
    assert out["d_sem"] == pytest.approx(ref_d, rel=1e-5)
    assert out["by_room"]["living_room"] is None
    assert out["by_room"]["kitchen"] == pytest.approx(ref_per[estimators.ROOMS.index("kitchen")], rel=1e-5)
    assert out["d_sem_uniform"] == pytest.approx(
        ref_d_sem(ref_gt, np.zeros((R, O)), mask)[0], rel=1e-5)
    # GT given as clouds [T 1 M 4]: presence of each class.
    out2 = estimators.semantic_kl(gen, rooms, gen[:, :1])
    flags = np.array([[np.any(gen[i, 0, :, 3] == o) for o in OBJECTS] for i in range(t)], float)
    assert out2["d_sem"] == pytest.approx(estimators.semantic_kl(gen, rooms, flags)["d_sem"], rel=1e-6)


@pytest.mark.parametrize("kwargs, field", [
    (dict(alpha=0.0), "alpha"),
    (dict(rooms=["attic"]), r"rooms\[0\]"),
    (dict(gt=np.zeros((1, 9))), "gt"),
    (dict(gt=-np.ones((1, 10))), "gt"),
    (dict(gt=np.zeros((2, 10))), "gt"),
    (dict(model=np.full((1, 3, 5, 4), np.nan, np.float32)), "model"),
])
def test_facade_bad_input(kwargs, field):
    from mdjax import estimators

    args = dict(model=random_worlds(np.random.default_rng(0), 1, 3, 5), rooms=["bedroom"], gt=np.zeros((1, 10)))
    args.update(kwargs)
    alpha = args.pop("alpha", 1.0)
    with pytest.raises(ValueError, match=rf"^{field}"):
        estimators.semantic_kl(args["model"], args["rooms"], args["gt"], alpha=alpha)
