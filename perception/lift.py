"""Ray-preserving back-projection of depth maps with known intrinsics.

Every output point lies exactly on the ray of its pixel (SPEC §6): with
``r = ((u − cx)/fx, (v − cy)/fy, 1)`` the point is ``z · r`` for depth along
the optical axis (``depth_is_ray=False``, the default, the convention of
Open3D, SUN RGB-D and DepthPro), or ``d · r/‖r‖`` when the depth is the
Euclidean distance along the ray (``depth_is_ray=True``, e.g. some
renderers). Frame: camera, x right, y down, z forward, metres; pixels are
0-based with centres at integers (see :mod:`perception.camera`).
"""

from __future__ import annotations

import functools

import torch

from mdjax.validate import fail
from perception import _checks
from perception.camera import Intrinsics


@functools.lru_cache(maxsize=32)
def _rays(height: int, width: int, intr: Intrinsics, stride: int, unit: bool) -> torch.Tensor:
    v = torch.arange(0, height, stride, dtype=torch.float64)
    u = torch.arange(0, width, stride, dtype=torch.float64)
    x = ((u - intr.cx) / intr.fx)[None, :].expand(len(v), len(u))
    y = ((v - intr.cy) / intr.fy)[:, None].expand(len(v), len(u))
    r = torch.stack([x, y, torch.ones_like(x)], dim=-1)
    if unit:
        r = r / torch.linalg.vector_norm(r, dim=-1, keepdim=True)
    return r.to(torch.float32).contiguous()


def pixel_rays(height: int, width: int, intr: Intrinsics, *, stride: int = 1, unit: bool = False) -> torch.Tensor:
    """Per-pixel ray directions ``f32[H' W' 3]`` (``H' = ceil(H/stride)``).

    Args:
      height, width: image size in pixels.
      intr: pinhole intrinsics.
      stride: keep every ``stride``-th row and column, starting at pixel 0.
      unit: unit-length rays instead of rays with ``z = 1``.
    """
    if not isinstance(intr, Intrinsics):
        fail("intrinsics", "a perception.camera.Intrinsics", type(intr).__name__)
    if int(stride) != stride or stride < 1:
        fail("stride", "a positive integer", stride)
    return _rays(int(height), int(width), intr, int(stride), bool(unit))


def backproject(depth, intr: Intrinsics, *, stride: int = 1, depth_is_ray: bool = False):
    """Lifts depth maps to camera-frame points along their pixel rays.

    Args:
      depth: f[B H W] or f[H W] depth in metres; NaN, inf and values <= 0 are
        missing (their points are zero and flagged invalid).
      intr: pinhole intrinsics of the depth image (shared by the batch).
      stride: pixel subsampling (every ``stride``-th row/column from 0).
      depth_is_ray: depth is distance along the ray rather than along z.

    Returns:
      ``(points f32[B H' W' 3], valid bool[B H' W'])`` in the camera frame.

    Raises:
      ValueError: bad depth (shape, dtype, a sample without valid pixels),
        non-positive focal lengths, bad stride.
    """
    d, valid = _checks.as_depth(depth)
    if not isinstance(intr, Intrinsics):
        fail("intrinsics", "a perception.camera.Intrinsics", type(intr).__name__)
    rays = pixel_rays(d.shape[1], d.shape[2], intr, stride=stride, unit=depth_is_ray)
    if stride > 1:
        d, valid = d[:, ::stride, ::stride], valid[:, ::stride, ::stride]
    return d[..., None] * rays, valid
