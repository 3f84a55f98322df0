"""Room–object prior table and the Bayesian room posterior."""

from __future__ import annotations

import numpy as np
import pytest

from mdjax.synthdoor import prior as P
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES


def test_table_is_the_paper_panel_a():
    pi = P.prior_matrix()
    assert pi.shape == (10, 5)
    assert pi[DEFAULT_CLASSES.index("bed"), ROOMS.index("bedroom")] == 0.93
    assert pi[DEFAULT_CLASSES.index("sink"), ROOMS.index("bathroom")] == 0.91
    assert pi[DEFAULT_CLASSES.index("refrigerator")].tolist() == [0, 0, 0.52, 0, 0]


def test_posterior_hand_computed():
    pi = np.full((10, 5), 0.5)
    pi[0] = [0, 0.9, 0, 0, 0]           # bed
    seen = np.zeros(10, bool)
    seen[0] = True
    # the other rows are equal across rooms and cancel; bed: q = 0.5 * clip(pi, .01, .99)
    expected = np.array([0.005, 0.45, 0.005, 0.005, 0.005]) / 0.47
    np.testing.assert_allclose(P.room_posterior(seen, prior=pi), expected, rtol=1e-12)
    # nothing seen: bedroom is slightly *less* likely (1 - 0.45 vs 1 - 0.005)
    none = P.room_posterior(np.zeros(10, bool), prior=pi)
    np.testing.assert_allclose(none, np.array([0.995, 0.55, 0.995, 0.995, 0.995]) / (4 * 0.995 + 0.55))


def test_posterior_loop_reference_and_batch():
    rng = np.random.default_rng(0)
    seen = rng.uniform(size=(6, 10)) < 0.3
    pi = np.clip(P.prior_matrix(), P.EPS, 1 - P.EPS) * P.Q_VIS
    for s, got in zip(seen, P.room_posterior(seen)):
        lik = np.array([np.prod([pi[o, r] if s[o] else 1 - pi[o, r] for o in range(10)]) for r in range(5)])
        np.testing.assert_allclose(got, lik / lik.sum(), rtol=1e-10)


def test_plausibility_is_the_gate_score():
    post = np.array([0.1, 0.2, 0.3, 0.25, 0.15])
    s = P.plausibility(post)
    np.testing.assert_allclose(s, P.prior_matrix() @ post)
    assert s[DEFAULT_CLASSES.index("refrigerator")] == pytest.approx(0.3 * 0.52)


@pytest.mark.parametrize("kw, field", [
    (dict(seen=np.zeros(9, bool)), "seen"),
    (dict(seen=np.zeros(10, bool), prior=np.zeros((10, 4))), "prior"),
    (dict(seen=np.zeros(10, bool), q_vis=0.0), "q_vis"),
    (dict(seen=np.zeros(10, bool), eps=0.7), "eps"),
    (dict(seen=np.zeros(10, bool), room_prior=np.zeros(5)), "room_prior"),
])
def test_bad_input(kw, field):
    with pytest.raises(ValueError, match=field):
        P.room_posterior(**kw)
