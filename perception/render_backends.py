"""Render-backed perception backends for SynthDoor.

Stand-ins for the three model stages (outpaint, depth, segment) that are
driven by rendering, so that the real geometry stages of
:mod:`perception.chain` (affine alignment, back-projection, floor frame,
trim, voxel, outlier removal, pack) run on images whose truth is known.

* :class:`RenderOutpainter` — *outpainting* = ray-casting a completion drawn
  by the SynthDoor room-prior sampler (:func:`mdjax.synthdoor.sampler.room_prior_sample`)
  through the doorway crop's camera widened like an outpaint. The paper
  expands the crop by 500 px on the left and the right at a 768 px working
  resolution (appendix "Outpainting model"; no vertical expansion). SynthDoor
  renders at 320 × 256, so the expansion is scaled proportionally: the crop's
  longer side stands for the 768 px working resolution, and each side grows by
  ``round(pad · max(crop_w, crop_h) / working)`` native pixels (a 80 × 190 px
  crop grows by 124 px per side). The widened camera shares the optical centre,
  orientation and focal length of the observation (only the principal point
  moves), so every sample keeps the optical viewpoint (the chain's
  assumption). The crop pixels are the observation itself (an outpainter
  keeps its input); outside the crop the completion is rendered with the
  door wall (``y ∈ [−t, 0]``) and the ceiling removed — the outpainter
  imagines the room beyond the doorway, not the corridor side of its wall —
  and pixels that hit nothing (corridor floor, above the walls) have no
  depth and no label. Target-conditioned outpainting paints the queried
  object into the image; the render-backed analogue redraws the completion
  (up to ``target_tries`` times) until at least ``min_target_pixels`` pixels
  outside the crop show the target's class.
* :class:`NoisyRenderedDepth` — *monocular depth* = the rendered z-depth with
  a known per-sample affine bias and per-pixel noise:
  ``pred = (d · (1 + noise · ε) − t) / s``, ``ε ~ N(0, 1)`` per pixel, ``s``
  log-uniform in ``scale_range``, ``t`` uniform in ``shift_range`` (m), so
  that ``d ≈ s · pred + t`` — the model the chain's RANSAC alignment fits —
  holds up to the noise. Pixels without depth stay 0 (missing); predictions
  ``<= 0`` become missing.
* :class:`NoisyRenderedSegmentation` — *segmentation* = the rendered labels
  through a per-pixel confusion model: each labelled pixel of class ``l``
  independently takes class ``k`` with probability ``C[l, k]`` (``C``
  row-stochastic; default :func:`confusion_matrix`: keep with ``1 − rate``,
  else a uniformly drawn *other* label of the 12-label vocabulary, floor and
  "other" included); unlabelled pixels (−1) stay −1. Then the SegFormer
  backend's post-processing rule (:func:`perception.ade20k.labels_from_group_probs`):
  a class covering less than ``min_area`` of the labelled pixels becomes
  "other".

Each class follows the runner's backend protocol (:class:`perception.runner.Backend`:
``name``, ``config()``, ``load()``, ``release()``, ``run(query, inputs)``), with
array-level methods (:meth:`RenderOutpainter.outpaint`,
:meth:`NoisyRenderedDepth.predict`, :meth:`NoisyRenderedSegmentation.segment`)
that :mod:`perception.synthdoor_sampler` calls directly. In the runner
a query's ``extra`` carries ``bench`` (benchmark directory) and ``context``
(its id); sample ``k`` draws from ``numpy.random.default_rng(seed_k)`` with the
query's seeds (41 + 4k).

Pixel conventions: :mod:`mdjax.synthdoor.render` puts pixel centres at
integer + 0.5 (``K[0, 2] = W/2``); :mod:`perception.camera` at integers, so
:meth:`OutpaintView.intrinsics` subtracts 0.5 from the principal point.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numba
import numpy as np

from mdjax.validate import fail
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB
from perception.camera import Intrinsics

PAPER_PAD = 500        # px added on the left and on the right (paper appendix, Stage 1)
PAPER_WORKING = 768    # px working resolution of the outpainting model


# -- the widened camera ----------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class OutpaintView:
    """The camera of an outpainted image.

    Attributes:
      K: f64[3 3] intrinsics in the render convention (pixel centres at +0.5).
      cam_to_world: f64[4 4] OpenCV camera-to-world (the observation's).
      width, height: image size (pixels).
      crop: ``(u0, v0, u1, v1)`` the observed crop in the *original* image.
      pad: pixels added on the left and on the right.
    """

    K: np.ndarray
    cam_to_world: np.ndarray
    width: int
    height: int
    crop: tuple
    pad: int

    def intrinsics(self) -> Intrinsics:
        """:class:`perception.camera.Intrinsics` (pixel centres at integers)."""
        return Intrinsics(self.K[0, 0], self.K[1, 1], self.K[0, 2] - 0.5, self.K[1, 2] - 0.5)

    def crop_mask(self) -> np.ndarray:
        """bool[H W]: the pixels that are the observed crop."""
        m = np.zeros((self.height, self.width), bool)
        m[:, self.pad:self.width - self.pad] = True
        return m

    def embed(self, image: np.ndarray, fill=0) -> np.ndarray:
        """Places the crop of an original-image array ``[H0 W0 ...]`` into the widened frame (``fill`` elsewhere)."""
        u0, v0, u1, v1 = self.crop
        out = np.full((self.height, self.width) + image.shape[2:], fill, image.dtype)
        out[:, self.pad:self.width - self.pad] = image[v0:v1, u0:u1]
        return out


def outpaint_view(K, cam_to_world, crop, *, pad: int = PAPER_PAD, working: int = PAPER_WORKING) -> OutpaintView:
    """The crop's camera widened by ``pad`` working-resolution pixels on the left and the right (module docstring).

    Args:
      K: f[3 3] original intrinsics (render convention).
      cam_to_world: f[4 4].
      crop: ``(u0, v0, u1, v1)`` doorway crop (u1, v1 exclusive).
      pad: expansion per side at the working resolution (paper: 500).
      working: working resolution the crop's longer side is brought to (paper: 768).
    """
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        fail("camera.K", "a finite 3x3 matrix with positive focal lengths", K.tolist() if K.size == 9 else K.shape)
    c2w = np.asarray(cam_to_world, np.float64)
    if c2w.shape != (4, 4) or not np.isfinite(c2w).all():
        fail("camera.cam_to_world", "a finite 4x4 matrix", c2w.shape)
    u0, v0, u1, v1 = (int(v) for v in crop)
    if not (u1 > u0 and v1 > v0):
        fail("crop", "(u0, v0, u1, v1) with u1 > u0 and v1 > v0", list(crop))
    if not (int(pad) == pad and pad >= 0 and int(working) == working and working >= 1):
        fail("pad/working", "an int pad >= 0 and an int working resolution >= 1", (pad, working))
    p = round(pad * max(u1 - u0, v1 - v0) / working)
    Kw = K.copy()
    Kw[0, 2] = K[0, 2] - (u0 - p)
    Kw[1, 2] = K[1, 2] - v0
    return OutpaintView(Kw, c2w, (u1 - u0) + 2 * p, v1 - v0, (u0, v0, u1, v1), p)


# -- the completion ----------------------------------------------------------------
def completion_boxes(shell, instances, west: float) -> tuple[np.ndarray, np.ndarray]:
    """World boxes of a room-prior completion as the outpainter renders it.

    Floor and the west, east and north walls of the sample's shell (no
    ceiling, no door wall) and every instance part, shifted from the sample's
    room frame to the world frame by ``west`` along x.

    Returns:
      ``(boxes f64[B 6], labels i64[B])``.
    """
    from mdjax.synthdoor import layout as L

    sb = [(b, lab) for b, lab, role in L.shell_boxes(shell, corridor=False)
          if role == "room" and b[2] < shell.height - 1e-9 and b[4] > 1e-9]  # drop ceiling and door wall (y <= 0)
    parts = [(p, inst.label) for inst in instances for p in inst.parts]
    boxes = np.array([b for b, _ in sb] + [p for p, _ in parts], np.float64).reshape(-1, 6)
    labels = np.array([lab for _, lab in sb] + [lab for _, lab in parts], np.int64)
    boxes[:, [0, 3]] += west
    return boxes, labels


@dataclasses.dataclass(frozen=True)
class Completion:
    """One outpainted sample.

    Attributes:
      rgb: u8[H W 3]; depth: f32[H W] z-depth (m, 0 = none); label: i8[H W] (−1 = none) —
        the observation inside the crop, the rendered completion outside.
      boxes: f64[B 6] world boxes of the rendered completion; box_labels: i64[B].
      instances: the completion's instances (world frame).
      tries: completions drawn until the target was in view.
      target_pixels: pixels of the target's class outside the crop (0 when unconditioned).
    """

    rgb: np.ndarray
    depth: np.ndarray
    label: np.ndarray
    boxes: np.ndarray
    box_labels: np.ndarray
    instances: list
    tries: int
    target_pixels: int


@dataclasses.dataclass
class RenderOutpainter:
    """Runner backend ``outpaint`` that renders room-prior completions (module docstring).

    Attributes:
      pad, working: expansion per side and working resolution (paper: 500, 768).
      target_tries: completions drawn at most until the target is in view (>= 1).
      min_target_pixels: target pixels outside the crop that count as "in view".
      engine: ray caster (:func:`mdjax.synthdoor.render.cast`).
    """

    pad: int = PAPER_PAD
    working: int = PAPER_WORKING
    target_tries: int = 4
    min_target_pixels: int = 20
    engine: str = "auto"
    name: str = "outpaint"

    def __post_init__(self):
        if int(self.target_tries) != self.target_tries or self.target_tries < 1:
            fail("target_tries", "an int >= 1", self.target_tries)
        if int(self.min_target_pixels) != self.min_target_pixels or self.min_target_pixels < 0:
            fail("min_target_pixels", "an int >= 0", self.min_target_pixels)

    def config(self) -> dict:
        return {"kind": "render", "pad": self.pad, "working": self.working, "target_tries": self.target_tries,
                "min_target_pixels": self.min_target_pixels}

    def load(self) -> None:
        pass

    def release(self) -> None:
        pass

    def view(self, rec) -> OutpaintView:
        """The widened camera of a context record (``camera.K``, ``camera.cam_to_world``, ``crop``)."""
        cam = _field(rec, "camera")
        return outpaint_view(_field(cam, "K", "camera.K"), _field(cam, "cam_to_world", "camera.cam_to_world"),
                             _field(rec, "crop"), pad=self.pad, working=self.working)

    def outpaint(self, rec, target: str | None, rng: np.random.Generator, *, observation, posterior=None,
                 conditioned: bool = True, view: OutpaintView | None = None) -> Completion:
        """One outpainted sample of a context.

        Args:
          rec: context record (:func:`mdjax.synthdoor.sampler.load_benchmark`).
          target: queried class (None or ``conditioned=False``: unconditioned).
          rng: numpy Generator (the completion, the RGB texture noise).
          observation: ``(rgb u8[H0 W0 3] or None, depth f32[H0 W0], label i[H0 W0])`` of the original image.
          posterior: room posterior (default: from the visible classes).
          view: the widened camera (default :meth:`view`).
        """
        from mdjax.synthdoor import render as R
        from mdjax.synthdoor.sampler import room_prior_sample

        view = view or self.view(rec)
        rgb0, depth0, label0 = observation
        mask = view.crop_mask()
        want = DEFAULT_VOCAB.label_of(target) if (conditioned and target is not None) else None
        # The crop's pixels are replaced by the observation below (rgb too when it is given): only
        # the pixels outside it are cast (render draws the same noise either way).
        pixels = None if rgb0 is None else ~mask
        for k in range(int(self.target_tries)):
            _, instances, west, shell = room_prior_sample(rec, target, rng, posterior=posterior,
                                                          conditioned=conditioned)
            boxes, labels = completion_boxes(shell, instances, west)
            rgb, depth, lab, _ = R.render(boxes, labels, view.K, view.cam_to_world, view.width, view.height,
                                          rng=rng, engine=self.engine, pixels=pixels)
            npx = int(((lab == want) & ~mask).sum()) if want is not None else 0
            if want is None or npx >= self.min_target_pixels:
                break
        depth[mask] = view.embed(np.asarray(depth0, np.float32))[mask]
        lab[mask] = view.embed(np.asarray(label0).astype(np.int8))[mask]
        if rgb0 is not None:
            rgb[mask] = view.embed(np.asarray(rgb0, np.uint8))[mask]
        world_inst = [dataclasses.replace(i, parts=i.parts + [west, 0, 0, west, 0, 0]) for i in instances]
        return Completion(rgb, depth, lab, boxes, labels, world_inst, k + 1, npx)

    def run(self, query, inputs: dict) -> dict:
        """Runner stage: ``extra.bench``, ``extra.context`` -> ``images`` u8[N H W 3], ``render_depth``
        f32[N H W], ``render_label`` i8[N H W], ``reference`` f32[H W] (observed crop depth, 0 elsewhere)."""
        rec, obs = _context_from_query(query)
        view = self.view(rec)
        outs = [self.outpaint(rec, query.object, np.random.default_rng(s), observation=obs, view=view)
                for s in query.seeds()]
        return {"images": np.stack([o.rgb for o in outs]), "render_depth": np.stack([o.depth for o in outs]),
                "render_label": np.stack([o.label for o in outs]),
                "reference": view.embed(np.asarray(obs[1], np.float32)), "tries": np.array([o.tries for o in outs])}


# -- depth ------------------------------------------------------------------------------
@dataclasses.dataclass
class NoisyRenderedDepth:
    """Runner backend ``depth``: rendered depth with a planted affine bias and noise (module docstring).

    Attributes:
      scale_range: ``(lo, hi)`` of the planted ``s`` (log-uniform, 0 < lo <= hi).
      shift_range: ``(lo, hi)`` of the planted ``t`` in metres (uniform).
      noise: relative per-pixel standard deviation (>= 0).
    """

    scale_range: tuple = (0.7, 1.4)
    shift_range: tuple = (-0.3, 0.3)
    noise: float = 0.01
    name: str = "depth"

    def __post_init__(self):
        lo, hi = _pair(self.scale_range, "scale_range")
        if not 0 < lo <= hi:
            fail("scale_range", "(lo, hi) with 0 < lo <= hi", self.scale_range)
        lo, hi = _pair(self.shift_range, "shift_range")
        if not lo <= hi:
            fail("shift_range", "(lo, hi) metres with lo <= hi", self.shift_range)
        if not (np.isfinite(self.noise) and self.noise >= 0):
            fail("noise", "a relative standard deviation >= 0", self.noise)

    def config(self) -> dict:
        return {"kind": "render", "scale_range": list(self.scale_range), "shift_range": list(self.shift_range),
                "noise": self.noise}

    def load(self) -> None:
        pass

    def release(self) -> None:
        pass

    def predict(self, depth, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
        """``depth`` f[H W] metres (0 = missing) -> ``(pred f32[H W], s, t)`` with ``depth ≈ s·pred + t``."""
        d = np.asarray(depth)
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
            fail("depth", "a float depth map [H W] in metres", f"{d.dtype} {d.shape}")
        d = d.astype(np.float64)
        s = float(np.exp(rng.uniform(np.log(self.scale_range[0]), np.log(self.scale_range[1]))))
        t = float(rng.uniform(*self.shift_range))
        eps = rng.standard_normal(d.shape)
        ok = np.isfinite(d) & (d > 0)
        pred = np.where(ok, (d * (1.0 + self.noise * eps) - t) / s, 0.0)
        return np.where(pred > 0, pred, 0.0).astype(np.float32), s, t

    def run(self, query, inputs: dict) -> dict:
        """Runner stage: ``outpaint.render_depth`` f32[N H W] -> ``depth`` f32[N H W], planted ``scale``/``shift`` f[N]."""
        if "outpaint.render_depth" not in inputs:
            fail(f"query[{query.id}] depth inputs", "an outpaint stage output 'render_depth'", sorted(inputs))
        out = [self.predict(d, np.random.default_rng([s, 1])) for d, s in zip(inputs["outpaint.render_depth"],
                                                                               query.seeds())]
        return {"depth": np.stack([o[0] for o in out]), "planted_scale": np.array([o[1] for o in out]),
                "planted_shift": np.array([o[2] for o in out])}


# -- segmentation -----------------------------------------------------------------------------
def confusion_matrix(rate: float, num_labels: int = DEFAULT_VOCAB.num_labels) -> np.ndarray:
    """f64[L L] symmetric confusion: keep with ``1 − rate``, else uniform over the other ``L − 1`` labels."""
    if not 0 <= rate < 1:
        fail("rate", "a confusion rate in [0, 1)", rate)
    c = np.full((num_labels, num_labels), rate / (num_labels - 1))
    np.fill_diagonal(c, 1.0 - rate)
    return c


def confuse(labels, confusion: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Draws ``new[p] ~ confusion[labels[p]]`` per labelled pixel (−1 stays −1).

    Args:
      labels: i[H W] (or any shape) labels in ``{-1} ∪ [0, L)``.
      confusion: f[L L] row-stochastic.

    Returns:
      i64 labels of the same shape.
    """
    lab = np.asarray(labels)
    if not np.issubdtype(lab.dtype, np.integer):
        fail("labels", "an integer label map", lab.dtype)
    L = confusion.shape[0]
    if lab.size and (lab.min() < -1 or lab.max() >= L):
        fail("labels", f"labels in {{-1}} ∪ [0, {L - 1}]", (int(lab.min()), int(lab.max())))
    flat = lab.reshape(-1).astype(np.int64)
    cum = np.cumsum(confusion, 1)
    cum[:, -1] = 1.0
    u = rng.uniform(size=int(np.count_nonzero(flat >= 0)))
    out = np.empty_like(flat)
    _draw_labels(flat, np.ascontiguousarray(cum), u, out)
    return out.reshape(lab.shape)


