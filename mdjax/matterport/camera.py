"""Matterport3D cameras: undistorted ``.conf`` files, raw intrinsics and pose files.

Two formats (Matterport3D ``data_organization.md``):

* ``undistorted_camera_parameters/<house>.conf`` — one command per line::

      dataset matterport
      n_images <n>
      depth_directory undistorted_depth_images
      color_directory undistorted_color_images
      intrinsics_matrix <fx> 0 <cx>  0 <fy> <cy> 0 0 1
      scan <depth_image_filename> <color_image_filename> <camera-to-world, 16 values row-major>

  Each ``scan`` uses the most recent ``intrinsics_matrix``. The canonical
  camera looks along −z with +y up (OpenGL axes) and the documentation says
  image origins are bottom-left. :func:`gl_to_cv` turns such a pose into
  OpenCV axes (x right, y down, z forward). We keep ``cx, cy`` as written and
  index rows from the top of the stored PNG/JPG (what the released images and
  common practice do); the bottom-left remark would instead give
  ``cy' = height − 1 − cy``, a difference of a few pixels at Matterport's
  near-central principal points.
* ``matterport_camera_intrinsics/<pano>_intrinsics_<cam>.txt``: one line
  ``width height fx fy cx cy k1 k2 p1 p2 k3`` (OpenCV notation, x right,
  y down, z forward, origin top-left) and
  ``matterport_camera_poses/<pano>_pose_<cam>_<yaw>.txt``: a 4×4
  camera-to-world matrix (4 rows of 4 numbers), metres.

Depth PNGs: uint16, 0.25 mm per unit (divide by 4000), 0 = no reading.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np

DEPTH_SCALE = 4000.0
"""Depth PNG units per metre."""

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplying a camera-to-world pose by this flips OpenGL camera axes to OpenCV ones."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with OpenCV distortion (k1 k2 p1 p2 k3)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """f64[3 3]."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def dist(self) -> np.ndarray:
        """f64[5] ``(k1, k2, p1, p2, k3)`` in OpenCV order."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], np.float64)


@dataclasses.dataclass(frozen=True)
class ScanFrame:
    """One ``scan`` command of a ``.conf`` file.

    Attributes:
      depth: depth image file name (relative to ``depth_directory``).
      color: colour image file name (relative to ``color_directory``).
      K: f64[3 3] intrinsics in effect for this scan.
      camera_to_world: f64[4 4] as stored (OpenGL camera axes).
    """

    depth: str
    color: str
    K: np.ndarray
    camera_to_world: np.ndarray

    @property
    def camera_to_world_cv(self) -> np.ndarray:
        """f64[4 4] the pose with OpenCV camera axes (x right, y down, z forward)."""
        return gl_to_cv(self.camera_to_world)


@dataclasses.dataclass(frozen=True)
class CameraConf:
    dataset: str
    depth_directory: str
    color_directory: str
    scans: tuple[ScanFrame, ...]

    def find(self, color_name: str) -> ScanFrame:
        """The scan whose colour (or depth) file name is ``color_name``."""
        for s in self.scans:
            if color_name in (s.color, s.depth):
                return s
        raise ValueError(f"camera conf: expected a scan for image {color_name!r}, got none")


def gl_to_cv(camera_to_world) -> np.ndarray:
    """f64[4 4] an OpenGL-axes camera-to-world pose (−z look, +y up) with OpenCV axes."""
    return np.asarray(camera_to_world, np.float64) @ GL_TO_CV


def _floats(path, lineno, field, toks, n):
    if len(toks) != n:
        raise ValueError(f"{path}: line {lineno}: {field}: expected {n} numbers, got {len(toks)}")
    try:
        vals = np.array([float(t) for t in toks], np.float64)
    except ValueError:
        bad = next(t for t in toks if not _is_float(t))
        raise ValueError(f"{path}: line {lineno}: {field}: expected numbers, got {bad!r}") from None
    if not np.isfinite(vals).all():
        raise ValueError(f"{path}: line {lineno}: {field}: expected finite numbers, got {toks}")
    return vals


def _is_float(t):
    try:
        float(t)
        return True
    except ValueError:
        return False


def _check_intrinsics_matrix(path, lineno, K):
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2].tolist() != [0, 0, 1] or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{path}: line {lineno}: intrinsics_matrix: expected 'fx 0 cx 0 fy cy 0 0 1' with "
                         f"fx, fy > 0, got {K.ravel().tolist()}")


def read_conf(path: str | os.PathLike) -> CameraConf:
    """Reads an ``undistorted_camera_parameters/<house>.conf`` file (module docstring).

    Raises:
      ValueError: naming the file, line and command for an unknown command, a
        wrong number of values, a scan before any ``intrinsics_matrix``, or an
        ``n_images`` that does not match the number of scans (truncated file).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"camera conf: expected an existing .conf file, got {path}")
    info = {"dataset": "", "depth_directory": "", "color_directory": ""}
    n_images, n_line, K, scans = None, 0, None, []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            t = line.split()
            if not t or t[0].startswith("#"):
                continue
            cmd = t[0]
            if cmd in info:
                if len(t) != 2:
                    raise ValueError(f"{path}: line {lineno}: {cmd}: expected one value, got {len(t) - 1}")
                info[cmd] = t[1]
            elif cmd == "n_images":
                if len(t) != 2 or not t[1].isdigit():
                    raise ValueError(f"{path}: line {lineno}: n_images: expected a count, got {' '.join(t[1:])!r}")
                n_images, n_line = int(t[1]), lineno
            elif cmd == "intrinsics_matrix":
                K = _floats(path, lineno, "intrinsics_matrix", t[1:], 9).reshape(3, 3)
                _check_intrinsics_matrix(path, lineno, K)
            elif cmd == "scan":
                if K is None:
                    raise ValueError(f"{path}: line {lineno}: scan: expected an intrinsics_matrix line before "
                                     f"the first scan, got none")
                if len(t) != 19:
                    raise ValueError(f"{path}: line {lineno}: scan: expected depth and colour names and 16 "
                                     f"matrix values, got {len(t) - 1} values")
                M = _floats(path, lineno, "scan camera-to-world", t[3:], 16).reshape(4, 4)
                if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-6):
                    raise ValueError(f"{path}: line {lineno}: scan camera-to-world: expected a last row "
                                     f"0 0 0 1, got {M[3].tolist()}")
                scans.append(ScanFrame(depth=t[1], color=t[2], K=K.copy(), camera_to_world=M))
            else:
                raise ValueError(f"{path}: line {lineno}: unknown command {cmd!r} (expected dataset, n_images, "
                                 f"depth_directory, color_directory, intrinsics_matrix or scan)")
    if n_images is not None and n_images != len(scans):
        raise ValueError(f"{path}: line {n_line}: n_images: expected {n_images} scan lines (truncated file?), "
                         f"got {len(scans)}")
    return CameraConf(dataset=info["dataset"], depth_directory=info["depth_directory"],
                      color_directory=info["color_directory"], scans=tuple(scans))


