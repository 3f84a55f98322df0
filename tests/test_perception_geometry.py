"""Perception geometry on synthetic inputs with known answers, and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from mdjax.vocab import DEFAULT_VOCAB
from perception.align import apply_affine, ransac_affine
from perception.camera import Intrinsics
from perception.chain import LiftSettings, fit_scene_floor, lift_samples
from perception.crop import apply_crop, check_box, constrain_area, depth_band_crop
from perception.filter import trim_near_floor
from perception.floor import fit_floor
from perception.lift import backproject, pixel_rays
from perception.pack import Cloud, pack
from perception.synthetic import room_depth

FLOOR = DEFAULT_VOCAB.floor
K = Intrinsics(300.0, 310.0, 159.5, 119.5)


# ---------------------------------------------------------------- back-projection
def test_points_lie_on_pixel_rays_and_ray_depth_flag():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 8.0, (2, 240, 320)).astype(np.float32)
    p, valid = backproject(d, K)
    assert p.shape == (2, 240, 320, 3) and bool(valid.all())
    u, v = 17, 203
    assert torch.allclose(p[1, v, u], torch.tensor([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0]) * float(d[1, v, u]))
    pr, _ = backproject(d, K, depth_is_ray=True)
    assert torch.allclose(torch.linalg.vector_norm(pr, dim=-1), torch.tensor(d), rtol=1e-6)
    # same rays: the two differ only in length
    cos = (p * pr).sum(-1) / (p.norm(dim=-1) * pr.norm(dim=-1))
    assert float((1 - cos).abs().max()) < 1e-6


def test_intrinsics_scaling_keeps_rays():
    k2 = K.scaled(2.0)
    r1 = pixel_rays(240, 320, K)
    r2 = pixel_rays(480, 640, k2)
    # pixel (u, v) of the small image covers (2u, 2v)..(2u+1, 2v+1); its centre is at 2u + 0.5
    c = 0.25 * (r2[0::2, 0::2] + r2[1::2, 0::2] + r2[0::2, 1::2] + r2[1::2, 1::2])
    assert torch.allclose(c, r1, atol=1e-6)


def test_invalid_depth_is_masked():
    d = np.full((1, 10, 12), 2.0, np.float32)
    d[0, 0, 0], d[0, 1, 1], d[0, 2, 2], d[0, 3, 3] = np.nan, 0.0, -1.0, np.inf
    p, valid = backproject(d, K)
    assert int((~valid).sum()) == 4 and bool(torch.isfinite(p).all())


@pytest.mark.parametrize("bad,match", [
    (np.full((4, 4), np.nan, np.float32), "no valid pixel"),
    (np.zeros((2, 4, 4), np.float32), "no valid pixel"),
    (np.ones((4, 4), np.uint16), "floating-point depth"),
    (np.ones((2, 3, 4, 4), np.float32), "shape"),
    (np.ones((0, 4), np.float32), "non-empty"),
])
def test_bad_depth(bad, match):
    with pytest.raises(ValueError, match=match):
        backproject(bad, K)


@pytest.mark.parametrize("kw,match", [(dict(fx=0.0), "fx"), (dict(fy=-3.0), "fy"), (dict(cx=math.nan), "cx")])
def test_bad_intrinsics(kw, match):
    args = dict(fx=100.0, fy=100.0, cx=1.0, cy=1.0) | kw
    with pytest.raises(ValueError, match=match):
        Intrinsics(**args)


# ---------------------------------------------------------------- crop
def _band_scene(h=200, w=300):
    """Near block 8 %, a ramp rectangle R, far background; the 10–50 % band is a column range of R."""
    d = np.full((h, w), 8.0, np.float32)
    d[150:200, 0:96] = 0.5  # 4800 px = 8 %
    ys, xs = slice(20, 137), slice(40, 271)  # R: 117 x 231 = 27027 px = 45 %
    ramp = np.linspace(2.0, 3.0, 231, dtype=np.float32)
    d[ys, xs] = ramp[None, :]
    return d


def _reference_box(d):
    vals = d[np.isfinite(d) & (d > 0)]
    near, far = np.percentile(vals, [10, 50])
    band = (d >= near) & (d <= far)
    ys, xs = np.nonzero(band)
    return xs.min(), ys.min(), xs.max() + 1, ys.max() + 1


def test_crop_band_is_the_percentile_band_bbox():
    d = _band_scene()
    box = depth_band_crop(d)
    x0, y0, x1, y1 = _reference_box(d)
    frac = (x1 - x0) * (y1 - y0) / d.size
    assert 0.10 <= frac <= 0.50  # no resizing needed here
    assert box.as_tuple() == (x0, y0, x1, y1)


def test_crop_keeps_largest_component_only():
    d = _band_scene()
    d[170:180, 200:210] = 2.5  # a small disconnected blob inside the band
    box = depth_band_crop(d)
    assert box.y1 <= 137  # the blob (rows 170-180) is not in the crop


def test_crop_small_region_grows_about_centre():
    # a checkerboard puts every other pixel in the band but keeps them 4-isolated,
    # so the largest component is the solid 20 x 10 block (0.5 % of the image)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:200, :200]
    d = np.where((xx + yy) % 2 == 0, rng.uniform(2.0, 3.0, (200, 200)), rng.uniform(6.0, 9.0, (200, 200)))
    d[90:110, 95:105] = 2.5
    box = depth_band_crop(d.astype(np.float32))
    assert abs(box.area_fraction - 0.10) < 0.005
    assert abs(0.5 * (box.x0 + box.x1) - 100) <= 1 and abs(0.5 * (box.y0 + box.y1) - 100) <= 1
    # isotropic: the aspect of the component (block plus touching band pixels, ~12 x 22) is kept
    assert abs((box.x1 - box.x0) / (box.y1 - box.y0) - 12 / 22) < 0.03


def test_constrain_area_shrinks_and_clips():
    b = constrain_area(0, 0, 200, 200, height=200, width=200)
    assert abs(b.area_fraction - 0.5) < 0.01 and (b.x0 + b.x1) / 2 == 100
    c = constrain_area(0, 0, 20, 20, height=200, width=200)  # grows about (10, 10), clipped at 0
    assert c.x0 == 0 and c.y0 == 0 and c.area_fraction < 0.10


@given(st.integers(0, 150), st.integers(0, 150), st.integers(1, 100), st.integers(1, 100))
@settings(max_examples=60, deadline=None)
def test_constrain_area_always_inside_image(x, y, w, h):
    b = constrain_area(x, y, x + w, y + h, height=160, width=240)
    check_box(b, height=160, width=240)
    assert b.area_fraction <= 0.5 + 0.02


@pytest.mark.parametrize("box", [(-1, 0, 10, 10), (0, 0, 301, 10), (5, 5, 5, 10), (0, 0, 10, 201), (0.5, 0, 3, 3)])
def test_crop_outside_image_raises(box):
    img = np.zeros((200, 300, 3), np.uint8)
    with pytest.raises(ValueError, match="crop"):
        apply_crop(img, box)


def test_apply_crop_views():
    img = np.arange(200 * 300 * 3, dtype=np.uint8).reshape(200, 300, 3)
    out = apply_crop(img, (10, 20, 40, 60))
    assert out.shape == (40, 30, 3) and np.array_equal(out.numpy(), img[20:60, 10:40])
    batch = torch.zeros(2, 50, 60)
    assert apply_crop(batch, (0, 0, 60, 10), batched=True).shape == (2, 10, 60)


# ---------------------------------------------------------------- alignment
def _planted(scale, shift, outliers, seed, shape=(120, 160)):
    rng = np.random.default_rng(seed)
    pred = rng.uniform(1.0, 6.0, shape).astype(np.float32)
    gt = scale * pred + shift + rng.normal(0, 0.02, shape)
    out = rng.random(shape) < outliers
    gt[out] = rng.uniform(0.2, 12.0, int(out.sum()))
    return pred, gt.astype(np.float32)


def test_ransac_recovers_planted_affine_under_30pct_outliers():
    planted = [(1.37, -0.42), (0.8, 0.6), (2.1, 0.05)]
    preds, gts = zip(*[_planted(s, t, 0.30, seed) for seed, (s, t) in enumerate(planted)])
    fit = ransac_affine(np.stack(preds), np.stack(gts), seed=3)
    for i, (s, t) in enumerate(planted):
        assert abs(float(fit.scale[i]) - s) < 0.01 and abs(float(fit.shift[i]) - t) < 0.03
        # inliers: the 70 % clean pixels plus outliers that land within 0.15 m by chance
        assert 0.69 < float(fit.inlier_ratio[i]) < 0.75
    # a plain least-squares fit is pulled far away by the outliers
    p, g = preds[0].ravel().astype(np.float64), gts[0].ravel().astype(np.float64)
    s_ls = np.polyfit(p, g, 1)[0]
    assert abs(s_ls - 1.37) > 0.1
    again = ransac_affine(np.stack(preds), np.stack(gts), seed=3)
    assert torch.equal(again.scale, fit.scale)  # seeded


def test_ransac_uses_shared_region_only():
    pred, gt = _planted(1.2, 0.3, 0.0, 5)
    ref = gt.copy()
    ref[:, 80:] = np.nan  # observed only on the left half
    mask = np.zeros_like(gt, bool)
    mask[:60] = True
    fit = ransac_affine(pred, ref, mask)
    assert int(fit.num_shared[0]) == 60 * 80
    aligned = apply_affine(pred[None], fit)
    assert float((aligned[0] - torch.tensor(gt)).abs().mean()) < 0.03


@pytest.mark.parametrize("pred,ref,match", [
    (np.full((8, 8), 2.0, np.float32), np.full((8, 8), 3.0, np.float32), "varies"),
    (np.ones((8, 8), np.float32), np.full((8, 8), np.nan, np.float32), "no valid pixel"),
    (np.ones((8, 8), np.float32), np.ones((8, 9), np.float32), "reference"),
])
def test_ransac_bad_input(pred, ref, match):
    with pytest.raises(ValueError, match=match):
        ransac_affine(pred, ref)


# ---------------------------------------------------------------- floor / chain
def test_floor_fit_recovers_synthetic_camera_height():
    k = Intrinsics.from_fov(320, 240, 70)
    d, lab = room_depth(240, 320, k, cam_height=1.37, pitch_deg=25)
    p, valid = backproject(d, k)
    m = (torch.tensor(lab) == FLOOR)[None] & valid
    plane = fit_floor(p.reshape(1, -1, 3), m.reshape(1, -1))
    assert abs(float(plane.height[0]) - 1.37) < 1e-3
    a = math.radians(25)
    assert torch.allclose(plane.normal[0], torch.tensor([0.0, -math.cos(a), -math.sin(a)]), atol=1e-3)
    assert float(plane.inlier_ratio[0]) > 0.999


def test_unfittable_floor_raises():
    rng = np.random.default_rng(0)
    blob = torch.tensor(rng.uniform(-1, 1, (1, 2000, 3)), dtype=torch.float32)
    with pytest.raises(ValueError, match="cannot be fitted"):
        fit_floor(blob)
    with pytest.raises(ValueError, match="at least 50 floor points"):
        fit_floor(blob[:, :10])


def test_trim_semantics():
    xyz = torch.tensor([[0, 0, 0.05], [0, 0, 0.05], [0, 0, 0.3], [0, 0, 0.3], [0, 0, -0.5], [0, 0, -0.1]])
    lab = torch.tensor([FLOOR, 9, FLOOR, 9, 9, FLOOR])
    out = trim_near_floor(Cloud(xyz, lab, torch.zeros(6, dtype=torch.int64), 1))
    # kept: floor at 5 cm, table at 30 cm, floor at -10 cm; dropped: table at 5 cm, floor at 30 cm, table below
    assert out.label.tolist() == [FLOOR, 9, FLOOR]
    assert out.xyz[:, 2].tolist() == pytest.approx([0.05, 0.3, -0.1])


def test_pack_pads_and_refuses_overflow():
    c = Cloud(torch.ones(5, 3), torch.tensor([1, 2, 3, 4, 5]), torch.tensor([0, 0, 0, 2, 2]), 3)
    p = pack(c)
    assert p.shape == (3, 3, 4)
    assert p[1, :, 3].tolist() == [-1, -1, -1] and p[0, :, 3].tolist() == [1, 2, 3] and p[2, 2].tolist() == [0, 0, 0, -1]
    with pytest.raises(ValueError, match="num_points"):
        pack(c, num_points=2)


def _chain_batch(b=3, h=192, w=256, seed=0):
    k = Intrinsics.from_fov(w, h, 70)
    d, lab = room_depth(h, w, k, cam_height=1.45, pitch_deg=20)
    rng = np.random.default_rng(seed)
    planted = [(1.1 + 0.1 * i, -0.2 + 0.15 * i) for i in range(b)]
    pred = np.stack([(d - t) / s + rng.normal(0, 0.005, d.shape) for s, t in planted]).astype(np.float32)
    ref = d.copy()
    ref[:, : w // 3] = 0  # the observed crop is the middle third
    ref[:, 2 * w // 3:] = 0
    return k, d, lab, pred, ref, planted


def test_lift_chain_end_to_end():
    k, d, lab, pred, ref, planted = _chain_batch()
    labs = np.broadcast_to(lab, pred.shape).copy()
    tm = {}
    res = lift_samples(pred, labs, k, reference=ref, settings=LiftSettings(pixel_stride=2), timings=tm)
    assert set(tm) >= {"align", "floor", "outliers", "pack"}
    for i, (s, t) in enumerate(planted):
        assert abs(float(res.fit.scale[i]) - s) < 0.01 and abs(float(res.fit.shift[i]) - t) < 0.03
    assert torch.allclose(res.floor.height, torch.full((3,), 1.45), atol=0.02)
    pts = res.points
    valid = pts[..., 3] >= 0
    assert torch.equal(valid.sum(1), res.counts)
    z, lbl = pts[..., 2], pts[..., 3]
    floor_z = z[valid & (lbl == FLOOR)]
    assert float(floor_z.abs().max()) < 0.05 and float(floor_z.abs().mean()) < 0.01
    other = valid & (lbl != FLOOR)
    assert float(z[other].min()) >= 0.2 - 1e-6  # trimmed band
    assert float(z[other].max()) < 2.8 + 0.1  # under the ceiling
    present = set(lbl[valid].long().unique().tolist())
    assert {0, 1, 9, FLOOR} <= present  # walls, bed, table, floor survive
    # pad rows are canonical
    assert bool((pts[~valid] == torch.tensor([0.0, 0.0, 0.0, -1.0])).all())


def test_scene_floor_is_shared_by_samples():
    k, d, lab, pred, ref, _ = _chain_batch(b=2)
    labs = np.broadcast_to(lab, pred.shape).copy()
    st_ = LiftSettings(pixel_stride=2)
    scene = fit_scene_floor(d, lab, k, settings=st_)
    res = lift_samples(pred, labs, k, reference=ref, floor=scene, settings=st_)
    assert res.floor is scene and torch.allclose(res.rotation[0], res.rotation[1])
    assert abs(float(scene.height[0]) - 1.45) < 1e-3


def test_lift_bad_inputs():
    k, d, lab, pred, ref, _ = _chain_batch(b=1, h=96, w=128)
    with pytest.raises(ValueError, match="empty segmentation"):
        lift_samples(pred, np.full(pred.shape, -1), k)
    no_floor = np.where(lab == FLOOR, 0, lab)[None]
    with pytest.raises(ValueError, match="floor pixels"):
        lift_samples(pred, no_floor, k)
    with pytest.raises(ValueError, match="labels"):
        lift_samples(pred, lab[None, :-1], k)
    with pytest.raises(ValueError, match="labels"):
        lift_samples(pred, np.full(pred.shape, 12), k)
    with pytest.raises(ValueError, match="integer label map"):
        lift_samples(pred, lab[None].astype(np.float32), k)
    with pytest.raises(ValueError, match="reference"):
        lift_samples(pred, lab[None], k, reference=ref[:, :-2])
    with pytest.raises(ValueError, match="no valid pixel"):
        lift_samples(np.full_like(pred, np.nan), lab[None], k)


@pytest.mark.parametrize("img,match", [
    (np.zeros((20, 30), np.uint8), "RGB"),
    (np.zeros((20, 30, 4), np.uint8), "RGB"),
    (np.zeros((20, 30, 3), np.int32), "uint8 or float"),
    (np.full((20, 30, 3), 2.0, np.float32), r"\[0, 1\]"),
    (np.full((20, 30, 3), np.nan, np.float32), "finite"),
    (np.zeros((0, 30, 3), np.uint8), "non-empty"),
])
def test_bad_images(img, match):
    from perception.crop import crop_image

    with pytest.raises(ValueError, match=match):
        crop_image(img, (0, 0, 5, 5))


def test_crop_image_ok():
    from perception.crop import crop_image

    img = np.random.default_rng(0).integers(0, 255, (20, 30, 3), dtype=np.uint8)
    assert np.array_equal(crop_image(img, (2, 3, 12, 8))[0].numpy(), img[3:8, 2:12])


def test_public_api_conventions():
    """Every public function/class of the geometry modules has a docstring; options after the
    array arguments are keyword-only (STYLE.md)."""
    import importlib
    import inspect

    mods = ["align", "camera", "chain", "crop", "filter", "floor", "lift", "pack", "ade20k", "bridge", "runner"]
    for name in mods:
        mod = importlib.import_module(f"perception.{name}")
        assert mod.__doc__, name
        for attr, obj in vars(mod).items():
            if attr.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj) or inspect.isclass(obj):
                assert obj.__doc__, f"perception.{name}.{attr} has no docstring"
            if inspect.isfunction(obj):
                params = list(inspect.signature(obj).parameters.values())
                positional = [p for p in params if p.kind is p.POSITIONAL_OR_KEYWORD]
                assert len(positional) <= 4, f"perception.{name}.{attr}: too many positional parameters"


def test_voxel_downsample_huge_extent_matches_fast_path():
    from perception.filter import voxel_downsample

    rng = np.random.default_rng(0)
    xyz = torch.tensor(rng.uniform(0, 2, (400, 3)), dtype=torch.float32)
    lab = torch.tensor(rng.integers(0, 3, 400))
    c = Cloud(xyz, lab, torch.zeros(400, dtype=torch.int64), 1)
    fast = voxel_downsample(c, voxel=0.5)
    far = torch.cat([xyz, torch.tensor([[1e7, -1e7, 1e7]])])  # one wild point forces the row path
    slow = voxel_downsample(Cloud(far, torch.cat([lab, torch.tensor([0])]), torch.zeros(401, dtype=torch.int64), 1),
                            voxel=1e-3)
    assert slow.xyz.shape[0] == 401  # every point in its own 1 mm voxel
    assert fast.label.tolist() == sorted(fast.label.tolist())  # sorted by (sample, label, voxel)
    for lbl in range(3):  # centroids per label equal the numpy grouping
        sel = lab == lbl
        keys = np.floor(xyz[sel].numpy() / 0.5).astype(int)
        assert int((fast.label == lbl).sum()) == len({tuple(r) for r in keys})
