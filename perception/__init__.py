"""Torch perception stages that turn doorway crops into sampled worlds (SPEC §6).

Geometry (no weights): crop, RANSAC depth alignment, back-projection, floor
fit, trimming, outlier removal, packing; model backends that read local
weight folders; a staged, resumable shard runner. ``perception.bridge`` (the
one torch → JAX module) is not imported here, so ``import perception`` does
not import jax.

The names below are resolved lazily (PEP 562): ``import perception`` (which
``mdjax perceive``'s command registration does) imports neither torch nor
open3d; the first attribute access imports the module that defines it. So
the light core (``mdjax --help``, ``eval gen``, ``eval plan``, ``collide``)
runs without the ``perception`` extra installed.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ade20k": ("ADE20K_IDS", "GROUPS", "labels_from_probs", "lookup_table"),
    "align": ("AffineFit", "apply_affine", "ransac_affine"),
    "camera": ("Intrinsics",),
    "chain": ("LiftResult", "LiftSettings", "fit_scene_floor", "lift_samples"),
    "crop": ("CropBox", "apply_crop", "crop_image", "depth_band_crop"),
    "filter": ("remove_statistical_outliers", "trim_near_floor", "voxel_downsample"),
    "floor": ("FloorPlane", "fit_floor", "floor_frame", "to_world"),
    "lift": ("backproject", "pixel_rays"),
    "pack": ("Cloud", "pack"),
    "runner": ("Backend", "LiftStage", "Query", "run_shard"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'perception' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"perception.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