@numba.njit(cache=True, nogil=True)
def _draw_labels(flat, cum, u, out):
    """``out[p] = #{k : u_j >= cum[flat[p], k]}`` for the ``j``-th labelled pixel ``p`` (``flat[p] >= 0``, in
    order), ``out[p] = flat[p]`` for the others: ``(u[:, None] >= cum[flat[ok]]).sum(1)`` in one pass
    without the ``[n L]`` comparison matrix (integer counts: the same values)."""
    j = 0
    for p in range(flat.shape[0]):
        lab = flat[p]
        if lab < 0:
            out[p] = lab
            continue
        c = 0
        for k in range(cum.shape[1]):
            c += u[j] >= cum[lab, k]
        out[p] = c
        j += 1


@dataclasses.dataclass
class NoisyRenderedSegmentation:
    """Runner backend ``segment``: rendered labels through a confusion model (module docstring).

    Attributes:
      rate: confusion rate of the default symmetric matrix (ignored when ``confusion`` is given).
      confusion: optional f[L L] row-stochastic matrix (rows: true label, columns: predicted).
      min_area: a class under this fraction of the labelled pixels becomes "other" (SegFormer's 0.005); 0 disables.
    """

    rate: float = 0.02
    confusion: np.ndarray | None = None
    min_area: float = 0.005
    name: str = "segment"

    def __post_init__(self):
        if self.confusion is None:
            self.confusion = confusion_matrix(self.rate)
        c = np.asarray(self.confusion, np.float64)
        L = DEFAULT_VOCAB.num_labels
        if c.shape != (L, L) or (c < 0).any() or not np.allclose(c.sum(1), 1.0, atol=1e-6):
            fail("confusion", f"a row-stochastic {L}x{L} matrix", c.shape if c.shape != (L, L) else c.sum(1).tolist())
        self.confusion = c
        if not 0 <= self.min_area < 1:
            fail("min_area", "a fraction in [0, 1)", self.min_area)

    def config(self) -> dict:
        return {"kind": "render", "confusion": np.round(self.confusion, 9).tolist(), "min_area": self.min_area}

    def load(self) -> None:
        pass

    def release(self) -> None:
        pass

    def segment(self, labels, rng: np.random.Generator) -> np.ndarray:
        """``labels`` i[H W] rendered -> i64[H W] predicted (confusion, then the area rule)."""
        out = confuse(labels, self.confusion, rng)
        if self.min_area > 0:
            ok = out >= 0
            n = max(int(ok.sum()), 1)
            counts = np.bincount(out[ok], minlength=self.confusion.shape[0])
            small = counts < self.min_area * n
            small[DEFAULT_VOCAB.other] = False
            out = np.where(ok & small[np.maximum(out, 0)], DEFAULT_VOCAB.other, out)
        return out

    def run(self, query, inputs: dict) -> dict:
        """Runner stage: ``outpaint.render_label`` i[N H W] -> ``labels`` i64[N H W]."""
        if "outpaint.render_label" not in inputs:
            fail(f"query[{query.id}] segment inputs", "an outpaint stage output 'render_label'", sorted(inputs))
        return {"labels": np.stack([self.segment(lab, np.random.default_rng([s, 2]))
                                    for lab, s in zip(inputs["outpaint.render_label"], query.seeds())])}


