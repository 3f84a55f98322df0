"""The depth-band observation crop (paper appendix F, Stage 1; SPEC §6).

Steps, for one depth map ``D`` (metres, missing values excluded):

1. ``near = perc(D, 10)``, ``far = perc(D, 50)`` over valid pixels;
   support mask ``M = near <= D <= far``.
2. Connected components of ``M`` with 4-connectivity (image-grid
   neighbours); keep the largest.
3. Its convex hull (``cv2.convexHull``) and the hull's tight axis-aligned
   bounding rectangle (``cv2.boundingRect``).
4. If the rectangle's area fraction ``a = w·h / (W·H)`` is outside
   ``[0.10, 0.50]`` it is scaled isotropically about its centre by
   ``sqrt(target / a)`` (target the violated bound) and clipped to the
   image. Clipping can leave a box near a border below the lower bound;
   :class:`CropBox` reports the final fraction.

Boxes are half-open pixel ranges ``[x0, x1) × [y0, y1)``.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import torch

from mdjax.validate import fail
from perception import _checks


@dataclasses.dataclass(frozen=True)
class CropBox:
    """A half-open pixel box ``[x0, x1) × [y0, y1)`` inside a ``width × height`` image."""

    x0: int
    y0: int
    x1: int
    y1: int
    width: int
    height: int

    @property
    def area_fraction(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0) / float(self.width * self.height)

    def as_tuple(self) -> tuple[int, int, int, int]:
        return (self.x0, self.y0, self.x1, self.y1)


def check_box(box, *, height: int, width: int, field: str = "crop") -> CropBox:
    """Validates ``(x0, y0, x1, y1)`` (or a :class:`CropBox`) against an image size."""
    t = box.as_tuple() if isinstance(box, CropBox) else box
    try:
        x0, y0, x1, y1 = (int(v) for v in t)
        if any(float(v) != int(v) for v in t):
            raise TypeError
    except (TypeError, ValueError):
        fail(field, "four integers (x0, y0, x1, y1)", box)
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        fail(field, f"a non-empty box inside the {width}x{height} image (0 <= x0 < x1 <= {width}, "
                    f"0 <= y0 < y1 <= {height})", (x0, y0, x1, y1))
    return CropBox(x0, y0, x1, y1, width, height)


def constrain_area(x0: float, y0: float, x1: float, y1: float, *, height: int, width: int,
                   min_fraction: float = 0.10, max_fraction: float = 0.50) -> CropBox:
    """Scales a box about its centre into the area band, then clips it (step 4)."""
    if not 0 < min_fraction <= max_fraction <= 1:
        fail("area fractions", "0 < min_fraction <= max_fraction <= 1", (min_fraction, max_fraction))
    w, h = x1 - x0, y1 - y0
    frac = w * h / float(width * height)
    if frac < min_fraction or frac > max_fraction:
        target = min_fraction if frac < min_fraction else max_fraction
        s = math.sqrt(target / frac)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        w, h = w * s, h * s
        x0, x1, y0, y1 = cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2
    xi0, yi0 = max(0, int(round(x0))), max(0, int(round(y0)))
    xi1, yi1 = min(width, int(round(x1))), min(height, int(round(y1)))
    xi1, yi1 = max(xi1, xi0 + 1), max(yi1, yi0 + 1)
    return CropBox(xi0, yi0, xi1, yi1, width, height)


def depth_band_crop(depth, *, near_percentile: float = 10.0, far_percentile: float = 50.0,
                    min_fraction: float = 0.10, max_fraction: float = 0.50) -> CropBox:
    """The observation crop of one depth map (module docstring, steps 1–4).

    Args:
      depth: f[H W] depth in metres; NaN, inf, <= 0 are missing.
      near_percentile, far_percentile: band percentiles over valid pixels.
      min_fraction, max_fraction: allowed crop area as a fraction of the image.

    Returns:
      The crop box.

    Raises:
      ValueError: bad depth, no valid pixel, or bad percentiles.
    """
    if not 0 <= near_percentile <= far_percentile <= 100:
        fail("percentiles", "0 <= near_percentile <= far_percentile <= 100", (near_percentile, far_percentile))
    d, valid = _checks.as_depth(depth)
    if d.shape[0] != 1:
        fail("depth", "one depth map [H W] (crop one image at a time)", f"shape {tuple(d.shape)}")
    d, valid = d[0].numpy(), valid[0].numpy()
    height, width = d.shape
    vals = d[valid]
    near, far = np.percentile(vals, [near_percentile, far_percentile])
    band = (valid & (d >= near) & (d <= far)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(band, connectivity=4)
    if n < 2:  # cannot happen for a non-empty band, kept for safety
        fail("depth", "a non-empty depth band", f"no pixel in [{near:.3g}, {far:.3g}] m")
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    ys, xs = np.nonzero(lab == big)
    pts = np.stack([xs, ys], axis=1).astype(np.int32)
    hull = cv2.convexHull(pts)
    x, y, w, h = cv2.boundingRect(hull)
    return constrain_area(x, y, x + w, y + h, height=height, width=width,
                          min_fraction=min_fraction, max_fraction=max_fraction)


def apply_crop(image, box, *, batched: bool = False) -> torch.Tensor:
    """Cuts ``box`` out of an image-like array.

    Args:
      image: ``[H W ...]`` (``batched=False``) or ``[B H W ...]`` (``batched=True``),
        e.g. ``u8[H W 3]`` RGB, ``f32[B H W]`` depth.
      box: ``(x0, y0, x1, y1)`` or a :class:`CropBox`, half-open pixel ranges.
      batched: whether axis 0 is a batch axis.

    Returns:
      The cropped view (no copy), same dtype.

    Raises:
      ValueError: the box is empty or not inside the image.
    """
    t = _checks.as_tensor(image, field="image")
    ax = 1 if batched else 0
    if t.ndim < ax + 2:
        fail("image", "an array with image axes " + ("[B H W ...]" if batched else "[H W ...]"), f"shape {tuple(t.shape)}")
    b = check_box(box, height=t.shape[ax], width=t.shape[ax + 1])
    sl = [slice(None)] * t.ndim
    sl[ax], sl[ax + 1] = slice(b.y0, b.y1), slice(b.x0, b.x1)
    return t[tuple(sl)]


def crop_image(image, box) -> torch.Tensor:
    """Validates an RGB image and cuts ``box`` out of it.

    Args:
      image: u8[H W 3] / u8[B H W 3], or float in [0, 1], channels last.
      box: ``(x0, y0, x1, y1)`` or a :class:`CropBox`.

    Returns:
      ``[B h w 3]`` view, same dtype.

    Raises:
      ValueError: wrong rank, channel count or dtype, float values outside
        [0, 1] or non-finite, a box outside the image.
    """
    return apply_crop(_checks.as_image(image), box, batched=True)
