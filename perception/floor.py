"""Floor-plane RANSAC and the floor-aligned world frame (paper appendix F, Stage 2).

Fit, per sample, on points labelled floor (ADE20K floor and rug):

1. ``num_hypotheses`` planes through random point triples drawn from a
   seeded subset of ``num_samples`` floor points; collinear triples are
   degenerate. Score: subset points within ``threshold`` of the plane.
2. Local optimisation: for each of the ``refine_top`` best hypotheses, its
   inliers among ``num_refine`` sampled floor points, a total-least-squares
   refit (smallest eigenvector of the inlier covariance), inliers
   re-selected and refit once more; the refit plane with most inliers wins
   and is refit the same way twice on *all* floor points.
3. Accept iff the inlier RMSE (point-to-plane) is ``<= max_rmse`` (0.01 m,
   the paper's bound), there are at least ``min_inliers`` inliers and the
   inliers are at least ``min_inlier_ratio`` of the candidates; otherwise
   ``ValueError`` ("the floor cannot be fitted"). The inlier distance
   (0.015 m default) is what keeps the RMSE bound meaningful for real
   sensor noise: uniform residuals within ±0.015 m have RMSE 0.0087 m, so
   the ratio test, not the RMSE test, is what rejects structureless points.

The plane is ``n·p + h = 0`` with ``n`` oriented so that the camera (the
origin) is on the positive side, so ``h > 0`` is the camera height above
the floor. :func:`floor_frame` gives the rigid transform to the world frame
of SPEC §2: z up (``n``), floor at z = 0, x along the camera's right axis
projected onto the floor, y = z × x (forward, for a level camera), so a
camera-frame point ``p`` maps to ``R p + (0, 0, h)``.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import torch

from mdjax.validate import fail
from perception import _checks
from perception.align import sample_valid


@dataclasses.dataclass(frozen=True)
class FloorPlane:
    """Per-sample floor planes ``n·p + h = 0`` in the camera frame.

    Attributes:
      normal: f32[B 3] unit normal, pointing from the floor towards the camera.
      height: f32[B] camera height above the floor in metres (``h``).
      rmse: f32[B] point-to-plane RMSE of the inliers in metres.
      inlier_ratio: f32[B] inliers / floor points.
      num_inliers: i64[B].
    """

    normal: torch.Tensor
    height: torch.Tensor
    rmse: torch.Tensor
    inlier_ratio: torch.Tensor
    num_inliers: torch.Tensor

    def __getitem__(self, i) -> FloorPlane:
        sl = slice(i, i + 1) if isinstance(i, int) else i
        return FloorPlane(self.normal[sl], self.height[sl], self.rmse[sl], self.inlier_ratio[sl], self.num_inliers[sl])


def fit_floor(points, mask=None, *, threshold: float = 0.015, max_rmse: float = 0.01, num_hypotheses: int = 256,
              num_samples: int = 2048, min_inliers: int = 50, min_inlier_ratio: float = 0.5,
              refine_top: int = 4, num_refine: int = 8192, seed: int = 0) -> FloorPlane:
    """Fits one floor plane per sample (module docstring).

    Args:
      points: f[B P 3] or f[P 3] camera-frame points in metres.
      mask: optional bool[B P] (or [P]): which points are floor candidates
        (floor/rug labelled and valid). Default: all.
      threshold: RANSAC inlier distance in metres.
      max_rmse: largest accepted inlier RMSE in metres.
      num_hypotheses: plane hypotheses per sample.
      num_samples: floor points per sample used to score hypotheses.
      min_inliers: fewest inliers accepted.
      min_inlier_ratio: smallest accepted inliers / candidates (segmented floor
        pixels are nearly all floor: the paper reports ~98.5 % on average).
      refine_top: hypotheses refined (locally optimised RANSAC).
      num_refine: candidates (sampled) on which they are refined; the winner
        is then refit twice on all candidates.
      seed: RNG seed.

    Returns:
      A :class:`FloorPlane` with ``B`` entries.

    Raises:
      ValueError: non-finite candidate points, fewer than ``min_inliers``
        (or 3) candidates, only collinear triples, or RMSE above ``max_rmse``.
    """
    x = _checks.as_points3(points)
    b, p = x.shape[:2]
    m = torch.ones(b, p, dtype=torch.bool) if mask is None else _checks.as_mask(
        mask if not isinstance(mask, torch.Tensor) or mask.ndim != 1 else mask[None], shape=(b, p), field="mask")
    if not _candidates_finite(x.contiguous().numpy(), m.contiguous().numpy()):
        fail("points", "finite coordinates for every floor candidate", "NaN or inf")
    if not (threshold > 0 and max_rmse > 0):
        fail("threshold/max_rmse", "positive distances in metres", (threshold, max_rmse))
    n = m.sum(1)
    need = max(3, int(min_inliers))
    if bool((n < need).any()):
        i = int(torch.nonzero(n < need)[0])
        fail(f"floor[{i}]", f"at least {need} floor points (floor/rug pixels with valid depth)", int(n[i]))
    # Only the floor candidates matter: compact them (order kept) so every pass below touches
    # ~the floor pixels, not the whole grid. Sampling draws the r-th candidate of a row, so the
    # draws (and hence the hypotheses) are those of the uncompacted arrays.
    x, m = _compact(x, m, n)
    gen = torch.Generator().manual_seed(int(seed))
    idx = sample_valid(m, int(num_samples), gen)  # [B S]
    xs = x.gather(1, idx[..., None].expand(-1, -1, 3))  # [B S 3]
    k = int(num_hypotheses)
    tri = torch.randint(0, idx.shape[1], (b, k, 3), generator=gen)
    pts = xs.gather(1, tri.reshape(b, -1, 1).expand(-1, -1, 3)).reshape(b, k, 3, 3)
    nrm = torch.linalg.cross(pts[:, :, 1] - pts[:, :, 0], pts[:, :, 2] - pts[:, :, 0])
    length = torch.linalg.vector_norm(nrm, dim=-1)
    ok = length > 1e-9
    nrm = nrm / torch.where(ok, length, torch.ones_like(length))[..., None]
    off = -(nrm * pts[:, :, 0]).sum(-1)  # [B K]
    score = torch.where(ok, _scores(nrm, off, xs, threshold), torch.full((b, k), -1, dtype=torch.int64))
    if bool((score.max(1).values < 0).any()):
        i = int(torch.nonzero(score.max(1).values < 0)[0])
        fail(f"floor[{i}]", "floor points that span a plane", "only collinear point triples")
    # Local optimisation: refit the `top` best hypotheses on all candidates, keep the one with most inliers.
    top = min(int(refine_top), k)
    cand = score.topk(top, dim=1).indices  # [B T]
    n0 = nrm.gather(1, cand[..., None].expand(-1, -1, 3)).reshape(b * top, 3)
    h0 = off.gather(1, cand).reshape(b * top)
    if p > num_refine:  # refine the candidates on a larger subset, the winner on all points
        ridx = sample_valid(m, int(num_refine), gen)
        xsub = x.gather(1, ridx[..., None].expand(-1, -1, 3))
        msub = None
    else:
        xsub, msub = x, m
    # hypothesis j of the [B*T] planes is scored on sample j // T (no repeated float32 copy)
    xrd = _f64(xsub, repeat=top)
    inl = _inliers(xsub, msub, n0, h0, threshold)
    for _ in range(2):
        n0, h0 = _plane_lstsq(xrd, inl, n0, h0)
        inl = _inliers(xsub, msub, n0, h0, threshold)
    pick = inl.sum(1).reshape(b, top).argmax(1) + torch.arange(b) * top
    n0, h0 = n0[pick], h0[pick]
    xd = _f64(x)
    inl = _inliers(x, m, n0, h0, threshold)
    for _ in range(2):
        n0, h0 = _plane_lstsq(xd, inl, n0, h0)
        d, inl = _plane_dist(x, m, n0, h0, threshold)
    cnt = inl.sum(1)
    rmse = torch.sqrt((d.double() ** 2 * inl).sum(1) / torch.clamp(cnt, min=1)).float()
    flip = h0 < 0
    n0 = torch.where(flip[:, None], -n0, n0)
    h0 = torch.where(flip, -h0, h0)
    plane = FloorPlane(n0.float(), h0.float(), rmse, cnt.float() / n.float(), cnt)
    bad = (rmse > max_rmse) | (cnt < need) | (plane.inlier_ratio < min_inlier_ratio)
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        fail(f"floor[{i}]", f"a plane with inlier RMSE <= {max_rmse} m, >= {need} inliers and inlier ratio >= "
                            f"{min_inlier_ratio} (the floor cannot be fitted)",
             f"RMSE {float(rmse[i]):.4f} m, {int(cnt[i])} of {int(n[i])} floor points within {threshold} m")
    return plane


def _scores(nrm, off, xs, threshold):
    """``i64[B K]``: how many of the points ``xs f32[B S 3]`` lie within ``threshold`` of each plane
    ``(nrm f32[B K 3], off f32[B K])``, i.e. ``((nrm @ xs^T + off).abs() < threshold).sum(-1)``.

    The signed distances are the same float32 matrix product per sample (``torch.mm``; ``bmm``
    computes each batch entry the same way, so the values are those of the earlier
    ``einsum("bkc,bsc->bks")``); the offset, absolute value, comparison (with the threshold rounded
    to float32, as torch rounds a scalar) and count are fused in one compiled pass over each
    sample's ``[K S]`` block while it is in cache, instead of four passes over ``[B K S]``.
    """
    b, k = off.shape
    out = torch.empty(b, k, dtype=torch.int64)
    xt = xs.transpose(1, 2)
    thr = np.float32(threshold)
    for i in range(b):
        _count_within(torch.mm(nrm[i], xt[i]).numpy(), off[i].contiguous().numpy(), thr, out[i].numpy())
    return out


@numba.njit(cache=True, nogil=True)
def _count_within(dist, off, thr, out):
    """``out[k] = #{s : |dist[k, s] + off[k]| < thr}``, float32 arithmetic (``dist f32[K S]``, ``off f32[K]``)."""
    for h in range(dist.shape[0]):
        o = off[h]
        c = 0
        for s in range(dist.shape[1]):
            c += abs(dist[h, s] + o) < thr
        out[h] = c


