"""Placement energy: the energy score of detected box centres (SPEC §4, paper eq. placement energy).

For one task with detected samples D (centres ``c_i``) and GT centre ``c*``:

``E = (1/|D|) Σ_i ‖c_i − c*‖ − (1 / (2|D|²)) Σ_{i,j} ‖c_i − c_j‖``

This is the V-statistic ("nrg") estimator of the energy score (scoringrules'
``estimator="nrg"``), the paper's definition and the default; with one
detection it is the centre error. Its expectation depends on |D| (the
diagonal ``i = j`` terms are zeros in the second sum, so the spread term
is shrunk by ``(|D| − 1)/|D|``): V-statistic values are not comparable across
different N or detection counts.

``estimator="fair"`` is the unbiased U-statistic (scoringrules'
``estimator="fair"``)::

    E_fair = (1/|D|) Σ_i ‖c_i − c*‖ − (1 / (2|D|(|D| − 1))) Σ_{i≠j} ‖c_i − c_j‖

whose expectation is the energy score of the sampler's law for any |D| ≥ 2
(NaN for |D| < 2). With no detection both are undefined: NaN here, ``null``
in reports, never 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mdjax_kernels.common import safe_norm


def _safe_sqrt(sq):
    nz = sq > 0
    return jnp.where(nz, jnp.sqrt(jnp.where(nz, sq, 1.0)), 0.0)


def pairwise_distance(c):
    """``f32[N 3] -> f32[N N]`` Euclidean distances, computed per coordinate
    (structure of arrays: ~14× faster on XLA:CPU than differencing ``[N N 3]``),
    with a finite gradient at coincident points."""
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    dz = z[:, None] - z[None, :]
    return _safe_sqrt(dx * dx + dy * dy + dz * dz)


ESTIMATORS = ("nrg", "fair")


def _check_estimator(estimator):
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: expected one of {ESTIMATORS}, got {estimator!r}")


def _finish(first, pair_sum, n, estimator):
    if estimator == "nrg":
        return jnp.where(n > 0, first - pair_sum / (2.0 * jnp.maximum(n, 1.0) ** 2), jnp.nan)
    return jnp.where(n > 1, first - pair_sum / (2.0 * jnp.maximum(n * (n - 1.0), 1.0)), jnp.nan)


def placement_energy(centres, detected, target, *, estimator: str = "nrg"):
    """Energy of one task's detected centres.

    Args:
      centres: f32[N 3] per-sample box centres in metres (ignored where not detected).
      detected: bool[N] which samples count.
      target: f32[3] GT centre in metres.
      estimator: static; ``"nrg"`` (V-statistic, the paper's) or ``"fair"`` (U-statistic).

    Returns:
      f32[] the energy; NaN when no sample is detected (``"fair"``: fewer than two).
    """
    _check_estimator(estimator)
    w = detected.astype(jnp.float32)
    n = jnp.sum(w)
    c = jnp.where(detected[:, None], centres, 0.0)
    err = safe_norm(c - target[None, :])
    pair = pairwise_distance(c)
    first = jnp.sum(w * err) / jnp.maximum(n, 1.0)
    return _finish(first, jnp.sum(w[:, None] * w[None, :] * pair), n, estimator)


def placement_energy_budget(centres, detected, target, ks, *, estimator: str = "nrg"):
    """Energy over the first k samples for each budget: ``f32[K]`` (NaN where none detected).

    The pairwise distance matrix is formed once; the prefix sums
    ``Σ_{i<k} w_i e_i`` and ``Σ_{i,j<k} w_i w_j ‖c_i − c_j‖`` for all k come
    from cumulative sums along both axes, so the cost is O(N²), not O(K N²).

    Args:
      centres: f32[N 3]; detected: bool[N]; target: f32[3].
      ks: i32[K] budgets in 1..N.
      estimator: static; ``"nrg"`` or ``"fair"`` (see :func:`placement_energy`).
    """
    _check_estimator(estimator)
    w = detected.astype(jnp.float32)
    c = jnp.where(detected[:, None], centres, 0.0)
    err = w * safe_norm(c - target[None, :])
    pair = w[:, None] * w[None, :] * pairwise_distance(c)
    cum = lambda x, axis: jax.lax.associative_scan(jnp.add, x, axis=axis)
    n = cum(w, 0)[ks - 1]
    first = cum(err, 0)[ks - 1] / jnp.maximum(n, 1.0)
    return _finish(first, cum(cum(pair, 0), 1)[ks - 1, ks - 1], n, estimator)
