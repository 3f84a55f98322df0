"""Object placement recall over a whole K × τ grid, from ``d`` once (SPEC §4).

``d: f32[T N]`` is the per-sample placement distance (inf = no detection), in
sample order. With ``hit[t, i, j] = 1[d[t, i] ≤ τ_j]``:

* ``mOPR_{K,τ} = (1 / (|T| K)) Σ_t Σ_{i ≤ K} hit``  — a prefix sum over i;
* ``bOPR_{K,τ} = (1 / |T|) Σ_t 1[min_{i ≤ K} d_ti ≤ τ]`` — a prefix min over i.

Both come from one cumulative pass over the sample axis, then a gather at
``K − 1``; nothing loops over K. ``ks`` and ``taus`` are traced, so a new
grid of the same size does not recompile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _cummin(x, axis):
    return jax.lax.associative_scan(jnp.minimum, x, axis=axis)


def _cumsum(x, axis):
    return jax.lax.associative_scan(jnp.add, x, axis=axis)


def opr_per_task(d, ks, taus):
    """Per-task recall on the K × τ grid.

    Args:
      d: f32[T N] placement distances in metres, sample order; inf = none.
      ks: i32[K] budgets, each in 1..N.
      taus: f32[U] tolerances in metres, each ≥ 0.

    Returns:
      ``(mopr f32[T K U], bopr f32[T K U])``: the fraction of the first k
      samples within τ, and whether the best of them is within τ.
    """
    hit = (d[:, :, None] <= taus[None, None, :]).astype(jnp.float32)  # [T N U]
    hits = _cumsum(hit, axis=1)[:, ks - 1, :]  # [T K U]
    best = _cummin(d, axis=1)[:, ks - 1]  # [T K]
    mopr = hits / ks[None, :, None].astype(jnp.float32)
    bopr = (best[:, :, None] <= taus[None, None, :]).astype(jnp.float32)
    return mopr, bopr


def opr_grid(d, ks, taus):
    """``(mOPR f32[K U], bOPR f32[K U])`` averaged over tasks; see :func:`opr_per_task`."""
    mopr, bopr = opr_per_task(d, ks, taus)
    return jnp.mean(mopr, axis=0), jnp.mean(bopr, axis=0)


def best_distance(d, ks):
    """``f32[T K]``: ``min_{i ≤ k} d_ti`` (inf when no detection yet)."""
    return _cummin(d, axis=1)[:, ks - 1]
