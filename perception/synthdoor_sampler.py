"""The perception-backed SynthDoor sampler: render-backed model stages + the real lifting chain.

Registered as the world source ``perception`` by :mod:`perception.source` (:data:`mdjax.sources.SOURCES`,
announced through the ``mdjax.sources`` entry point, which imports this module only when the source
runs): ``mdjax reproduce`` and ``mdjax synthdoor sample`` find it by name.

Per task, :func:`perception_batch`:

1. *Observation.* The context's image (``images/<context>.npz``, or
   re-rendered: :func:`perception.render_backends.observed_view`): its depth is
   the metric reference of the alignment (SynthDoor's observation depth is
   exact, like its visible cloud); its labels go through the same
   segmentation backend; the scene floor is fitted once on it (every 4th pixel)
   (:func:`perception.chain.fit_scene_floor`, the paper's convention: "the
   same transformation is applied to all sampled point clouds"), or per
   sample on the aligned predicted depth with ``floor="sample"``.
2. *Per sample* (N of them): a room-prior completion rendered through the
   widened crop camera (:class:`~perception.render_backends.RenderOutpainter`),
   the depth backend's biased, noisy depth
   (:class:`~perception.render_backends.NoisyRenderedDepth`) and the
   segmentation backend's confused labels
   (:class:`~perception.render_backends.NoisyRenderedSegmentation`).
3. *Lifting*, all N at once: :func:`perception.chain.lift_samples` with the
   observed crop depth (in the widened frame, 0 elsewhere) as reference
   (RANSAC affine alignment on the crop), back-projection with the widened
   intrinsics, the floor frame, trim, voxel, statistical outlier removal,
   pack. The crop's pixels are not lifted by default (``lift_crop=False``):
   they are the observation, which is fused exactly instead (step 5).
4. *World frame.* The chain's floor-aligned frame (z up, floor at z = 0,
   origin below the camera, x along the camera's right axis projected onto
   the floor) is placed in the SynthDoor world frame with the known planar
   pose: x, y of the camera centre from ``cam_to_world``, heading of the
   floor frame's x axis mapped through ``cam_to_world`` and projected onto
   the horizontal. z is kept from the floor fit (not from the pose). The
   batch reports how well the fitted floor matches the known pose (``tilt_deg``
   between the fitted normal and the true up, ``height_error`` of the fitted
   camera height) — both ≈ 0 when depth and floor labels are exact.
5. *Fusion*: the visible observed cloud, deduplicated on the room-prior
   sampler's 0.10 m grid, is appended to every world (the registry's
   ``fuse_visible``, as for the ``room_prior`` source).

Default lift settings (:data:`LIFT`): every pixel (``pixel_stride=1``; the
SynthDoor render is ~1/4 of the paper's resolution per axis), the chain's
0.05 m voxel and Open3D outlier defaults.

Threads: the batch runs torch on one intra-op thread (:data:`TORCH_THREADS`; the previous
count is restored on return). SynthDoor images are ~0.1 Mpx, too small for torch's threads to
pay, and ``mdjax reproduce`` already runs one worker process per core: on the shared 2-core
machine torch's two threads made the elementwise passes ~20x slower (``isfinite`` on
f32[8 243 436]: 1.5 ms on one thread, 32-47 ms on two, measured under load), the chain's
``lift`` stage 1.3-1.9 s per task against 0.43 s on one thread. The worlds do not depend on it:
the chain's torch reductions run along a non-reduced axis split (one thread per output row), and
its products contract 3 or the floor fit's few thousand observation pixels
(tests/test_perception_source_equivalence.py checks the batch against the two-thread run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np
import torch

from mdjax.synthdoor.generator import voxel_dedup
from mdjax.synthdoor.prior import room_posterior
from mdjax.synthdoor.sampler import VISIBLE_VOXEL, seen_classes
from mdjax.validate import fail
from mdjax.vocab import DEFAULT_CLASSES
from perception.camera import Intrinsics
from perception.chain import LiftSettings, fit_scene_floor, lift_samples
from perception.render_backends import (
    NoisyRenderedDepth,
    NoisyRenderedSegmentation,
    RenderOutpainter,
    observed_view,
)

LIFT = LiftSettings(pixel_stride=1)
#: torch intra-op threads while a batch runs (module docstring, "Threads").
TORCH_THREADS = 1


@contextlib.contextmanager
def _torch_threads(n: int):
    """Runs the block with ``n`` torch intra-op threads and restores the previous count."""
    old = torch.get_num_threads()
    if old == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@dataclasses.dataclass(frozen=True)
class PerceptionBatch:
    """Worlds of one task and what produced them.

    Attributes:
      worlds: N arrays f32[M_i 4] in the SynthDoor world frame (visible cloud fused last).
      lifted: N arrays f32[L_i 4]: the lifted part alone (world frame).
      completions: the N outpainted samples (:class:`perception.render_backends.Completion`).
      planted_scale, planted_shift: f64[N] the depth backend's ``s``, ``t``.
      fit_scale, fit_shift, inlier_ratio: f32[N] the chain's alignment.
      tilt_deg: f64[F] angle between fitted floor normal(s) and the true up; height_error: f64[F] fitted − true camera height (m).
      seconds: wall-clock seconds per stage (``observe, outpaint, depth, segment, lift, fuse``).
    """

    worlds: list
    lifted: list
    completions: list
    planted_scale: np.ndarray
    planted_shift: np.ndarray
    fit_scale: np.ndarray
    fit_shift: np.ndarray
    inlier_ratio: np.ndarray
    tilt_deg: np.ndarray
    height_error: np.ndarray
    seconds: dict


def _check(rec, target, num_samples, floor, rng):
    if not isinstance(rng, np.random.Generator):
        fail("rng", "a numpy.random.Generator", type(rng).__name__)
    if not isinstance(rec, dict):
        fail("rec", "a context record (dict from load_benchmark)", type(rec).__name__)
    for key in ("camera", "crop", "shell", "side", "visible_points"):
        if key not in rec:
            fail(f"rec.{key}", f"a context record with {key!r}", "a record without it")
    vis = np.asarray(rec["visible_points"])
    if vis.ndim != 2 or vis.shape[1] != 4:
        fail("rec.visible_points", "f32[V 4]", vis.shape)
    if target is not None and target not in DEFAULT_CLASSES:
        fail("target", f"one of {DEFAULT_CLASSES} or None", repr(target))
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 1:
        fail("num_samples", "an int >= 1", repr(num_samples))
    if floor not in ("scene", "sample"):
        fail("floor", "'scene' or 'sample'", repr(floor))


def _observation(rec, observation, bench_dir):
    cam = rec["camera"]
    h, w = int(cam["height"]), int(cam["width"])
    obs = observed_view(rec, bench_dir) if observation is None else observation
    if len(obs) == 2:
        obs = (None, *obs)
    rgb, depth, label = obs
    depth, label = np.asarray(depth), np.asarray(label)
    if depth.shape != (h, w) or not np.issubdtype(depth.dtype, np.floating):
        fail("observation.depth", f"f32[{h} {w}] (the camera's image size)", f"{depth.dtype} {depth.shape}")
    if label.shape != (h, w) or not np.issubdtype(label.dtype, np.integer):
        fail("observation.label", f"int[{h} {w}]", f"{label.dtype} {label.shape}")
    if rgb is not None and np.asarray(rgb).shape != (h, w, 3):
        fail("observation.rgb", f"u8[{h} {w} 3]", np.asarray(rgb).shape)
    return rgb, depth.astype(np.float32), label


def to_world_frame(points: np.ndarray, rotation: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Floor-aligned chain output -> SynthDoor world frame with the known planar pose (module docstring, step 4).

    Args:
      points: f[P 3] floor-frame points (``world = R p + (0, 0, h)`` of :func:`perception.floor.floor_frame`).
      rotation: f[3 3] the chain's camera -> floor-frame rotation ``R`` (rows: the frame's axes in the camera frame).
      cam_to_world: f[4 4].

    Returns:
      f64[P 3].
    """
    c2w = np.asarray(cam_to_world, np.float64)
    ex = c2w[:3, :3] @ np.asarray(rotation, np.float64)[0]
    ex = np.array([ex[0], ex[1]]) / np.hypot(ex[0], ex[1])
    ey = np.array([-ex[1], ex[0]])
    p = np.asarray(points, np.float64)
    xy = p[:, :1] * ex + p[:, 1:2] * ey + c2w[:2, 3]
    return np.c_[xy, p[:, 2]]