# -- helpers ----------------------------------------------------------------------------------
def _field(d, key, name=None):
    if not isinstance(d, dict) or key not in d:
        fail(f"rec.{name or key}", f"a context record with {name or key!r}", "a record without it")
    return d[key]


def _pair(v, name):
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        fail(name, "a pair (lo, hi)", v)
    return lo, hi


def observed_view(rec, bench_dir=None):
    """``(rgb u8[H W 3] or None, depth f32[H W], label i8[H W])`` of a context's observation.

    From ``bench_dir / rec["images"]`` when ``bench_dir`` is given; otherwise
    re-rendered from the record's scene (shell with corridor and instances,
    the generator's camera) — ray casting is deterministic, so depth and
    labels equal the stored image's (RGB is not re-rendered: None).
    """
    if bench_dir is not None:
        path = Path(bench_dir) / _field(rec, "images")
        if not path.is_file():
            fail("bench_dir", f"a benchmark directory holding {rec['images']}", f"no file {path}")
        with np.load(path) as z:
            return z["rgb"], z["depth"].astype(np.float32), z["label"]
    from mdjax.synthdoor import layout as L
    from mdjax.synthdoor import render as R
    from mdjax.synthdoor.sampler import shell_of

    shell = shell_of(rec)
    sb = L.shell_boxes(shell)
    boxes = [b for b, _, _ in sb] + [p for i in _field(rec, "instances") for p in i["parts"]]
    labels = [lab for _, lab, _ in sb] + [int(i["label"]) for i in rec["instances"] for _ in i["parts"]]
    cam = _field(rec, "camera")
    _, depth, label, _ = R.render(np.array(boxes), np.array(labels), np.asarray(cam["K"]),
                                  np.asarray(cam["cam_to_world"]), int(cam["width"]), int(cam["height"]),
                                  rng=np.random.default_rng(0))
    return None, depth, label


