"""The fused RANSAC scoring of the depth alignment gives the previous implementation's fits bit for bit (issue 11).

``perception.align.ransac_affine`` counts each hypothesis' inliers in one numba pass; the float32
multiply, add, subtract and absolute value are the same IEEE operations in the same order as the
broadcast torch expression they replace. ``_reference_ransac_affine`` below is the implementation
before that change (commit 95ee541), frozen here; every field of the fits must be equal
(``torch.equal``) on real depth frames from ../shared/data and on the benchmark's synthetic batch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from perception import _checks
from perception import datasets as ds
from perception.align import ransac_affine, sample_valid

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RGBD = DATA / "open3d_rgbd"
SUN = DATA / "sunrgbd"
FIELDS = ("scale", "shift", "inlier_ratio", "num_shared")


def need(path: Path):
    if not path.exists():
        pytest.skip(f"reference data {path} is missing (see ../shared/data/README.md)")


def _reference_ransac_affine(pred, reference, mask=None, *, threshold=0.15, num_hypotheses=256, num_samples=2048,
                             positive_scale=True, seed=0):
    from perception.align import AffineFit

    p, vp = _checks.as_depth(pred, field="pred")
    g, vg = _checks.as_depth(reference, field="reference")
    b = p.shape[0]
    g, vg = g.expand_as(p), vg.expand_as(p)
    valid = vp & vg
    if mask is not None:
        valid = valid & _checks.as_mask(mask, shape=tuple(p.shape), field="mask")
    valid = valid.reshape(b, -1)
    n = valid.sum(1)
    pf, gf = p.reshape(b, -1), g.reshape(b, -1)
    gen = torch.Generator().manual_seed(int(seed))
    idx = sample_valid(valid, int(num_samples), gen)
    ps, gs = pf.gather(1, idx), gf.gather(1, idx)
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
    res = (s[:, :, None] * ps[:, None, :] + t[:, :, None] - gs[:, None, :]).abs_()
    score = (res < threshold).sum(-1)
    score = torch.where(ok, score, torch.full_like(score, -1))
    best = score.argmax(1)
    s0, t0 = s.gather(1, best[:, None]), t.gather(1, best[:, None])
    inl = valid & ((s0 * pf + t0 - gf).abs() < threshold)
    s1, t1 = _reference_lstsq(pf, gf, inl, s0[:, 0], t0[:, 0])
    final = valid & ((s1[:, None] * pf + t1[:, None] - gf).abs() < threshold)
    ratio = final.sum(1).float() / n.float()
    return AffineFit(s1.float(), t1.float(), ratio, n)


def _reference_lstsq(p, g, w, s_fallback, t_fallback):
    wd = w.double()
    pd, gd = p.double() * wd, g.double() * wd
    n = wd.sum(1)
    sp, sg = pd.sum(1), gd.sum(1)
    spp, spg = (pd * p.double()).sum(1), (pd * g.double()).sum(1)
    den = n * spp - sp * sp
    ok = (n >= 2) & (den.abs() > 1e-12 * torch.clamp(n * spp, min=1e-30))
    s = torch.where(ok, (n * spg - sp * sg) / torch.where(ok, den, torch.ones_like(den)), s_fallback.double())
    t = torch.where(ok, (sg - s * sp) / torch.clamp(n, min=1), t_fallback.double())
    return s, t


def assert_same_fit(pred, ref, mask=None, **kw):
    new = ransac_affine(pred, ref, mask, **kw)
    old = _reference_ransac_affine(pred, ref, mask, **kw)
    for f in FIELDS:
        assert torch.equal(getattr(new, f), getattr(old, f)), (f, getattr(new, f), getattr(old, f))
    return new


def _biased(depth, count, seed):
    """``count`` predictions of a real depth map under planted affine biases, 1 cm noise and 5 % wild pixels."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        p = (depth - (-0.3 + 0.04 * i)) / (1.0 + 0.05 * i) + rng.normal(0.0, 0.01, depth.shape)
        wild = rng.random(depth.shape) < 0.05
        p[wild] = rng.uniform(0.5, 10.0, int(wild.sum()))
        out.append(np.where(depth > 0, p, 0.0))
    return torch.tensor(np.stack(out), dtype=torch.float32)


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_sunrgbd_frames(index):
    need(SUN)
    depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png").astype(np.float64)
    pred = _biased(depth, 4, index)
    ref = depth.copy()
    w = depth.shape[1]
    ref[:, : w // 3] = 0  # the observed middle third, as the chain's doorway crop
    ref[:, 2 * w // 3:] = 0
    for seed in (0, 5):
        fit = assert_same_fit(pred, torch.tensor(ref, dtype=torch.float32), seed=seed)
        assert torch.allclose(fit.scale, torch.tensor([1.0 + 0.05 * i for i in range(4)]), atol=0.01)
    assert_same_fit(pred[:, ::4, ::4], torch.tensor(ref[::4, ::4], dtype=torch.float32), num_hypotheses=64,
                    positive_scale=False, seed=1)


@pytest.mark.parametrize("name,decode,depth_file", [
    ("TUM", ds.tum_depth, "TUM_depth.png"),
    ("NYU", ds.nyu_depth, "NYU_depth.pgm"),
])
def test_primesense_frames_with_mask(name, decode, depth_file):
    need(RGBD)
    depth = np.nan_to_num(decode(RGBD / "RGBD" / "other_formats" / depth_file).astype(np.float64))
    pred = _biased(depth, 3, 2)
    mask = np.zeros(depth.shape, dtype=bool)
    mask[100:400, 150:500] = True
    for seed in (0, 3):
        assert_same_fit(pred, torch.tensor(depth, dtype=torch.float32), torch.tensor(mask), seed=seed)


def test_benchmark_batch():
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import bench_perception as bp

    k, depth, labels, pred, lab, ref = bp.make_batch(8, 768, seed=0)
    for seed in (0, 1):
        assert_same_fit(pred[:, ::4, ::4], ref[::4, ::4], seed=seed)