def _compact(x, m, n):
    """The candidates of each row moved to its front, order kept: ``(f32[B P' 3], bool[B P'])``, ``P' = max n``."""
    b, p = m.shape
    width = max(1, int(n.max()))
    if width == p:
        return x, m
    xc = torch.zeros(b, width, 3, dtype=x.dtype)
    _compact_rows(x.contiguous().numpy(), m.contiguous().numpy(), xc.numpy())
    return xc, torch.arange(width)[None, :] < n[:, None]


@numba.njit(cache=True, nogil=True)
def _candidates_finite(x, m):
    """Whether every candidate point (``m``) of ``x f32[B P 3]`` has finite coordinates."""
    for b in range(x.shape[0]):
        for i in range(x.shape[1]):
            if m[b, i] and not (np.isfinite(x[b, i, 0]) and np.isfinite(x[b, i, 1]) and np.isfinite(x[b, i, 2])):
                return False
    return True


@numba.njit(cache=True, nogil=True)
def _compact_rows(x, m, out):
    """``out[b, :n_b] = x[b, m[b]]`` per row, element by element (a row assignment compiled numba's
    shape-mismatch message code: ~4 s of a fresh checkout's first call)."""
    for b in range(x.shape[0]):
        j = 0
        for i in range(x.shape[1]):
            if m[b, i]:
                for a in range(x.shape[2]):
                    out[b, j, a] = x[b, i, a]
                j += 1


