"""Torch perception stages that turn doorway crops into sampled worlds (SPEC §6).

Geometry (no weights): crop, RANSAC depth alignment, back-projection, floor
fit, trimming, outlier removal, packing; model backends that read local
weight folders; a staged, resumable shard runner. ``perception.bridge`` (the
one torch → JAX module) is not imported here, so ``import perception`` does
not import jax.
"""

from perception.ade20k import ADE20K_IDS, GROUPS, labels_from_probs, lookup_table
from perception.align import AffineFit, apply_affine, ransac_affine
from perception.camera import Intrinsics
from perception.chain import LiftResult, LiftSettings, fit_scene_floor, lift_samples
from perception.crop import CropBox, apply_crop, crop_image, depth_band_crop
from perception.filter import remove_statistical_outliers, trim_near_floor, voxel_downsample
from perception.floor import FloorPlane, fit_floor, floor_frame, to_world
from perception.lift import backproject, pixel_rays
from perception.pack import Cloud, pack
from perception.runner import Backend, LiftStage, Query, run_shard

__all__ = [
    "ADE20K_IDS", "AffineFit", "Backend", "Cloud", "CropBox", "FloorPlane", "GROUPS", "Intrinsics", "LiftResult",
    "LiftSettings", "LiftStage", "Query", "apply_affine", "apply_crop", "backproject", "crop_image",
    "depth_band_crop", "fit_floor", "fit_scene_floor", "floor_frame", "labels_from_probs", "lift_samples",
    "lookup_table", "pack", "pixel_rays", "ransac_affine", "remove_statistical_outliers", "run_shard", "to_world",
    "trim_near_floor", "voxel_downsample",
]
