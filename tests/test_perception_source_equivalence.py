"""The ``perception`` world source's faster path against frozen copies of the code it replaced, bit
for bit on real SynthDoor contexts (320 x 256, the benchmark's size): the cached camera rays and the
lean first-hit embree cast of :mod:`mdjax.synthdoor.render`, its render of some pixels (the outpainter casts
only the pixels outside the crop), the compiled label confusion, the alignment on the chain's
once-checked inputs, and the one-thread torch scope of
:func:`perception.synthdoor_sampler.perception_batch` (worlds, completions and diagnostics equal
the two-thread run of the frozen render)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mdjax.synthdoor import generator as G
from mdjax.synthdoor import render as R
from mdjax.synthdoor.sampler import room_prior_sample
from perception import render_backends as RB
from perception import synthdoor_sampler as PS


# -- frozen copies (mdjax/synthdoor/render.py before the speed-up) ------------------------------
def _frozen_pixel_rays(K, cam_to_world, width, height):
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1)
    dirs = (d / n[:, None]) @ cam_to_world[:3, :3].T
    return np.broadcast_to(cam_to_world[:3, 3], dirs.shape).copy(), dirs, 1.0 / n


def _frozen_cast(origins, dirs, boxes, *, engine="auto"):
    if engine == "numpy" or (engine == "auto" and not R.has_embree()):
        return R.cast_boxes(origins, dirs, boxes)
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh, _, face_box = R.boxes_mesh(boxes, np.zeros(len(boxes), np.int64))
    loc, ray, tri = RayMeshIntersector(mesh).intersects_location(origins, dirs, multiple_hits=False)
    t = np.full(len(origins), np.inf)
    b = np.full(len(origins), -1, np.int64)
    nrm = np.zeros((len(origins), 3))
    t[ray] = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
    b[ray] = face_box[tri]
    nrm[ray] = mesh.face_normals[tri]
    return t, b, nrm


def _frozen_render(boxes, labels, K, cam_to_world, width, height, *, rng, tints=None, engine="auto"):
    """The old render (it cast every pixel)."""
    o, d, zs = _frozen_pixel_rays(K, cam_to_world, width, height)
    t, b, nrm = _frozen_cast(o, d, boxes, engine=engine)
    ok = b >= 0
    lab = np.where(ok, np.asarray(labels)[np.maximum(b, 0)], -1)
    depth = np.where(ok, t * zs, 0.0)
    hit = np.where(ok[:, None], o + d * np.where(ok, t, 0.0)[:, None], 0.0)
    base = R.COLOURS[np.maximum(lab, 0)]
    if tints is not None:
        base = base * np.asarray(tints)[np.maximum(b, 0)]
    shade = 0.45 + 0.55 * np.abs(nrm @ R.LIGHT)
    texture = 1.0 + 0.06 * np.sin(23.0 * hit[:, 0]) * np.sin(23.0 * hit[:, 1]) * np.sin(23.0 * hit[:, 2])
    noise = rng.normal(0.0, 0.025, size=base.shape)
    rgb = np.clip(base * (shade * texture)[:, None] + noise, 0, 1)
    rgb = np.where(ok[:, None], rgb, 0.0)
    shape = (height, width)
    return ((rgb * 255).round().astype(np.uint8).reshape(*shape, 3), depth.astype(np.float32).reshape(shape),
            lab.astype(np.int8).reshape(shape), hit.astype(np.float32).reshape(*shape, 3))


# -- frozen copy (perception/render_backends.py before the speed-up) ---------------------------------
def _frozen_confuse(labels, confusion, rng):
    lab = np.asarray(labels)
    flat = lab.reshape(-1).astype(np.int64)
    ok = flat >= 0
    cum = np.cumsum(confusion, 1)
    cum[:, -1] = 1.0
    u = rng.uniform(size=int(ok.sum()))
    out = flat.copy()
    out[ok] = (u[:, None] >= cum[flat[ok]]).sum(1)
    return out.reshape(lab.shape)


def _frozen_lstsq(p, g, w, s_fallback, t_fallback):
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


# -- helpers --------------------------------------------------------------------------------------
def _same(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (what, a.dtype, b.dtype, a.shape, b.shape)
    assert a.tobytes() == b.tobytes(), what


def _context(i, room):
    ctx = G.generate_context(i, seed=5, room=room)
    rec = G.context_record(ctx)
    rec["visible_points"] = ctx.visible
    return rec, (ctx.rgb, ctx.depth, ctx.label)


@pytest.fixture(scope="module")
def contexts():
    return [_context(0, "bedroom"), _context(1, "kitchen")]


def _completions(rec, count, seed):
    """Room-prior completion scenes of ``rec`` with the widened camera they are rendered through."""
    view = RB.RenderOutpainter().view(rec)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        _, inst, west, shell = room_prior_sample(rec, None, rng)
        out.append(RB.completion_boxes(shell, inst, west))
    return view, out


# -- tests ----------------------------------------------------------------------------------------
def test_render_equals_frozen_render_and_consumes_the_rng_alike(contexts):
    for rec, _ in contexts:
        view, scenes = _completions(rec, 3, seed=1)
        cam = rec["camera"]
        cams = [(view.K, view.cam_to_world, view.width, view.height),
                (np.asarray(cam["K"]), np.asarray(cam["cam_to_world"]), int(cam["width"]), int(cam["height"]))]
        for engine in ("auto", "numpy"):
            for K, c2w, w, h in cams:
                rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
                for boxes, labels in scenes[: (3 if engine == "auto" else 1)]:
                    tints = np.random.default_rng(3).uniform(0.8, 1.2, (len(boxes), 3))
                    for tt in (None, tints):
                        a = _frozen_render(boxes, labels, K, c2w, w, h, rng=rng_a, tints=tt, engine=engine)
                        b = R.render(boxes, labels, K, c2w, w, h, rng=rng_b, tints=tt, engine=engine)
                        for x, y, name in zip(a, b, ("rgb", "depth", "label", "hit")):
                            _same(x, y, f"{engine} {name}")
                assert rng_a.bit_generator.state == rng_b.bit_generator.state


def test_render_of_some_pixels_equals_the_full_frozen_render_there(contexts):
    rec, _ = contexts[0]
    view, scenes = _completions(rec, 2, seed=4)
    crop = view.crop_mask()
    ragged = np.random.default_rng(0).uniform(size=crop.shape) < 0.3
    for engine in ("auto", "numpy"):
        for boxes, labels in scenes[: (2 if engine == "auto" else 1)]:
            for pixels in (~crop, ragged, np.zeros_like(crop)):
                rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
                a = _frozen_render(boxes, labels, view.K, view.cam_to_world, view.width, view.height, rng=rng_a,
                                   engine=engine)
                b = R.render(boxes, labels, view.K, view.cam_to_world, view.width, view.height, rng=rng_b,
                             engine=engine, pixels=pixels)
                assert rng_a.bit_generator.state == rng_b.bit_generator.state
                for x, y, miss, name in zip(a, b, (0, 0, -1, 0), ("rgb", "depth", "label", "hit")):
                    _same(x[pixels], y[pixels], f"{engine} {name}")
                    assert (y[~pixels] == miss).all(), name
    with pytest.raises(ValueError, match="pixels"):
        R.render(*scenes[0], view.K, view.cam_to_world, view.width, view.height, rng=np.random.default_rng(0),
                 pixels=crop[:-1])


def test_outpaint_without_observed_rgb_equals_frozen_render(contexts, monkeypatch):
    rec, (rgb, depth, label) = contexts[1]
    op = RB.RenderOutpainter()
    for obs in ((None, depth, label), (rgb, depth, label)):
        new = op.outpaint(rec, "sink", np.random.default_rng(3), observation=obs)
        with monkeypatch.context() as m:
            m.setattr(R, "render", _frozen_render_all_pixels)
            ref = op.outpaint(rec, "sink", np.random.default_rng(3), observation=obs)
        for f in ("rgb", "depth", "label", "boxes", "box_labels"):
            _same(getattr(ref, f), getattr(new, f), f)
        assert (ref.tries, ref.target_pixels) == (new.tries, new.target_pixels)


def test_confuse_equals_frozen_confuse(contexts):
    _, (_, _, label) = contexts[0]
    rng = np.random.default_rng(0)
    ragged = rng.integers(-1, 12, (37, 53)).astype(np.int8)
    skewed = rng.dirichlet(np.full(12, 0.3), 12)  # rows with near-zero entries
    skewed[3] = np.eye(12)[5]  # a row with exact zeros and a one
    for lab in (label, ragged, np.full((4, 5), -1)):
        for conf in (RB.confusion_matrix(0.02), RB.confusion_matrix(0.5), skewed):
            rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
            _same(_frozen_confuse(lab, conf, rng_a), RB.confuse(lab, conf, rng_b), "labels")
            assert rng_a.bit_generator.state == rng_b.bit_generator.state


def _alignment_batch(rec, obs):
    """Real alignment inputs: 3 noisy predicted depths of completions, the observed crop as reference."""
    view, scenes = _completions(rec, 3, seed=6)
    rng = np.random.default_rng(8)
    preds = []
    for boxes, labels in scenes:
        _, depth, _, _ = R.render(boxes, labels, view.K, view.cam_to_world, view.width, view.height, rng=rng)
        depth[view.crop_mask()] = view.embed(obs[1].astype(np.float32))[view.crop_mask()]
        preds.append(RB.NoisyRenderedDepth().predict(depth, rng)[0])
    return np.stack(preds), view.embed(obs[1].astype(np.float32)), view.crop_mask()


def test_alignment_on_checked_inputs_equals_ransac_affine(contexts):
    from perception import _checks, align

    for rec, obs in contexts:
        pred, ref, mask = _alignment_batch(rec, obs)
        kw = dict(threshold=0.15, num_hypotheses=256, num_samples=1024, seed=3)
        a = align.ransac_affine(pred, ref, mask, **kw)
        d, vd = _checks.as_depth(pred)
        g, vg = _checks.as_depth(ref)
        b = align._ransac_checked(d, vd, g, vg, _checks.as_mask(mask, shape=tuple(d.shape), field="mask"), **kw)
        for f in ("scale", "shift", "inlier_ratio", "num_shared"):
            _same(getattr(a, f).numpy(), getattr(b, f).numpy(), f)
        _same(align.apply_affine(pred, a).numpy(), align._apply_checked(d, vd, b).numpy(), "aligned depth")
        # the least-squares refit with its conversions hoisted, against the frozen one
        p2, g2 = d.reshape(3, -1), g.expand_as(d).reshape(3, -1)
        w = (vd & vg & torch.from_numpy(mask)).reshape(3, -1) & ((a.scale[:, None] * p2 + a.shift[:, None] - g2).abs() < 0.15)
        for x, y in zip(_frozen_lstsq(p2, g2, w, a.scale, a.shift), align._lstsq(p2, g2, w, a.scale, a.shift)):
            _same(x.numpy(), y.numpy(), "lstsq")


def test_cast_equals_frozen_cast_on_rays_from_anywhere(contexts):
    rec, _ = contexts[0]
    view, scenes = _completions(rec, 1, seed=2)
    boxes, _ = scenes[0]
    o, d, _ = R.pixel_rays(view.K, view.cam_to_world, view.width, view.height)
    rng = np.random.default_rng(0)
    o = o + rng.normal(0, 0.3, o.shape)  # origins that differ per ray; some inside boxes
    d = d * rng.uniform(0.5, 2.0, (len(d), 1))  # directions that are not unit
    for x, y, name in zip(_frozen_cast(o, d, boxes), R.cast(o, d, boxes), ("t", "box", "normal")):
        _same(x, y, name)


def test_cached_rays_are_pixel_rays_and_read_only(contexts):
    rec, _ = contexts[1]
    view = RB.RenderOutpainter().view(rec)
    a = _frozen_pixel_rays(view.K, view.cam_to_world, view.width, view.height)
    masks = [~view.crop_mask(), np.random.default_rng(0).uniform(size=(view.height, view.width)) < 0.5]
    for _ in range(2):
        sel, *b = R._view_rays(view.K, view.cam_to_world, view.width, view.height)
        assert sel is None
        for x, y, name in zip(a, b, ("origins", "dirs", "zscale")):
            _same(x, y, name)
        assert not any(x.flags.writeable for x in b)
        for m in masks + masks[::-1]:
            sel, *c = R._view_rays(view.K, view.cam_to_world, view.width, view.height, m)
            _same(sel, np.flatnonzero(m.reshape(-1)), "selection")
            for x, y, name in zip(a, c, ("origins", "dirs", "zscale")):
                _same(x[sel], y, name + " of the selection")
            assert not any(x.flags.writeable for x in c)
    other = view.K.copy()
    other[0, 2] += 1.0
    _same(_frozen_pixel_rays(other, view.cam_to_world, view.width, view.height)[1],
          R._view_rays(other, view.cam_to_world, view.width, view.height)[2], "dirs of another camera")


def _frozen_render_all_pixels(*args, pixels=None, **kw):
    """The old render in place of the new one: the old outpainter asked for every pixel."""
    return _frozen_render(*args, **kw)


def _batch_fields(pb):
    out = {k: getattr(pb, k) for k in ("planted_scale", "planted_shift", "fit_scale", "fit_shift", "inlier_ratio",
                                       "tilt_deg", "height_error")}
    for i, (w, l) in enumerate(zip(pb.worlds, pb.lifted)):
        out[f"world{i}"], out[f"lifted{i}"] = w, l
    for i, c in enumerate(pb.completions):
        for f in ("rgb", "depth", "label", "boxes", "box_labels"):
            out[f"completion{i}.{f}"] = getattr(c, f)
        out[f"completion{i}.tries"] = np.array([c.tries, c.target_pixels])
    return out


@pytest.mark.parametrize("floor", ["scene", "sample"])
def test_perception_batch_equals_frozen_two_thread_run(contexts, monkeypatch, floor):
    old_threads = torch.get_num_threads()
    for (rec, obs), target in zip(contexts, ("bed", "refrigerator")):
        rng = np.random.default_rng(11)
        new = PS.perception_batch(rec, target, 3, rng, observation=obs, floor=floor)
        state = rng.bit_generator.state
        assert torch.get_num_threads() == old_threads  # restored
        with monkeypatch.context() as m:
            m.setattr(R, "render", _frozen_render_all_pixels)
            m.setattr(PS, "TORCH_THREADS", 2)
            rng = np.random.default_rng(11)
            ref = PS.perception_batch(rec, target, 3, rng, observation=obs, floor=floor)
        assert rng.bit_generator.state == state
        a, b = _batch_fields(ref), _batch_fields(new)
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k], k)
        for ca, cb in zip(ref.completions, new.completions):
            assert len(ca.instances) == len(cb.instances)
            for ia, ib in zip(ca.instances, cb.instances):
                assert ia.label == ib.label
                _same(ia.parts, ib.parts, "instance parts")