# The point-to-plane distances below are float32 ``((x0*n0 + x1*n1) + x2*n2) + h``: torch's
# ``(x * n).sum(-1) + h`` over the last axis of 3 adds in that order (checked bit for bit in
# tests/test_perception_floor_equivalence.py), and numba keeps float32 arithmetic without FMA
# contraction. The threshold is rounded to float32, as torch rounds a Python scalar it compares
# a float32 tensor with.


def _inliers(x, m, n, h, threshold):
    """``bool[B*T P]``: points of ``x f32[B P 3]`` (with ``m bool[B P]``, or all when None) within
    ``threshold`` of the planes ``(n f32[B*T 3], h f32[B*T])``; plane ``j`` is tested on sample ``j // T``."""
    out = torch.empty(n.shape[0], x.shape[1], dtype=torch.bool)
    mm = torch.ones(1, 1, dtype=torch.bool) if m is None else m.contiguous()
    _plane_test(x.contiguous().numpy(), mm.numpy(), m is not None, n.contiguous().numpy(),
                h.contiguous().numpy(), np.float32(threshold), out.numpy())
    return out


def _plane_dist(x, m, n, h, threshold):
    """``(d f32[B P], inl bool[B P])``: signed distances of ``x f32[B P 3]`` to the planes ``(n, h)`` and
    the candidates (``m``) within ``threshold``."""
    d = torch.empty(x.shape[:2], dtype=torch.float32)
    inl = torch.empty(x.shape[:2], dtype=torch.bool)
    _plane_signed(x.contiguous().numpy(), m.contiguous().numpy(), n.contiguous().numpy(), h.contiguous().numpy(),
                  np.float32(threshold), d.numpy(), inl.numpy())
    return d, inl


@numba.njit(cache=True, nogil=True)
def _plane_test(x, m, masked, n, h, thr, out):
    group = n.shape[0] // x.shape[0]
    for j in range(n.shape[0]):
        b = j // group
        n0, n1, n2, o = n[j, 0], n[j, 1], n[j, 2], h[j]
        for i in range(x.shape[1]):
            v = abs(((x[b, i, 0] * n0 + x[b, i, 1] * n1) + x[b, i, 2] * n2) + o) < thr
            out[j, i] = v and m[b, i] if masked else v