def _context_from_query(query):
    bench = query.extra.get("bench")
    cid = query.extra.get("context")
    if bench is None or cid is None:
        fail(f"query[{query.id}].extra", "'bench' (a SynthDoor directory) and 'context' (its id)",
             sorted(query.extra))
    path = Path(bench) / "contexts.jsonl"
    if not path.is_file():
        fail(f"query[{query.id}].extra.bench", "a SynthDoor directory with contexts.jsonl", str(bench))
    for line in path.read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            if rec["context"] == cid:
                rec["visible_points"] = np.load(Path(bench) / rec["visible"]).astype(np.float32)
                return rec, observed_view(rec, bench)
    fail(f"query[{query.id}].extra.context", f"a context id of {path}", cid)


def synthdoor_query(rec, target: str, num_samples: int, *, bench_dir, query_id: str | None = None,
                    outpainter: RenderOutpainter | None = None):
    """A :class:`perception.runner.Query` for the render-backed stages and the runner's ``LiftStage``
    (``extra``: ``bench``, ``context``, ``intrinsics`` of the widened camera)."""
    from perception.runner import Query

    if target not in DEFAULT_CLASSES:
        fail("target", f"one of {DEFAULT_CLASSES}", repr(target))
    intr = (outpainter or RenderOutpainter()).view(rec).intrinsics()
    return Query(id=query_id or f"{rec['context']}_{target}", object=target, room=rec.get("room", ""),
                 num_samples=int(num_samples),
                 extra={"bench": str(bench_dir), "context": rec["context"],
                        "intrinsics": [intr.fx, intr.fy, intr.cx, intr.cy]})


__all__ = [
    "PAPER_PAD",
    "PAPER_WORKING",
    "Completion",
    "NoisyRenderedDepth",
    "NoisyRenderedSegmentation",
    "OutpaintView",
    "RenderOutpainter",
    "completion_boxes",
    "confuse",
    "confusion_matrix",
    "observed_view",
    "outpaint_view",
    "synthdoor_query",
]
