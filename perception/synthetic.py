"""Ray-cast synthetic rooms with exact depth and labels (tests and benchmarks).

A box room ``[-w/2, w/2] × [0, d] × [0, h]`` (world: z up, floor at 0)
with axis-aligned furniture boxes, seen by a pinhole camera at
``(0, 0.2, cam_height)`` looking along +y, pitched down by ``pitch_deg``.
Depth is along the optical axis (z-depth), so the ground-truth camera height
and floor normal are known exactly.
"""

from __future__ import annotations

import math

import numpy as np

from perception.camera import Intrinsics


def camera_pose(cam_height: float, pitch_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``(R f64[3 3], c f64[3])`` with world = R @ p_cam + c (camera x right, y down, z forward)."""
    a = math.radians(pitch_deg)
    fwd = np.array([0.0, math.cos(a), -math.sin(a)])
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd], axis=1), np.array([0.0, 0.2, cam_height])


def room_depth(height: int, width: int, intr: Intrinsics, *, cam_height: float = 1.5, pitch_deg: float = 20.0,
               room=(6.0, 7.0, 2.8), boxes=None, floor_label: int = 11, wall_label: int = 0):
    """Renders z-depth and labels of a box room.

    Args:
      height, width: image size.
      intr: pinhole intrinsics.
      cam_height: camera height above the floor (m).
      pitch_deg: downward pitch (degrees).
      room: (width x, depth y, height z) in metres.
      boxes: sequence of ``(xmin, ymin, zmin, xmax, ymax, zmax, label)``; default a
        table (label 9) and a bed (label 1).

    Returns:
      ``(depth f32[H W] metres along the optical axis, labels i64[H W])``.
    """
    if boxes is None:
        boxes = [(-1.0, 3.0, 0.0, 0.2, 4.0, 0.75, 9), (0.8, 4.5, 0.0, 2.8, 6.8, 0.55, 1)]
    rot, c = camera_pose(cam_height, pitch_deg)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rc = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)  # z = 1 rays
    rw = rc @ rot.T
    best = np.full((height, width), np.inf)
    lab = np.full((height, width), wall_label, np.int64)
    w, d, h = room
    inner = [(-w / 2, 0.0, 0.0, w / 2, d, h, None)]
    with np.errstate(divide="ignore", invalid="ignore"):
        # room walls/floor/ceiling: exit distance of the inside of the box
        lo, hi = np.array(inner[0][:3]), np.array(inner[0][3:6])
        t1, t2 = (lo - c) / rw, (hi - c) / rw
        tfar = np.nanmin(np.maximum(t1, t2), axis=-1)
        axis = np.nanargmin(np.maximum(t1, t2), axis=-1)
        best = tfar
        hit_z_lo = (axis == 2) & (rw[..., 2] < 0)
        lab = np.where(hit_z_lo, floor_label, wall_label)
        for b in boxes:
            lo, hi = np.array(b[:3], float), np.array(b[3:6], float)
            t1, t2 = (lo - c) / rw, (hi - c) / rw
            tn = np.nanmax(np.minimum(t1, t2), axis=-1)
            tf = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tn <= tf) & (tn > 0) & (tn < best)
            best = np.where(hit, tn, best)
            lab = np.where(hit, int(b[6]), lab)
    return best.astype(np.float32), lab