@numba.njit(cache=True, nogil=True)
def _plane_signed(x, m, n, h, thr, d, inl):
    for b in range(x.shape[0]):
        n0, n1, n2, o = n[b, 0], n[b, 1], n[b, 2], h[b]
        for i in range(x.shape[1]):
            v = ((x[b, i, 0] * n0 + x[b, i, 1] * n1) + x[b, i, 2] * n2) + o
            d[b, i] = v
            inl[b, i] = m[b, i] and abs(v) < thr


def _f64(t, *, repeat=1):
    """``t.double()`` (``repeat`` > 1: ``.repeat_interleave(repeat, dim=0)``): the same values, copied by
    numpy into a torch allocation (torch's own bool/float32 -> float64 casts ran at ~3x numpy's time)."""
    out = torch.empty((t.shape[0] * repeat, *t.shape[1:]), dtype=torch.float64)
    src = t.contiguous().numpy()
    np.copyto(out.numpy().reshape(t.shape[0], repeat, *t.shape[1:]), src[:, None])
    return out


def _plane_lstsq(xd, w, n_fallback, h_fallback):
    """Total-least-squares plane through the points (f64[B P 3]) with ``w`` (bool[B P]) -> (normal [B 3], offset [B])."""
    wd = _f64(w)
    cnt = wd.sum(1, keepdim=True)  # [B 1]
    mu = torch.bmm(wd[:, None, :], xd)[:, 0] / torch.clamp(cnt, min=1)
    # c = xd - mu and c * w (the same float64 values as the broadcast torch ops, in one compiled pass)
    c, cw = torch.empty_like(xd), torch.empty_like(xd)
    _centre(xd.numpy(), mu.numpy(), wd.numpy(), c.numpy(), cw.numpy())
    cov = torch.bmm(cw.transpose(1, 2), c)
    _, vec = torch.linalg.eigh(cov)
    nrm = vec[..., 0]
    nrm = torch.where((nrm * n_fallback.double()).sum(-1, keepdim=True) < 0, -nrm, nrm)
    ok = cnt[:, 0] >= 3
    nrm = torch.where(ok[:, None], nrm, n_fallback.double())
    off = torch.where(ok, -(nrm * mu).sum(-1), h_fallback.double())
    return nrm.float(), off.float()


@numba.njit(cache=True, nogil=True)
def _centre(xd, mu, wd, c, cw):
    for b in range(xd.shape[0]):
        for i in range(xd.shape[1]):
            for a in range(3):
                v = xd[b, i, a] - mu[b, a]
                c[b, i, a] = v
                cw[b, i, a] = v * wd[b, i]


def floor_frame(plane: FloorPlane, *, right=(1.0, 0.0, 0.0)) -> tuple[torch.Tensor, torch.Tensor]:
    """Rigid transforms camera -> floor-aligned world frame (module docstring).

    Args:
      plane: fitted floor planes (B entries).
      right: f[3] camera-frame axis that becomes world +x after projection onto the floor.

    Returns:
      ``(rotation f32[B 3 3], translation f32[B 3])``: ``world = R @ p + t``.
    """
    z = plane.normal.double()
    r = torch.as_tensor(right, dtype=torch.float64).expand_as(z)
    xa = r - (r * z).sum(-1, keepdim=True) * z
    ln = torch.linalg.vector_norm(xa, dim=-1, keepdim=True)
    if bool((ln < 1e-6).any()):
        fail("right", "an axis not parallel to the floor normal", right)
    xa = xa / ln
    ya = torch.linalg.cross(z, xa)
    rot = torch.stack([xa, ya, z], dim=1)
    t = torch.zeros_like(z)
    t[:, 2] = plane.height.double()
    return rot.float(), t.float()


def to_world(points, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Applies ``R p + t`` per sample.

    Args:
      points: f[B ... 3] camera-frame points.
      rotation: f32[B 3 3] (or [1 3 3] / [3 3], shared by the batch).
      translation: f32[B 3] (or [1 3] / [3]).

    Returns:
      f32[B ... 3] world-frame points.
    """
    x = _checks.as_tensor(points, field="points").to(torch.float32)
    rot = rotation.reshape(-1, 3, 3).to(torch.float32)
    tr = translation.reshape(-1, 1, 3).to(torch.float32)
    flat = x.reshape(x.shape[0], -1, 3)
    return (torch.matmul(flat, rot.transpose(1, 2)) + tr).reshape(x.shape)
