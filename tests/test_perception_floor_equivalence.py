"""The compiled floor RANSAC gives the previous implementation's planes bit for bit (issue 11).

``perception.floor.fit_floor`` scores its hypotheses with one ``torch.mm`` per sample and a
fused numba count, and computes the refinement's point-to-plane tests, centring and candidate
compaction in numba; the float operations are the same IEEE float32/float64 operations in the
same order, and the matrix products (``mm``/``bmm``, MKL) and ``eigh`` are called on the same
arrays. ``_reference_fit_floor`` below is the implementation before that change (commit 420f5a3,
torch only), frozen here; every field of the fitted planes must be equal (``torch.equal``) on
real depth frames from ../shared/data (TUM, SUN3D, NYU, SUN RGB-D) and on the benchmark's
synthetic batch, and the lifting chain's worlds on real frames must be identical.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from perception import chain
from perception import datasets as ds
from perception import floor as F
from perception.align import sample_valid
from perception.camera import Intrinsics
from perception.chain import LiftSettings, lift_samples
from perception.lift import backproject
from perception.synthetic import room_depth

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RGBD = DATA / "open3d_rgbd"
SUN = DATA / "sunrgbd"
FIELDS = ("normal", "height", "rmse", "inlier_ratio", "num_inliers")


def need(path: Path):
    if not path.exists():
        pytest.skip(f"reference data {path} is missing (see ../shared/data/README.md)")


# ---- the previous implementation (420f5a3), frozen ------------------------------------------------

def _reference_fit_floor(points, mask=None, *, threshold=0.015, max_rmse=0.01, num_hypotheses=256,
                         num_samples=2048, min_inliers=50, min_inlier_ratio=0.5, refine_top=4, num_refine=8192,
                         seed=0):
    x = points.to(torch.float32)
    x = x if x.ndim == 3 else x[None]
    b, p = x.shape[:2]
    m = torch.ones(b, p, dtype=torch.bool) if mask is None else mask.reshape(b, p)
    assert bool(torch.isfinite(x[m]).all())
    n = m.sum(1)
    x, m = _ref_compact(x, m, n)
    gen = torch.Generator().manual_seed(int(seed))
    idx = sample_valid(m, int(num_samples), gen)
    xs = x.gather(1, idx[..., None].expand(-1, -1, 3))
    k = int(num_hypotheses)
    tri = torch.randint(0, idx.shape[1], (b, k, 3), generator=gen)
    pts = xs.gather(1, tri.reshape(b, -1, 1).expand(-1, -1, 3)).reshape(b, k, 3, 3)
    nrm = torch.linalg.cross(pts[:, :, 1] - pts[:, :, 0], pts[:, :, 2] - pts[:, :, 0])
    length = torch.linalg.vector_norm(nrm, dim=-1)
    ok = length > 1e-9
    nrm = nrm / torch.where(ok, length, torch.ones_like(length))[..., None]
    off = -(nrm * pts[:, :, 0]).sum(-1)
    dist = torch.einsum("bkc,bsc->bks", nrm, xs).add_(off[..., None]).abs_()
    score = torch.where(ok, (dist < threshold).sum(-1), torch.full((b, k), -1, dtype=torch.int64))
    top = min(int(refine_top), k)
    cand = score.topk(top, dim=1).indices
    n0 = nrm.gather(1, cand[..., None].expand(-1, -1, 3)).reshape(b * top, 3)
    h0 = off.gather(1, cand).reshape(b * top)
    if p > num_refine:
        ridx = sample_valid(m, int(num_refine), gen)
        xsub = x.gather(1, ridx[..., None].expand(-1, -1, 3))
        msub = None
    else:
        xsub, msub = x, m
    xr = xsub.repeat_interleave(top, dim=0)
    mr = None if msub is None else msub.repeat_interleave(top, dim=0)
    xrd = xr.double()
    inl = _ref_inliers(xr, mr, n0, h0, threshold)
    for _ in range(2):
        n0, h0 = _ref_plane_lstsq(xrd, inl, n0, h0)
        inl = _ref_inliers(xr, mr, n0, h0, threshold)
    pick = inl.sum(1).reshape(b, top).argmax(1) + torch.arange(b) * top
    n0, h0 = n0[pick], h0[pick]
    xd = x.double()
    inl = _ref_inliers(x, m, n0, h0, threshold)
    for _ in range(2):
        n0, h0 = _ref_plane_lstsq(xd, inl, n0, h0)
        d = (x * n0[:, None]).sum(-1) + h0[:, None]
        inl = m & (d.abs() < threshold)
    cnt = inl.sum(1)
    rmse = torch.sqrt((d.double() ** 2 * inl).sum(1) / torch.clamp(cnt, min=1)).float()
    flip = h0 < 0
    n0 = torch.where(flip[:, None], -n0, n0)
    h0 = torch.where(flip, -h0, h0)
    return F.FloorPlane(n0.float(), h0.float(), rmse, cnt.float() / n.float(), cnt)


def _ref_compact(x, m, n):
    b, p = m.shape
    width = max(1, int(n.max()))
    if width == p:
        return x, m
    bi, pi = torch.nonzero(m, as_tuple=True)
    pos = torch.arange(bi.shape[0]) - (torch.cumsum(n, 0) - n)[bi]
    xc = torch.zeros(b, width, 3, dtype=x.dtype)
    xc[bi, pos] = x[bi, pi]
    return xc, torch.arange(width)[None, :] < n[:, None]


def _ref_inliers(x, m, n, h, threshold):
    inl = ((x * n[:, None]).sum(-1) + h[:, None]).abs() < threshold
    return inl if m is None else inl & m


def _ref_plane_lstsq(xd, w, n_fallback, h_fallback):
    wd = w.to(torch.float64)
    cnt = wd.sum(1, keepdim=True)
    mu = torch.bmm(wd[:, None, :], xd)[:, 0] / torch.clamp(cnt, min=1)
    c = xd - mu[:, None]
    cov = torch.bmm((c * wd[..., None]).transpose(1, 2), c)
    _, vec = torch.linalg.eigh(cov)
    nrm = vec[..., 0]
    nrm = torch.where((nrm * n_fallback.double()).sum(-1, keepdim=True) < 0, -nrm, nrm)
    ok = cnt[:, 0] >= 3
    nrm = torch.where(ok[:, None], nrm, n_fallback.double())
    off = torch.where(ok, -(nrm * mu).sum(-1), h_fallback.double())
    return nrm.float(), off.float()


# ---- comparisons ---------------------------------------------------------------------------------

def assert_same_plane(points, mask, **kw):
    new = F.fit_floor(points, mask, **kw)
    ref = _reference_fit_floor(points, mask, **kw)
    for f in FIELDS:
        assert torch.equal(getattr(new, f), getattr(ref, f)), (f, getattr(new, f), getattr(ref, f))
    return new


def test_three_wide_sums_add_left_to_right():
    """The compiled distances assume torch's sum over a last axis of 3 is ``(a + b) + c`` (float32 and float64)."""
    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        p = torch.randn(64, 8192, 3, generator=g, dtype=dtype) * torch.rand(64, 8192, 3, generator=g, dtype=dtype) * 10
        assert torch.equal(p.sum(-1), (p[..., 0] + p[..., 1]) + p[..., 2])
        assert not torch.equal(p.sum(-1), p[..., 0] + (p[..., 1] + p[..., 2]))  # the order is seen by the check


