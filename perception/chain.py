"""The lifting chain: predicted depth + labels -> packed, floor-aligned worlds.

Per batch of samples that share one camera (an outpainted image and its
crop keep the optical viewpoint):

1. align each predicted depth to the reference (observed) depth on their
   shared pixels (:func:`perception.align.ransac_affine`), if a reference is given;
2. back-project with the known intrinsics along the pixel rays, every
   ``pixel_stride``-th pixel (:func:`perception.lift.backproject`);
3. floor frame: a given scene floor (fitted once on the observation, the
   paper's convention) or one fitted per sample on floor-labelled points
   (:func:`perception.floor.fit_floor`); rotate to z-up, floor at z = 0;
4. trim the 0.20 m floor band (:func:`perception.filter.trim_near_floor`);
5. voxel downsampling per label (:func:`perception.filter.voxel_downsample`);
6. Open3D's statistical outlier removal per sample (its kept set; neighbours found
   on a grid by default, :mod:`perception.outliers`);
7. pack to ``f32[B M 4]`` (:func:`perception.pack.pack`).

Every stage works on the ``pixel_stride`` grid (rows and columns
``0, s, 2s, ...``), alignment included (its least-squares refit then uses
1/s² of the shared pixels, still tens of thousands). ``pixel_stride`` and
``voxel_size`` trade detail for speed: stride 4 at 768 px with a 70°
camera spaces samples 2.2 cm apart at 3 m and 4.4 cm at 6 m, under the
default 0.05 m voxel (the occupancy voxel of SPEC §4), so the voxelised
cloud is nearly the same as from every pixel within ~6 m (grazing floor far
away gets sparser).

Speed (experiments/bench_perception.py): the floor RANSAC runs on the
compacted floor candidates and the trim is applied on the pixel grid before
the one gather into a ragged cloud — same results as the stage functions
run one after another (tests/test_perception_speed_equivalence.py; on the
benchmark batch the packed worlds are bit-identical to the earlier
implementation). The RANSAC scores (alignment and floor), the floor refits'
elementwise passes, the trim-and-gather, the voxel grouping and the packing
are compiled numba passes that compute the same float operations in the
same order as the torch code they replaced (tests/test_perception_*_equivalence.py
compare them bit for bit on real frames). The outlier removal is most of the
remaining time; it and the voxel grouping run on numba's threads (the rest on one).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time

import torch

from mdjax.validate import fail
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from perception import _checks
from perception.align import AffineFit, _apply_checked, _check_ransac, _ransac_checked
from perception.camera import Intrinsics
from perception.filter import remove_statistical_outliers, trimmed_grid_cloud, voxel_downsample
from perception.floor import FloorPlane, fit_floor, floor_frame, to_world
from perception.lift import backproject, pixel_rays
from perception.outliers import BACKENDS as OUTLIER_BACKENDS
from perception.pack import pack


@dataclasses.dataclass(frozen=True)
class LiftSettings:
    """Hyperparameters of the lifting chain (array-free, hashable).

    Attributes:
      pixel_stride: back-project every n-th row and column.
      depth_is_ray: depth is distance along the ray, not along z.
      align_threshold: RANSAC inlier residual of the depth alignment (m).
      align_hypotheses, align_samples: RANSAC hypotheses / scoring pixels.
      floor_threshold: floor RANSAC inlier distance (m).
      floor_max_rmse: largest accepted floor inlier RMSE (m).
      floor_hypotheses, floor_samples, floor_min_inliers: floor RANSAC sizes.
      floor_min_inlier_ratio: smallest accepted floor inlier fraction.
      trim_height: floor band trimmed (m).
      voxel_size: voxel edge (m); 0 disables downsampling.
      outlier_neighbors, outlier_std_ratio: statistical outlier removal; 0 neighbours disables it.
      outlier_backend: how its neighbours are found: ``"grid"`` (numba grid k-NN) or
        ``"open3d"`` (Open3D's KD-tree); both keep the same points (perception.outliers).
      num_points: packed M; None = the largest sample.
    """

    pixel_stride: int = 4
    depth_is_ray: bool = False
    align_threshold: float = 0.15
    align_hypotheses: int = 256
    align_samples: int = 1024
    floor_threshold: float = 0.015
    floor_max_rmse: float = 0.01
    floor_hypotheses: int = 256
    floor_samples: int = 2048
    floor_min_inliers: int = 50
    floor_min_inlier_ratio: float = 0.5
    trim_height: float = 0.20
    voxel_size: float = 0.05
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    outlier_backend: str = "grid"
    num_points: int | None = None

    def __post_init__(self):
        if self.outlier_backend not in OUTLIER_BACKENDS:
            fail("outlier_backend", f"one of {OUTLIER_BACKENDS}", self.outlier_backend)

    def digest(self) -> str:
        """A short stable hash of the settings (for refusing mixed shards)."""
        return hashlib.sha256(json.dumps(dataclasses.asdict(self), sort_keys=True).encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class LiftResult:
    """Output of :func:`lift_samples`.

    Attributes:
      points: f32[B M 4] packed worlds (x, y, z, label), pad label ``vocab.pad``.
      counts: i64[B] valid rows per world.
      fit: the per-sample depth alignment, or None without a reference.
      floor: the floor planes used (B entries, or 1 for a scene floor).
      rotation: f32[B 3 3] camera -> world rotation; translation f32[B 3].
    """

    points: torch.Tensor
    counts: torch.Tensor
    fit: AffineFit | None
    floor: FloorPlane
    rotation: torch.Tensor
    translation: torch.Tensor


def fit_scene_floor(depth, labels, intr: Intrinsics, *, settings: LiftSettings = LiftSettings(),
                    vocab: Vocabulary = DEFAULT_VOCAB, seed: int = 0) -> FloorPlane:
    """Fits the floor once on the observation (depth ``[H W]`` metres, labels ``[H W]`` vocabulary ids)."""
    d, _ = _checks.as_depth(depth)
    lab = _checks.as_labels(labels, shape=tuple(d.shape), num_labels=vocab.num_labels)
    xyz, valid = backproject(d, intr, stride=settings.pixel_stride, depth_is_ray=settings.depth_is_ray)
    s = settings.pixel_stride
    return _fit(xyz, valid, lab[:, ::s, ::s], settings, vocab, seed)


def _fit(xyz, valid, lab, settings, vocab, seed):
    b = xyz.shape[0]
    m = (valid & (lab == vocab.floor)).reshape(b, -1)
    if bool((m.sum(1) == 0).any()):
        i = int(torch.nonzero(m.sum(1) == 0)[0])
        fail(f"labels[{i}]", f"floor pixels (label {vocab.floor}) with valid depth to fit the floor",
             "an empty floor segmentation")
    return fit_floor(xyz.reshape(b, -1, 3), m, threshold=settings.floor_threshold, max_rmse=settings.floor_max_rmse,
                     num_hypotheses=settings.floor_hypotheses, num_samples=settings.floor_samples,
                     min_inliers=settings.floor_min_inliers, min_inlier_ratio=settings.floor_min_inlier_ratio,
                     seed=seed)


def lift_samples(depth, labels, intr: Intrinsics, *, reference=None, reference_mask=None,
                 floor: FloorPlane | None = None, settings: LiftSettings = LiftSettings(),
                 vocab: Vocabulary = DEFAULT_VOCAB, seed: int = 0, timings: dict | None = None,
                 cpu_timings: dict | None = None) -> LiftResult:
    """Runs the lifting chain (module docstring) on a batch of samples.

    Args:
      depth: f[B H W] predicted depth in metres (NaN/inf/<=0 missing).
      labels: i[B H W] per-pixel vocabulary labels (-1: unlabelled, dropped).
      intr: intrinsics of the depth images.
      reference: optional f[H W] or f[B H W] observed depth (0/NaN outside the shared region).
      reference_mask: optional bool mask of the shared region.
      floor: a scene floor (1 entry, from :func:`fit_scene_floor`) applied to every
        sample; None fits one per sample on its floor pixels.
      settings: hyperparameters.
      vocab: label vocabulary.
      seed: RNG seed of the RANSAC stages.
      timings: if a dict, wall-clock seconds per stage are added to it
        (keys ``check, align, backproject, floor, transform, trim, voxel, outliers, pack``).
      cpu_timings: if a dict, process CPU seconds per stage (same keys) are added to it.

    Returns:
      A :class:`LiftResult`.

    Raises:
      ValueError: bad inputs (shapes, dtypes, intrinsics, all-invalid depth),
        failed alignment, no floor pixels, a floor that cannot be fitted.
    """
    clock = _Clock(timings, cpu_timings)
    s = settings.pixel_stride
    if int(s) != s or s < 1:
        fail("settings.pixel_stride", "a positive integer", s)
    raw = _checks.as_tensor(depth, field="depth")
    if raw.ndim not in (2, 3):
        fail("depth", "shape [B H W] or [H W]", f"shape {tuple(raw.shape)}")
    raw = raw if raw.ndim == 3 else raw[None]
    full = tuple(raw.shape)
    lab, lowest, _ = _checks.as_labels(labels, shape=full, num_labels=vocab.num_labels, return_range=True)
    d, vd = _checks.as_depth(raw[:, ::s, ::s])  # validity is checked on the pixels that are lifted
    # a sample without labelled pixels needs a -1 somewhere: no per-sample pass when none is
    top = lab.reshape(full[0], -1).amax(1) if lowest < 0 else torch.zeros(1, dtype=torch.int64)
    if bool((top < 0).any()):
        i = int(torch.nonzero(top < 0)[0])
        fail(f"labels[{i}]", "a segmentation with at least one labelled pixel", "an empty segmentation (all -1)")
    clock.lap("check")
    # Everything below works on the strided pixel grid (alignment included).
    lab = lab[:, ::s, ::s].to(torch.int64)
    fit = None
    if reference is not None:
        ref = _checks.as_tensor(reference, field="reference")
        ref = ref if ref.ndim != 2 else ref[None]
        if ref.ndim != 3 or tuple(ref.shape[1:]) != full[1:] or ref.shape[0] not in (1, full[0]):
            fail("reference", f"shape [H W] or [B H W] matching depth {full}", f"shape {tuple(ref.shape)}")
        ref, vref = _checks.as_depth(ref[:, ::s, ::s], field="reference")
        msk = None
        if reference_mask is not None:
            msk = _checks.as_mask(reference_mask, shape=full, field="reference_mask")[:, ::s, ::s]
        # each input was checked once above: the alignment takes the checked tensors (the same
        # values ransac_affine / apply_affine would re-derive: d is 0 exactly where vd is False)
        _check_ransac(settings.align_threshold, settings.align_hypotheses, settings.align_samples)
        fit = _ransac_checked(d, vd, ref, vref, msk, threshold=settings.align_threshold,
                             num_hypotheses=settings.align_hypotheses, num_samples=settings.align_samples,
                             seed=seed)
        d = _apply_checked(d, vd, fit)
    clock.lap("align")
    rays = pixel_rays(full[1], full[2], intr, stride=s, unit=settings.depth_is_ray)
    valid = d > 0
    xyz = d[..., None] * rays
    clock.lap("backproject")
    if floor is None:
        floor = _fit(xyz, valid, lab, settings, vocab, seed + 1)
    elif floor.normal.shape[0] not in (1, d.shape[0]):
        fail("floor", f"1 or {d.shape[0]} planes", floor.normal.shape[0])
    clock.lap("floor")
    rot, tr = floor_frame(floor)
    xyz = to_world(xyz, rot, tr)
    clock.lap("transform")
    # Trim on the pixel grid, then gather once: the same points, in the same order, as
    # trim_near_floor(Cloud.from_grid(xyz, lab, valid)), without a second selection.
    if not settings.trim_height >= 0:
        fail("trim_height", "a non-negative height in metres", settings.trim_height)
    cloud = trimmed_grid_cloud(xyz, lab, valid, height=settings.trim_height, floor_label=vocab.floor)
    clock.lap("trim")
    if settings.voxel_size > 0:
        cloud = voxel_downsample(cloud, voxel=settings.voxel_size)
    clock.lap("voxel")
    if settings.outlier_neighbors > 0:
        cloud = remove_statistical_outliers(cloud, neighbors=settings.outlier_neighbors,
                                            std_ratio=settings.outlier_std_ratio, backend=settings.outlier_backend)
    clock.lap("outliers")
    points = pack(cloud, num_points=settings.num_points, vocab=vocab)
    clock.lap("pack")
    if rot.shape[0] == 1:
        rot, tr = rot.expand(d.shape[0], 3, 3), tr.expand(d.shape[0], 3)
    return LiftResult(points, cloud.counts(), fit, floor, rot, tr)


class _Clock:
    """Adds the wall (and process CPU) seconds since the previous lap to ``timings[name]``
    (``cpu_timings[name]``); a no-op without dicts."""

    def __init__(self, timings, cpu_timings=None):
        self.timings, self.cpu_timings = timings, cpu_timings
        self.t, self.c = time.perf_counter(), time.process_time()

    def lap(self, name):
        if self.timings is not None:
            now = time.perf_counter()
            self.timings[name] = self.timings.get(name, 0.0) + now - self.t
            self.t = now
        if self.cpu_timings is not None:
            now = time.process_time()
            self.cpu_timings[name] = self.cpu_timings.get(name, 0.0) + now - self.c
            self.c = now
