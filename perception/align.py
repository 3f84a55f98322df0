"""RANSAC affine depth alignment ``d_gt ≈ s·d_pred + t`` (paper appendix F, Stage 3).

Monocular depth has a global scale and offset bias; each predicted map is
aligned to the observed (reference) depth on the pixels they share. One
vectorised RANSAC per sample, all samples of a batch at once:

1. Draw ``num_samples`` valid shared pixels per sample (seeded, with
   replacement) — hypotheses are scored on this subset for speed.
2. ``num_hypotheses`` hypotheses from random pixel pairs ``(i, j)``:
   ``s = (g_i − g_j)/(p_i − p_j)``, ``t = g_i − s·p_i``; pairs with
   ``|p_i − p_j| < 1e-6`` m are degenerate; with ``positive_scale`` (default)
   ``s <= 0`` is rejected too (depth does not invert).
3. Score: number of subset pixels with ``|s·p + t − g| < threshold``
   (0.15 m); keep the best hypothesis.
4. Least-squares refit of ``(s, t)`` on the best hypothesis' inliers among
   *all* shared pixels (closed form, float64 sums).

The reported inlier ratio is that of the refit model over all shared pixels.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import torch

from mdjax.validate import fail
from perception import _checks


@dataclasses.dataclass(frozen=True)
class AffineFit:
    """Per-sample affine depth fits.

    Attributes:
      scale: f32[B] ``s`` (unitless).
      shift: f32[B] ``t`` in metres.
      inlier_ratio: f32[B] fraction of shared valid pixels within the threshold after the refit.
      num_shared: i64[B] number of shared valid pixels used.
    """

    scale: torch.Tensor
    shift: torch.Tensor
    inlier_ratio: torch.Tensor
    num_shared: torch.Tensor


def sample_valid(valid: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """``i64[B count]`` flat indices of valid entries drawn uniformly with replacement.

    Args:
      valid: bool[B P]; every row must have at least one True.
      count: draws per row.
      generator: seeded torch generator.
    """
    n = valid.sum(1)
    nz = torch.nonzero(valid.reshape(-1), as_tuple=True)[0]  # batch-major flat positions
    offsets = torch.cumsum(n, 0) - n
    r = (torch.rand(valid.shape[0], count, generator=generator, dtype=torch.float64) * n[:, None]).long()
    r = torch.minimum(r, (n - 1)[:, None])
    flat = nz[offsets[:, None] + r]
    return flat - torch.arange(valid.shape[0])[:, None] * valid.shape[1]


def ransac_affine(pred, reference, mask=None, *, threshold: float = 0.15, num_hypotheses: int = 256,
                  num_samples: int = 2048, positive_scale: bool = True, seed: int = 0) -> AffineFit:
    """Fits ``reference ≈ s·pred + t`` per sample by RANSAC + least squares (module docstring).

    Args:
      pred: f[B H W] or f[H W] predicted depth in metres (NaN/inf/<=0 missing).
      reference: f[B H W] or f[H W] (broadcast over the batch) observed depth in
        metres; missing pixels (0, NaN) are outside the shared region.
      mask: optional bool broadcastable to ``[B H W]``: the shared region.
      threshold: inlier residual in metres (0.15).
      num_hypotheses: RANSAC hypotheses per sample.
      num_samples: pixels per sample used to score hypotheses.
      positive_scale: reject hypotheses with ``s <= 0``.
      seed: RNG seed (the result is a deterministic function of it).

    Returns:
      An :class:`AffineFit`.

    Raises:
      ValueError: bad depth maps, shapes that do not match, fewer than two
        shared valid pixels, or a prediction that is constant on the shared
        region (no non-degenerate hypothesis).
    """
    p, vp = _checks.as_depth(pred, field="pred")
    g, vg = _checks.as_depth(reference, field="reference")
    if g.shape[1:] != p.shape[1:] or g.shape[0] not in (1, p.shape[0]):
        fail("reference", f"shape [H W] or [B H W] matching pred {tuple(p.shape)}", f"shape {tuple(g.shape)}")
    _check_ransac(threshold, num_hypotheses, num_samples)
    m = None if mask is None else _checks.as_mask(mask, shape=tuple(p.shape), field="mask")
    return _ransac_checked(p, vp, g, vg, m, threshold=threshold, num_hypotheses=num_hypotheses,
                          num_samples=num_samples, positive_scale=positive_scale, seed=seed)


def _check_ransac(threshold, num_hypotheses, num_samples) -> None:
    """The hyperparameter checks of :func:`ransac_affine` (``ValueError`` naming the field)."""
    if not threshold > 0:
        fail("threshold", "a positive residual in metres", threshold)
    if int(num_hypotheses) < 1 or int(num_samples) < 2:
        fail("num_hypotheses/num_samples", ">= 1 and >= 2", (num_hypotheses, num_samples))


def _ransac_checked(p, vp, g, vg, mask, *, threshold: float, num_hypotheses: int, num_samples: int,
                   positive_scale: bool = True, seed: int = 0) -> AffineFit:
    """:func:`ransac_affine` on inputs already through its checks (the lifting chain checks each input once).

    Args:
      p, vp: ``(depth f32[B H W], valid bool[B H W])`` of ``_checks.as_depth(pred)``.
      g, vg: the same of the reference, ``[1 H W]`` or ``[B H W]``.
      mask: None or bool[B H W] (``_checks.as_mask``).
      threshold, num_hypotheses, num_samples: through :func:`_check_ransac`.
    """
    b = p.shape[0]
    g, vg = g.expand_as(p), vg.expand_as(p)
    valid = vp & vg
    if mask is not None:
        valid = valid & mask
    valid = valid.reshape(b, -1)
    n = valid.sum(1)
    if bool((n < 2).any()):
        i = int(torch.nonzero(n < 2)[0])
        fail(f"pred[{i}]", "at least 2 pixels valid in both pred and reference (and mask)", int(n[i]))
    pf, gf = p.reshape(b, -1), g.reshape(b, -1)
    gen = torch.Generator().manual_seed(int(seed))
    idx = sample_valid(valid, int(num_samples), gen)
    ps, gs = pf.gather(1, idx), gf.gather(1, idx)  # [B S]
    k = int(num_hypotheses)
    ia = torch.randint(0, idx.shape[1], (b, k), generator=gen)
    ib = torch.randint(0, idx.shape[1], (b, k), generator=gen)
    pa, pb, ga, gb = ps.gather(1, ia), ps.gather(1, ib), gs.gather(1, ia), gs.gather(1, ib)
    dp = pa - pb
    ok = dp.abs() > 1e-6
    s = torch.where(ok, (ga - gb) / torch.where(ok, dp, torch.ones_like(dp)), torch.zeros_like(dp))
    if positive_scale:
        ok = ok & (s > 0)
    t = ga - s * pa
    score = _scores(s, t, ps, gs, threshold)
    score = torch.where(ok, score, torch.full_like(score, -1))
    best = score.argmax(1)
    if bool((score.gather(1, best[:, None])[:, 0] < 0).any()):
        i = int(torch.nonzero(score.max(1).values < 0)[0])
        fail(f"pred[{i}]", "a prediction that varies over the shared region" + (" with a positive scale" if positive_scale else ""),
             "no non-degenerate RANSAC hypothesis")
    s0, t0 = s.gather(1, best[:, None]), t.gather(1, best[:, None])  # [B 1]
    inl = valid & ((s0 * pf + t0 - gf).abs() < threshold)
    s1, t1 = _lstsq(pf, gf, inl, s0[:, 0], t0[:, 0])
    final = valid & ((s1[:, None] * pf + t1[:, None] - gf).abs() < threshold)
    ratio = final.sum(1).float() / n.float()
    return AffineFit(s1.float(), t1.float(), ratio, n)


def _scores(s, t, ps, gs, threshold):
    """``i64[B K]``: subset pixels within ``threshold`` of each hypothesis,
    ``((s·p + t − g).abs() < threshold).sum(-1)`` for ``s, t f32[B K]`` and ``ps, gs f32[B S]``.

    The same float32 operations in the same order as the broadcast torch expression (multiply,
    add, subtract, each rounded; the threshold rounded to float32 as torch rounds a scalar it
    compares a float32 tensor with), fused in one compiled pass instead of five over ``[B K S]``.
    """
    out = torch.empty(s.shape, dtype=torch.int64)
    _count_fits(s.contiguous().numpy(), t.contiguous().numpy(), ps.contiguous().numpy(), gs.contiguous().numpy(),
                np.float32(threshold), out.numpy())
    return out


@numba.njit(cache=True, nogil=True)
def _count_fits(s, t, ps, gs, thr, out):
    for b in range(s.shape[0]):
        for h in range(s.shape[1]):
            sh, th = s[b, h], t[b, h]
            c = 0
            for j in range(ps.shape[1]):
                c += abs((sh * ps[b, j] + th) - gs[b, j]) < thr
            out[b, h] = c


def _lstsq(p, g, w, s_fallback, t_fallback):
    """Closed-form least squares of ``g ≈ s p + t`` over entries with ``w`` (bool[B P])."""
    wd, p, g = w.double(), p.double(), g.double()
    pd, gd = p * wd, g * wd
    n = wd.sum(1)
    sp, sg = pd.sum(1), gd.sum(1)
    spp, spg = (pd * p).sum(1), (pd * g).sum(1)
    den = n * spp - sp * sp
    ok = (n >= 2) & (den.abs() > 1e-12 * torch.clamp(n * spp, min=1e-30))
    s = torch.where(ok, (n * spg - sp * sg) / torch.where(ok, den, torch.ones_like(den)), s_fallback.double())
    t = torch.where(ok, (sg - s * sp) / torch.clamp(n, min=1), t_fallback.double())
    return s, t


def apply_affine(depth, fit: AffineFit) -> torch.Tensor:
    """``f32[B H W]`` aligned depth ``s·d + t``; missing input pixels and results <= 0 become 0 (missing)."""
    d, valid = _checks.as_depth(depth)
    if d.shape[0] != fit.scale.shape[0]:
        fail("depth", f"{fit.scale.shape[0]} maps (one per fit)", f"shape {tuple(d.shape)}")
    return _apply_checked(d, valid, fit)


def _apply_checked(d, valid, fit: AffineFit) -> torch.Tensor:
    """:func:`apply_affine` of ``(d, valid)`` from ``_checks.as_depth`` (one map per fit)."""
    out = fit.scale[:, None, None] * d + fit.shift[:, None, None]
    return torch.where(valid & (out > 0), out, torch.zeros((), dtype=out.dtype))