@pytest.mark.parametrize("name,decode,depth_file", [
    ("TUM", ds.tum_depth, "TUM_depth.png"),
    ("SUN3D", ds.sun3d_depth, "SUN_depth.png"),
    ("NYU", ds.nyu_depth, "NYU_depth.pgm"),
])
def test_real_frames_lower_half(name, decode, depth_file):
    need(RGBD)
    k = ds.primesense_intrinsics(RGBD / "camera_primesense.json")
    depth = decode(RGBD / "RGBD" / "other_formats" / depth_file)
    for stride in (2, 8):  # more and fewer points than num_refine (8192): both refinement branches
        pts, valid = backproject(depth, k, stride=stride)
        lower = valid.clone()
        lower[:, : lower.shape[1] // 4] = False
        for seed in range(3):
            assert_same_plane(pts.reshape(1, -1, 3), lower.reshape(1, -1), min_inlier_ratio=0.1, seed=seed)


def _sun_batch(stride):
    pts_all, masks = [], []
    for index in (1, 2, 3, 4):
        depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
        rtilt, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
        pts, valid = backproject(depth, k, stride=stride)
        v = valid[0].numpy()
        z_up = (pts[0].numpy().astype(np.float64) @ (rtilt @ ds.CAM_TO_SUNRGBD).T)[..., 2]
        floor = v & (np.abs(z_up - np.percentile(z_up[v], 2)) < 0.05)
        pts_all.append(pts.reshape(-1, 3))
        masks.append(torch.from_numpy(floor.reshape(-1)))
    return torch.stack(pts_all), torch.stack(masks)


@pytest.mark.parametrize("stride", [3, 8])  # 43k and 6k points: both refinement branches
def test_sunrgbd_frames_batched(stride):
    """The four SUN RGB-D frames as one batch of ragged floor masks (the gravity floor band)."""
    need(SUN)
    x, m = _sun_batch(stride)
    for seed in (0, 7):
        assert_same_plane(x, m, min_inlier_ratio=0.1, seed=seed)
        assert_same_plane(x, m, min_inlier_ratio=0.1, seed=seed, num_hypotheses=64, refine_top=2)


def test_benchmark_batch():
    """The benchmark's synthetic 768 px batch (planted biases, noise, 5 % outlier pixels), per-sample floors."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import bench_perception as bp

    k, depth, labels, pred, lab, ref = bp.make_batch(6, 768, seed=0)
    d = pred[:, ::4, ::4]
    x = d[..., None] * chain.pixel_rays(768, 768, k, stride=4)
    m = (d > 0) & (lab[:, ::4, ::4] == chain.DEFAULT_VOCAB.floor)
    for seed in (1, 2):
        assert_same_plane(x.reshape(6, -1, 3), m.reshape(6, -1), seed=seed, min_inlier_ratio=0.0, max_rmse=1.0)


@pytest.mark.parametrize("index", [1, 3])
def test_lift_chain_worlds_identical_on_sunrgbd(index, monkeypatch):
    """The lifted worlds of a real frame (planted bias, observed middle third, three predictions): the
    default chain equals the chain with the frozen floor fit and Open3D's own outlier removal."""
    need(SUN)
    depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
    rtilt, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
    pts, valid = backproject(depth, k)
    v = valid[0].numpy()
    z_up = (pts[0].numpy().astype(np.float64) @ (rtilt @ ds.CAM_TO_SUNRGBD).T)[..., 2]
    labels = np.where(v & (np.abs(z_up - np.percentile(z_up[v], 2)) < 0.05), 11, 0)
    labels[~v] = -1
    rng = np.random.default_rng(index)
    pred = np.stack([np.where(depth > 0, (depth - 0.2 + 0.05 * i) / (1.15 - 0.03 * i), 0)
                     + rng.normal(0, 0.005, depth.shape) * (depth > 0) for i in range(3)]).astype(np.float32)
    ref = depth.copy()
    w = depth.shape[1]
    ref[:, : w // 3] = 0
    ref[:, 2 * w // 3:] = 0
    lab = np.broadcast_to(labels, pred.shape).copy()
    for stride in (2, 4):
        st = LiftSettings(pixel_stride=stride)
        new = lift_samples(pred, lab, k, reference=ref, settings=st, seed=index)
        with monkeypatch.context() as mp:
            mp.setattr(chain, "fit_floor", _reference_fit_floor)
            old = lift_samples(pred, lab, k, reference=ref, settings=dataclasses.replace(st, outlier_backend="open3d"),
                               seed=index)
        assert torch.equal(new.counts, old.counts) and int(new.counts.min()) > 1000
        assert torch.equal(new.points, old.points)
        for f in FIELDS:
            assert torch.equal(getattr(new.floor, f), getattr(old.floor, f))
        assert torch.equal(new.rotation, old.rotation) and torch.equal(new.translation, old.translation)
