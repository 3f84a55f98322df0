"""Render-backed perception backends and the perception-backed SynthDoor sampler, against planted truth:
the widened camera's rays, the re-rendered observation, the planted depth bias recovered by the
alignment, the zero-noise world on the completion's surfaces, the planted confusion rate, seeding,
the conditioned target where the room-prior layout put it, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from mdjax.synthdoor import generator as G
from mdjax.synthdoor import render as R
from mdjax.synthdoor import sampler as S
from perception.synthdoor_sampler import perception_batch, perception_worlds
from mdjax.vocab import DEFAULT_VOCAB
from perception import render_backends as RB

CFG = G.GeneratorConfig(width=160, height=128)
EXACT = {"depth_model": RB.NoisyRenderedDepth(noise=0.0), "segmenter": RB.NoisyRenderedSegmentation(rate=0.0, min_area=0)}


def _context(i, room):
    ctx = G.generate_context(i, seed=3, room=room, config=CFG)
    rec = G.context_record(ctx)
    rec["visible_points"] = ctx.visible
    return ctx, rec, (ctx.rgb, ctx.depth, ctx.label)


@pytest.fixture(scope="module")
def ctx_bedroom():
    return _context(0, "bedroom")


@pytest.fixture(scope="module")
def ctx_kitchen():
    return _context(1, "kitchen")


def test_outpaint_view_rays_match_the_crop(ctx_bedroom):
    ctx, rec, _ = ctx_bedroom
    v = RB.RenderOutpainter().view(rec)
    u0, v0, u1, v1 = ctx.crop
    assert v.pad == round(500 * max(u1 - u0, v1 - v0) / 768)
    assert (v.width, v.height) == (u1 - u0 + 2 * v.pad, v1 - v0)
    _, d_orig, _ = R.pixel_rays(ctx.K, ctx.cam_to_world, CFG.width, CFG.height)
    _, d_wide, _ = R.pixel_rays(v.K, v.cam_to_world, v.width, v.height)
    a = d_orig.reshape(CFG.height, CFG.width, 3)[v0:v1, u0:u1]
    b = d_wide.reshape(v.height, v.width, 3)[:, v.pad:v.width - v.pad]
    np.testing.assert_allclose(a, b, atol=1e-12)
    # perception's intrinsics (integer pixel centres) give the same rays
    intr = v.intrinsics()
    uu, vv = 7, 5
    r = np.array([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, 1.0])
    np.testing.assert_allclose(ctx.cam_to_world[:3, :3] @ (r / np.linalg.norm(r)),
                               d_wide.reshape(v.height, v.width, 3)[vv, uu], atol=1e-12)


def test_observed_view_rerender_equals_stored_image(ctx_bedroom):
    ctx, rec, _ = ctx_bedroom
    rgb, depth, label = RB.observed_view(rec)
    assert rgb is None
    np.testing.assert_allclose(depth, ctx.depth, atol=1e-5)
    np.testing.assert_array_equal(label, ctx.label)


def test_depth_backend_planted_affine_and_noise():
    rng = np.random.default_rng(0)
    d = rng.uniform(1.0, 6.0, size=(200, 300)).astype(np.float32)
    d[:10] = 0.0
    pred, s, t = RB.NoisyRenderedDepth(noise=0.0).predict(d, np.random.default_rng(1))
    np.testing.assert_allclose((s * pred + t)[10:], d[10:], rtol=1e-5)
    assert (pred[:10] == 0).all() and 0.7 <= s <= 1.4 and -0.3 <= t <= 0.3
    pred, s, t = RB.NoisyRenderedDepth(noise=0.02).predict(d, np.random.default_rng(1))
    rel = (s * pred[10:] + t) / d[10:] - 1.0
    assert abs(rel.std() - 0.02) < 0.001 and abs(rel.mean()) < 0.001


def test_confusion_rate_matches_planted_rate():
    rng = np.random.default_rng(2)
    lab = rng.integers(-1, 12, size=(500, 500))
    seg = RB.NoisyRenderedSegmentation(rate=0.1, min_area=0)
    out = seg.segment(lab, np.random.default_rng(3))
    np.testing.assert_array_equal(out[lab == -1], -1)
    ok = lab >= 0
    n = int(ok.sum())
    changed = int((out[ok] != lab[ok]).sum())
    assert abs(changed / n - 0.1) < 5 * np.sqrt(0.1 * 0.9 / n)
    # the wrong label is uniform over the other 11 labels
    wrong = (out[ok] - lab[ok]) % 12
    counts = np.bincount(wrong[wrong > 0], minlength=12)[1:]
    assert stats.chisquare(counts).pvalue > 1e-4
    # a given (asymmetric) confusion matrix is reproduced empirically
    C = np.eye(12)
    C[3] = 0.0
    C[3, [3, 9, 0]] = [0.6, 0.3, 0.1]  # chair -> table 30 %, -> other 10 %
    got = RB.confuse(np.full(100_000, 3), C, np.random.default_rng(4))
    np.testing.assert_allclose(np.bincount(got, minlength=12)[[3, 9, 0]] / 1e5, [0.6, 0.3, 0.1], atol=0.006)


def test_segmentation_area_rule_drops_small_classes():
    lab = np.full((100, 100), DEFAULT_VOCAB.floor)
    lab[:20] = 1          # bed: 20 %
    lab[50, :40] = 9      # table: 0.4 % < 0.5 %
    out = RB.NoisyRenderedSegmentation(rate=0.0).segment(lab, np.random.default_rng(0))
    assert (out[50, :40] == DEFAULT_VOCAB.other).all() and (out[:20] == 1).all()


def test_alignment_recovers_planted_scale_and_shift(ctx_bedroom):
    _, rec, obs = ctx_bedroom
    b = perception_batch(rec, "bed", 4, np.random.default_rng(5), observation=obs)
    np.testing.assert_allclose(b.fit_scale / b.planted_scale, 1.0, atol=0.01)
    np.testing.assert_allclose(b.fit_shift, b.planted_shift, atol=0.03)
    assert (b.inlier_ratio > 0.95).all() and np.ptp(b.planted_scale) > 0.05
    e = perception_batch(rec, "bed", 3, np.random.default_rng(5), observation=obs, **EXACT)
    np.testing.assert_allclose(e.fit_scale, e.planted_scale, rtol=1e-3)
    np.testing.assert_allclose(e.fit_shift, e.planted_shift, atol=5e-3)


@pytest.mark.parametrize("floor", ["scene", "sample"])
def test_zero_noise_world_lies_on_the_completion(ctx_bedroom, floor):
    _, rec, obs = ctx_bedroom
    b = perception_batch(rec, "bed", 2, np.random.default_rng(6), observation=obs, floor=floor, **EXACT)
    assert np.abs(b.tilt_deg).max() < 0.1 and np.abs(b.height_error).max() < 0.005
    voxel = 0.05
    for comp, lifted in zip(b.completions, b.lifted):
        assert len(lifted) > 500
        surf = S.box_surface_points(comp.boxes, comp.box_labels, 2500.0, np.random.default_rng(0))
        d, i = cKDTree(surf[:, :3]).query(lifted[:, :3])
        assert np.median(d) < 2 * voxel and np.quantile(d, 0.95) < 2 * voxel
        assert np.mean(surf[i, 3] == lifted[:, 3]) > 0.95  # labels of the surface they lie on
        # completeness: the rendered surface outside the crop (above the trimmed band) is covered
        v = RB.RenderOutpainter().view(rec)
        _, _, _, hit = R.render(comp.boxes, comp.box_labels, v.K, v.cam_to_world, v.width, v.height,
                                rng=np.random.default_rng(0))
        lab = comp.label
        keep = ~v.crop_mask() & (lab >= 0) & ((hit[..., 2] >= 0.25) | (lab == DEFAULT_VOCAB.floor))
        d2, _ = cKDTree(lifted[:, :3]).query(hit[keep])
        assert np.quantile(d2, 0.95) < 2 * voxel


def test_worlds_fuse_visible_and_are_deterministic(ctx_kitchen):
    _, rec, obs = ctx_kitchen
    a = perception_worlds(rec, "refrigerator", 2, np.random.default_rng(7), observation=obs)
    b = perception_worlds(rec, "refrigerator", 2, np.random.default_rng(7), observation=obs)
    c = perception_worlds(rec, "refrigerator", 2, np.random.default_rng(8), observation=obs)
    vis = G.voxel_dedup(rec["visible_points"], S.VISIBLE_VOXEL)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == np.float32 and x.shape[1] == 4
        np.testing.assert_array_equal(x[-len(vis):], vis)
        assert np.isin(x[:, 3], np.arange(DEFAULT_VOCAB.num_labels)).all()
    assert not np.array_equal(a[0], c[0])


def test_target_appears_where_the_layout_put_it(ctx_kitchen):
    _, rec, obs = ctx_kitchen
    label = DEFAULT_VOCAB.label_of("chair")
    b = perception_batch(rec, "chair", 4, np.random.default_rng(9), observation=obs)
    found = 0
    for comp, lifted in zip(b.completions, b.lifted):
        boxes = np.array([i.box for i in comp.instances if i.label == label])
        assert len(boxes), "the conditioned completion holds the target"
        pts = lifted[lifted[:, 3] == label, :3]
        if comp.target_pixels < 20 or len(pts) < 10:
            continue
        found += 1
        lo, hi = boxes[None, :, :3] - 0.10, boxes[None, :, 3:] + 0.10
        inside = ((pts[:, None] >= lo) & (pts[:, None] <= hi)).all(-1).any(1)
        assert inside.mean() > 0.8  # confusion scatters a few target-labelled points elsewhere
    assert found >= 3


def test_bad_input_names_the_field(ctx_bedroom):
    _, rec, obs = ctx_bedroom
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="target"):
        perception_worlds(rec, "sofa", 2, rng, observation=obs)
    with pytest.raises(ValueError, match="num_samples"):
        perception_worlds(rec, "bed", 0, rng, observation=obs)
    with pytest.raises(ValueError, match="rec.crop"):
        perception_worlds({k: v for k, v in rec.items() if k != "crop"}, "bed", 1, rng, observation=obs)
    with pytest.raises(ValueError, match="observation.depth"):
        perception_worlds(rec, "bed", 1, rng, observation=(obs[0], obs[1][:-1], obs[2]))
    with pytest.raises(ValueError, match="rng"):
        perception_worlds(rec, "bed", 1, 0, observation=obs)
    with pytest.raises(ValueError, match="floor"):
        perception_worlds(rec, "bed", 1, rng, observation=obs, floor="ceiling")
    with pytest.raises(ValueError, match="crop"):
        RB.outpaint_view(np.eye(3) * 100, np.eye(4), (10, 10, 5, 20))
    with pytest.raises(ValueError, match="scale_range"):
        RB.NoisyRenderedDepth(scale_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="noise"):
        RB.NoisyRenderedDepth(noise=-0.1)
    with pytest.raises(ValueError, match="rate"):
        RB.NoisyRenderedSegmentation(rate=1.5)
    with pytest.raises(ValueError, match="confusion"):
        RB.NoisyRenderedSegmentation(confusion=np.ones((12, 12)))
    with pytest.raises(ValueError, match="target_tries"):
        RB.RenderOutpainter(target_tries=0)


def test_runner_shard_with_render_backends(tmp_path):
    from perception.chain import LiftSettings
    from perception.runner import Backend, LiftStage, run_shard

    bench = tmp_path / "bench"
    G.write_benchmark(bench, contexts=1, seed=5, config=CFG, progress=False)  # synthdoor-3: seed 2 has no task
    _, contexts = S.load_benchmark(bench)
    rec = next(iter(contexts.values()))
    stages = [RB.RenderOutpainter(), RB.NoisyRenderedDepth(noise=0.0), RB.NoisyRenderedSegmentation(rate=0.0),
              LiftStage(LiftSettings(pixel_stride=2))]
    assert all(isinstance(s, Backend) for s in stages)
    q = RB.synthdoor_query(rec, "bed", 2, bench_dir=bench)
    man = run_shard([q], tmp_path / "shard", stages, progress=False)
    assert man["queries"][q.id]["status"] == "complete"
    with np.load(tmp_path / "shard" / q.id / "lift.npz") as z, np.load(tmp_path / "shard" / q.id / "depth.npz") as d:
        assert z["points"].shape[0] == 2 and (z["counts"] > 100).all()
        np.testing.assert_allclose(z["scale"], d["planted_scale"], rtol=1e-3)
        np.testing.assert_allclose(z["shift"], d["planted_shift"], atol=5e-3)