def read_intrinsics(path: str | os.PathLike) -> Intrinsics:
    """Reads ``<pano>_intrinsics_<cam>.txt``: ``width height fx fy cx cy k1 k2 p1 p2 k3``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"intrinsics: expected an existing file, got {path}")
    toks = path.read_text().split()
    v = _floats(path, 1, "width height fx fy cx cy k1 k2 p1 p2 k3", toks, 11)
    if v[0] != int(v[0]) or v[1] != int(v[1]) or v[0] <= 0 or v[1] <= 0:
        raise ValueError(f"{path}: line 1: width height: expected positive integers, got {toks[:2]}")
    if v[2] <= 0 or v[3] <= 0:
        raise ValueError(f"{path}: line 1: fx fy: expected positive focal lengths, got {toks[2:4]}")
    return Intrinsics(int(v[0]), int(v[1]), *map(float, v[2:]))


def read_pose(path: str | os.PathLike) -> np.ndarray:
    """Reads ``<pano>_pose_<cam>_<yaw>.txt``: f64[4 4] camera-to-world (OpenCV camera axes)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"pose: expected an existing file, got {path}")
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(rows) != 4:
        raise ValueError(f"{path}: line {len(rows) + 1 if len(rows) < 4 else 5}: pose: expected 4 rows of 4 "
                         f"numbers, got {len(rows)} rows")
    M = np.stack([_floats(path, i + 1, "pose row", r, 4) for i, r in enumerate(rows)])
    if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{path}: line 4: pose: expected a last row 0 0 0 1, got {M[3].tolist()}")
    return M


