"""Pinhole intrinsics and the pixel convention shared by every stage.

Convention: pixel ``(u, v)`` is column ``u``, row ``v``, 0-based, and its
centre sits at integer coordinates (OpenCV / Open3D). A camera-frame point is
``(x, y, z)`` with x right, y down, z forward (optical axis), metres.
Datasets with 1-based pixel coordinates (SUN RGB-D's toolbox) convert with
``cx0 = cx1 - 1`` and ``cy0 = cy1 - 1``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mdjax.validate import fail


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (0-based pixel centres).

    Attributes:
      fx, fy: focal lengths in pixels; must be positive and finite.
      cx, cy: principal point in pixels (0-based; may lie outside the image).
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                fail(f"intrinsics.{name}", "a number", v)
            if not math.isfinite(v):
                fail(f"intrinsics.{name}", "a finite number", v)
            object.__setattr__(self, name, v)
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                fail(f"intrinsics.{name}", "a positive focal length in pixels", getattr(self, name))

    @classmethod
    def from_matrix(cls, k) -> "Intrinsics":
        """From a 3×3 matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (row-major; skew must be 0)."""
        k = np.asarray(k, dtype=np.float64)
        if k.shape != (3, 3):
            fail("intrinsics", "a 3x3 camera matrix", f"shape {k.shape}")
        if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or np.abs(k[2] - (0, 0, 1)).max() > 1e-9:
            fail("intrinsics", "a zero-skew matrix with last row [0, 0, 1]", k.tolist())
        return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, centred principal point, horizontal field of view in degrees."""
        if not 0 < float(hfov_deg) < 180:
            fail("hfov_deg", "an angle in (0, 180) degrees", hfov_deg)
        f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2)

    def matrix(self) -> np.ndarray:
        """``f64[3 3]`` camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def scaled(self, sx: float, sy: float | None = None) -> "Intrinsics":
        """Intrinsics after resizing the image by ``(sx, sy)`` (pixel-area aligned:
        ``c' = (c + 0.5)·s − 0.5``, as ``cv2.resize`` samples)."""
        sy = sx if sy is None else sy
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def cropped(self, x0: int, y0: int) -> "Intrinsics":
        """Intrinsics of the sub-image starting at column ``x0``, row ``y0`` (negative: padding)."""
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0)