def perception_batch(rec, target: str | None, num_samples: int, rng: np.random.Generator, *, observation=None,
                     bench_dir=None, outpainter: RenderOutpainter | None = None,
                     depth_model: NoisyRenderedDepth | None = None,
                     segmenter: NoisyRenderedSegmentation | None = None, settings: LiftSettings = LIFT,
                     floor: str = "scene", lift_crop: bool = False, conditioned: bool = True) -> PerceptionBatch:
    """Perception-backed worlds of one task with their diagnostics (module docstring).

    Args:
      rec: context record (:func:`.sampler.load_benchmark`).
      target: queried class (None: unconditioned).
      num_samples: N (>= 1).
      rng: numpy Generator; the batch is a deterministic function of its state.
      observation: ``(rgb, depth, label)`` or ``(depth, label)`` of the original image; default from
        ``bench_dir`` or re-rendered (:func:`perception.render_backends.observed_view`).
      bench_dir: benchmark directory holding ``rec["images"]``.
      outpainter, depth_model, segmenter: backends (defaults: the classes' defaults).
      settings: lifting-chain settings.
      floor: ``"scene"`` (fit once on the observation) or ``"sample"`` (per sample).
      lift_crop: also lift the crop's pixels (default: fuse the exact visible cloud instead).
      conditioned: target-conditioned completions.

    Raises:
      ValueError: a bad record, target, sample count, observation, backend setting, or a
        chain failure (alignment, floor) — naming the field.
    """
    _check(rec, target, num_samples, floor, rng)
    with _torch_threads(TORCH_THREADS):
        return _batch(rec, target, num_samples, rng, observation=observation, bench_dir=bench_dir,
                      outpainter=outpainter, depth_model=depth_model, segmenter=segmenter, settings=settings,
                      floor=floor, lift_crop=lift_crop, conditioned=conditioned)


