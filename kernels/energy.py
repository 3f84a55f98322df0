"""Placement energy: the energy score of detected box centres (SPEC §4, paper eq. placement energy).

For one task with detected samples D (centres ``c_i``) and GT centre ``c*``:

``E = (1/|D|) Σ_i ‖c_i − c*‖ − (1 / (2|D|²)) Σ_{i,j} ‖c_i − c_j‖``

This is the V-statistic ("nrg") estimator of the energy score (scoringrules'
``estimator="nrg"``); with one detection it is the centre error. With no
detection it is undefined: NaN here, ``null`` in reports, never 0.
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


def placement_energy(centres, detected, target):
    """Energy of one task's detected centres.

    Args:
      centres: f32[N 3] per-sample box centres in metres (ignored where not detected).
      detected: bool[N] which samples count.
      target: f32[3] GT centre in metres.

    Returns:
      f32[] the V-statistic energy; NaN when no sample is detected.
    """
    w = detected.astype(jnp.float32)
    n = jnp.sum(w)
    c = jnp.where(detected[:, None], centres, 0.0)
    err = safe_norm(c - target[None, :])
    pair = pairwise_distance(c)
    first = jnp.sum(w * err) / jnp.maximum(n, 1.0)
    second = jnp.sum(w[:, None] * w[None, :] * pair) / (2.0 * jnp.maximum(n, 1.0) ** 2)
    return jnp.where(n > 0, first - second, jnp.nan)


def placement_energy_budget(centres, detected, target, ks):
    """Energy over the first k samples for each budget: ``f32[K]`` (NaN where none detected).

    The pairwise distance matrix is formed once; the prefix sums
    ``Σ_{i<k} w_i e_i`` and ``Σ_{i,j<k} w_i w_j ‖c_i − c_j‖`` for all k come
    from cumulative sums along both axes, so the cost is O(N²), not O(K N²).

    Args:
      centres: f32[N 3]; detected: bool[N]; target: f32[3].
      ks: i32[K] budgets in 1..N.
    """
    w = detected.astype(jnp.float32)
    c = jnp.where(detected[:, None], centres, 0.0)
    err = w * safe_norm(c - target[None, :])
    pair = w[:, None] * w[None, :] * pairwise_distance(c)
    cum = lambda x, axis: jax.lax.associative_scan(jnp.add, x, axis=axis)
    n = cum(w, 0)[ks - 1]
    first = cum(err, 0)[ks - 1] / jnp.maximum(n, 1.0)
    second = cum(cum(pair, 0), 1)[ks - 1, ks - 1] / (2.0 * jnp.maximum(n, 1.0) ** 2)
    return jnp.where(n > 0, first - second, jnp.nan)