_NAME = re.compile(r"^(?P<pano>[^_]+)_(?P<type>[a-z]+?)(?P<cam>\d)(?:_(?P<yaw>\d))?(?:\.(?P<ext>\w+))?$")


def parse_image_name(name: str) -> dict:
    """Splits ``<pano>_<type><camera>_<yaw>.<ext>`` (e.g. ``…_i1_2.jpg``, ``…_pose_1_2.txt``).

    Returns:
      ``{"panorama", "type", "camera_index", "yaw_index", "ext"}`` (``yaw_index``
      None for intrinsics files, which are per camera). The
      documentation lists camera index 0–5 and yaw index 0–2 but describes
      three cameras and six yaws; both are accepted as single digits.
    """
    base = os.path.basename(name)
    m = _NAME.match(base.replace("_pose_", "_pose").replace("_intrinsics_", "_intrinsics"))
    if not m:
        raise ValueError(f"image name: expected '<panorama>_<type><camera>_<yaw>.<ext>', got {name!r}")
    yaw = None if m["yaw"] is None else int(m["yaw"])
    return {"panorama": m["pano"], "type": m["type"], "camera_index": int(m["cam"]), "yaw_index": yaw,
            "ext": m["ext"] or ""}


def distort(xy, intr: Intrinsics) -> np.ndarray:
    """f64[... 2] distorted pixel positions of undistorted ones (the documentation's formula, k4 = 0)."""
    xy = np.asarray(xy, np.float64)
    nx = (xy[..., 0] - intr.cx) / intr.fx
    ny = (xy[..., 1] - intr.cy) / intr.fy
    rr = nx * nx + ny * ny
    s = 1.0 + rr * intr.k1 + rr * rr * intr.k2 + rr ** 3 * intr.k3
    dx = s * nx + intr.p2 * (rr + 2 * nx * nx) + 2 * intr.p1 * nx * ny
    dy = s * ny + intr.p1 * (rr + 2 * ny * ny) + 2 * intr.p2 * nx * ny
    return np.stack([dx * intr.fx + intr.cx, dy * intr.fy + intr.cy], axis=-1)


def depth_to_metres(raw) -> np.ndarray:
    """f32[H W] metres from a uint16 Matterport depth image (0 → NaN: no reading)."""
    raw = np.asarray(raw)
    if raw.dtype != np.uint16:
        raise ValueError(f"depth: expected a uint16 image, got {raw.dtype}")
    d = raw.astype(np.float32) / DEPTH_SCALE
    d[raw == 0] = np.nan
    return d


def backproject(depth_m, K, camera_to_world_cv) -> np.ndarray:
    """f32[P 3] world points of the valid pixels of a z-depth image.

    Args:
      depth_m: f32[H W] z-depth in metres (NaN or ≤ 0 invalid), row 0 at the top.
      K: f64[3 3] intrinsics (pixel centres at integer coordinates).
      camera_to_world_cv: f64[4 4] pose with OpenCV camera axes.
    """
    d = np.asarray(depth_m, np.float64)
    v, u = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[v, u]
    K = np.asarray(K, np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    T = np.asarray(camera_to_world_cv, np.float64)
    pts = np.stack([x, y, z], -1) @ T[:3, :3].T + T[:3, 3]
    return pts.astype(np.float32)


def read_cam(path: str | os.PathLike) -> np.ndarray:
    """Reads a ``cameras/exterior.cam`` file.

    Returns:
      f64[N 11] one row per camera: eye ``vx vy vz``, view direction
      ``tx ty tz``, up ``ux uy uz``, and the half-angle fields of view
      ``xfov yfov`` (radians); the trailing ``1`` of each line is checked and dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cam: expected an existing .cam file, got {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        t = line.split()
        if not t:
            continue
        v = _floats(path, lineno, "vx vy vz tx ty tz ux uy uz xfov yfov 1", t, 12)
        rows.append(v[:11])
    return np.asarray(rows, np.float64).reshape(-1, 11)
