"""Misspecified room priors: the room-prior sampler with a prior the benchmark did not use.

``misspecified(λ)`` is :func:`mdjax.synthdoor.sampler.room_prior_hypotheses`
with two of its models replaced, by an amount λ ∈ [0, 1]:

* the room–object table π (which drives the room posterior and the object
  presence) by the mixture ``π_λ = (1 − λ)·π + λ·π′``, where π′ is
  :func:`shuffled_table`: per room type, the ten class probabilities permuted
  by a fixed seeded derangement (every class gets another class's value; the
  table's marginal per room is unchanged, its room–object association is
  wrong). π′ is data nobody fitted, so λ measures how far the prior is from
  the generator's;
* the layout model: a wall-standing class (bed, cabinet, fridge, shelf, sink,
  tv, stands, counters, wall clutter) is placed against a wall with
  probability ``1 − λ`` and free-standing otherwise (at λ = 1 the layout
  ignores wall placement).

At λ = 0 it is the room prior itself (same random stream, same worlds). Every
other step (room extent from what is seen, the hidden polygon, fusion of the
visible cloud, target conditioning) is the room prior's. Registered in
:data:`mdjax.sources.SOURCES` as ``misspecified`` with the parameter ``lam``
(default 0.5); :func:`source_label` is the name tables print, e.g.
``misspecified(0.25)``.
"""

from __future__ import annotations

import numpy as np

from mdjax import validate
from mdjax.sources import SOURCES
from mdjax.synthdoor.prior import prior_matrix

#: Seed of the derangement of :func:`shuffled_table` (fixed; part of the benchmark's definition).
SHUFFLE_SEED = 20_241_217
LAMBDAS = (0.0, 0.25, 0.5, 0.75, 1.0)
"""The λ grid of the metric-validity study."""


def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """int[n] a uniformly drawn permutation with no fixed point (rejection, n >= 2)."""
    if n < 2:
        raise ValueError(f"n: expected >= 2 for a derangement, got {n}")
    while True:
        p = rng.permutation(n)
        if not np.any(p == np.arange(n)):
            return p


def shuffled_table(prior=None, *, seed: int = SHUFFLE_SEED) -> np.ndarray:
    """f64[10 5] π′: per room column, the class rows of ``prior`` (default π) permuted by a
    seeded derangement (one per column)."""
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    rng = np.random.default_rng(seed)
    out = np.empty_like(pi)
    for j in range(pi.shape[1]):
        out[:, j] = pi[derangement(pi.shape[0], rng), j]
    return out


def check_lambda(lam) -> float:
    """λ as a float in [0, 1]; ValueError naming ``lam`` otherwise."""
    return validate.as_unit(lam, field="lam")


def mixture_table(lam, *, alt=None) -> np.ndarray:
    """f64[10 5] ``(1 − λ)·π + λ·π′`` (π′ default :func:`shuffled_table`)."""
    lam = check_lambda(lam)
    alt = shuffled_table() if alt is None else np.asarray(alt, np.float64)
    return (1.0 - lam) * prior_matrix() + lam * alt


def source_label(lam) -> str:
    """The method name tables print: ``misspecified(λ)``."""
    return f"misspecified({check_lambda(lam):g})"


def misspecified_sample(rec, target, rng, *, lam: float, conditioned: bool = True, posterior=None):
    """One misspecified hypothesis (:func:`mdjax.synthdoor.sampler.room_prior_sample` with π_λ and
    wall probability 1 − λ): ``(points f32[P 4], instances, shift_x, shell)``."""
    from mdjax.synthdoor.prior import room_posterior
    from mdjax.synthdoor.sampler import room_prior_sample, seen_classes

    lam = check_lambda(lam)
    table = prior_matrix() if lam == 0.0 else mixture_table(lam)
    if posterior is None:
        posterior = room_posterior(seen_classes(rec["visible_points"]), prior=None if lam == 0.0 else table)
    return room_prior_sample(rec, target, rng, posterior=posterior, conditioned=conditioned,
                             prior=None if lam == 0.0 else table, wall_prob=1.0 - lam)


def misspecified_hypotheses(rec, target: str, num_samples: int, rng: np.random.Generator, *, lam: float = 0.5,
                            conditioned: bool = True) -> list[np.ndarray]:
    """``num_samples`` hypotheses (f32[P_i 4], without the visible cloud) of ``misspecified(λ)``."""
    from mdjax.synthdoor.sampler import room_prior_hypotheses

    lam = check_lambda(lam)
    if lam == 0.0:
        return room_prior_hypotheses(rec, target, num_samples, rng, conditioned=conditioned)
    return room_prior_hypotheses(rec, target, num_samples, rng, conditioned=conditioned, prior=mixture_table(lam),
                                 wall_prob=1.0 - lam)


@SOURCES.register("misspecified", scene=True, fuse_visible=True)
def misspecified(task, context, num_worlds, rng, *, lam: float = 0.5, conditioned: bool = True):
    """The room prior with its table mixed towards a shuffled one and walls ignored, by λ
    (:mod:`mdjax.synthdoor.misspecified`)."""
    return misspecified_hypotheses(context, task.object, num_worlds, rng, lam=lam, conditioned=conditioned)


def sweep_name(lam) -> str:
    """The registered source name of one λ of the sweep: ``misspecified_025`` for λ = 0.25."""
    return f"misspecified_{round(100 * check_lambda(lam)):03d}"


def _register_sweep() -> None:
    """One source per λ of :data:`LAMBDAS` above 0 (λ = 0 is ``room_prior`` itself, bit for bit), so a
    pipeline that takes source names (``mdjax reproduce``'s ``methods``) runs the sweep by name."""
    for lam in LAMBDAS[1:]:
        def source(task, context, num_worlds, rng, *, conditioned: bool = True, _lam=lam):
            return misspecified_hypotheses(context, task.object, num_worlds, rng, lam=_lam, conditioned=conditioned)

        source.__doc__ = f"The room prior misspecified at λ = {lam:g} ({source_label(lam)})."
        SOURCES.register(sweep_name(lam), scene=True, fuse_visible=True)(source)


_register_sweep()