def _batch(rec, target, num_samples, rng, *, observation, bench_dir, outpainter, depth_model, segmenter, settings,
           floor, lift_crop, conditioned):
    outpainter = outpainter or RenderOutpainter()
    depth_model = depth_model or NoisyRenderedDepth()
    segmenter = segmenter or NoisyRenderedSegmentation()
    clock = {}
    t0 = time.perf_counter()
    c2w = np.asarray(rec["camera"]["cam_to_world"], np.float64)
    rgb0, depth0, label0 = _observation(rec, observation, bench_dir)
    view = outpainter.view(rec)
    intr = view.intrinsics()
    seed = int(rng.integers(2**31))
    scene_floor = None
    if floor == "scene":
        K0 = np.asarray(rec["camera"]["K"], np.float64)
        obs_lab = segmenter.segment(label0, rng)
        scene_floor = fit_scene_floor(depth0, obs_lab, Intrinsics(K0[0, 0], K0[1, 1], K0[0, 2] - 0.5, K0[1, 2] - 0.5),
                                      settings=dataclasses.replace(settings, pixel_stride=max(4, settings.pixel_stride)),
                                      seed=seed)
    post = room_posterior(seen_classes(rec["visible_points"]))
    clock["observe"] = time.perf_counter() - t0

    comps, preds, labs, ss, ts = [], [], [], [], []
    mask = view.crop_mask()
    for _ in range(int(num_samples)):
        t = time.perf_counter()
        c = outpainter.outpaint(rec, target, rng, observation=(rgb0, depth0, label0), posterior=post,
                                conditioned=conditioned, view=view)
        t1 = time.perf_counter()
        pred, s, sh = depth_model.predict(c.depth, rng)
        t2 = time.perf_counter()
        lab = segmenter.segment(c.label, rng)
        if not lift_crop:
            lab = np.where(mask, -1, lab)
        t3 = time.perf_counter()
        clock["outpaint"] = clock.get("outpaint", 0.0) + t1 - t
        clock["depth"] = clock.get("depth", 0.0) + t2 - t1
        clock["segment"] = clock.get("segment", 0.0) + t3 - t2
        comps.append(c)
        preds.append(pred)
        labs.append(lab)
        ss.append(s)
        ts.append(sh)
    t = time.perf_counter()
    ref = view.embed(depth0)
    res = lift_samples(np.stack(preds), np.stack(labs), intr, reference=ref, reference_mask=mask, floor=scene_floor,
                       settings=settings, seed=seed)
    clock["lift"] = time.perf_counter() - t
    t = time.perf_counter()
    visible = voxel_dedup(rec["visible_points"], VISIBLE_VOXEL)
    pts, counts, rot = res.points.numpy(), res.counts.numpy(), res.rotation.numpy()
    lifted, worlds = [], []
    for b in range(int(num_samples)):
        p = pts[b, :counts[b]]
        w = np.c_[to_world_frame(p[:, :3], rot[b], c2w), p[:, 3]].astype(np.float32)
        lifted.append(w)
        worlds.append(np.concatenate([w, visible]))
    up = c2w[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # true up in the camera frame
    normal = res.floor.normal.numpy().astype(np.float64)
    tilt = np.degrees(np.arccos(np.clip(normal @ up, -1.0, 1.0)))
    herr = res.floor.height.numpy().astype(np.float64) - c2w[2, 3]
    clock["fuse"] = time.perf_counter() - t
    return PerceptionBatch(worlds, lifted, comps, np.array(ss), np.array(ts), res.fit.scale.numpy(),
                           res.fit.shift.numpy(), res.fit.inlier_ratio.numpy(), tilt, herr, clock)


def perception_worlds(rec, target: str, num_samples: int, rng: np.random.Generator, **kw) -> list[np.ndarray]:
    """``num_samples`` perception-backed worlds (each f32[M_i 4], the visible cloud fused) for one task.

    The visible cloud is fused last, as the registry does for every ``fuse_visible`` source; keyword
    arguments go to :func:`perception_batch`.
    """
    return perception_batch(rec, target, num_samples, rng, **kw).worlds


__all__ = ["LIFT", "TORCH_THREADS", "PerceptionBatch", "perception_batch", "perception_worlds", "to_world_frame"]
