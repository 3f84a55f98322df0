"""Eager input checks for the perception stages (torch side).

Every check raises ``ValueError`` naming the field, what was expected and
what was given (the message format of :func:`mdjax.validate.fail`). They run
before any batched work so that a bad input never produces half a result.
"""

from __future__ import annotations

import numpy as np
import torch

from mdjax.validate import fail

_FLOAT = (torch.float16, torch.bfloat16, torch.float32, torch.float64)
_INT = (torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64)


def as_tensor(x, *, field: str) -> torch.Tensor:
    """Converts numpy arrays / sequences to a CPU tensor without copying where possible."""
    if isinstance(x, torch.Tensor):
        return x.detach()
    arr = np.asarray(x)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        fail(field, "a numeric array", f"dtype {arr.dtype}")
    if arr.dtype.kind == "u" and arr.dtype != np.uint8:
        arr = arr.astype(np.int64 if arr.dtype.itemsize >= 4 else np.int32)
    return torch.from_numpy(np.ascontiguousarray(arr))


def as_depth(depth, *, field: str = "depth", batched: bool = True, allow_uint16: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Checks a depth map and returns ``(depth f32[B H W], valid bool[B H W])``.

    Args:
      depth: f[B H W] or f[H W] depth in metres (float dtype). NaN, ±inf,
        zero and negative values are treated as missing and masked out.
      field: name used in error messages.
      batched: when True an ``[H W]`` input gets a leading batch axis.
      allow_uint16: accept integer depth (already in metres) — only for callers
        that convert themselves; the default insists on floats.

    Raises:
      ValueError: wrong rank or dtype, an empty axis, or no valid pixel in some sample.
    """
    t = as_tensor(depth, field=field)
    if t.dtype not in _FLOAT and not (allow_uint16 and t.dtype in _INT):
        fail(field, "a floating-point depth map in metres", f"dtype {t.dtype}")
    if t.ndim == 2 and batched:
        t = t[None]
    if t.ndim != 3:
        fail(field, "shape [B H W] or [H W]", f"shape {tuple(t.shape)}")
    if min(t.shape) == 0:
        fail(field, "non-empty axes", f"shape {tuple(t.shape)}")
    t = t.to(torch.float32)
    valid = torch.isfinite(t) & (t > 0)
    per = valid.flatten(1).any(1)
    if not bool(per.all()):
        b = int(torch.nonzero(~per)[0])
        fail(f"{field}[{b}]", "at least one finite, positive depth value", "no valid pixel (all NaN, inf or <= 0)")
    t = torch.where(valid, t, torch.zeros((), dtype=t.dtype))
    return t.contiguous(), valid


def as_labels(labels, *, shape: tuple[int, ...], num_labels: int, field: str = "labels",
              return_range: bool = False):
    """Checks a per-pixel label map against ``shape`` and the vocabulary; returns ``int[B H W]`` (input dtype).

    Labels must be integers in ``[0, num_labels)``; ``-1`` marks "no label"
    (such pixels are dropped when lifting). With ``return_range``, returns
    ``(labels, smallest, largest)`` (Python ints, from the same pass).
    """
    t = as_tensor(labels, field=field)
    if t.dtype not in _INT:
        fail(field, "an integer label map", f"dtype {t.dtype}")
    if t.ndim == len(shape) - 1:
        t = t[None]
    if tuple(t.shape) != tuple(shape):
        fail(field, f"shape {tuple(shape)} (matching the depth)", f"shape {tuple(t.shape)}")
    lo, hi = torch.aminmax(t)
    if int(lo) < -1 or int(hi) >= num_labels:
        bad = (t < -1) | (t >= num_labels)
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        fail(field, f"labels in {{-1}} ∪ [0, {num_labels - 1}]", f"{int(t[idx])} at index {idx}")
    return (t, int(lo), int(hi)) if return_range else t


def as_image(image, *, field: str = "image") -> torch.Tensor:
    """Checks an RGB image: ``u8[H W 3]`` / ``u8[B H W 3]`` or float in [0, 1]; returns ``[B H W 3]``."""
    t = as_tensor(image, field=field)
    if t.dtype != torch.uint8 and t.dtype not in _FLOAT:
        fail(field, "a uint8 or float RGB image", f"dtype {t.dtype}")
    if t.ndim == 3:
        t = t[None]
    if t.ndim != 4 or t.shape[-1] != 3:
        fail(field, "shape [H W 3] or [B H W 3] (RGB, channels last)", f"shape {tuple(t.shape)}")
    if min(t.shape) == 0:
        fail(field, "non-empty axes", f"shape {tuple(t.shape)}")
    if t.dtype in _FLOAT:
        if not bool(torch.isfinite(t).all()):
            fail(field, "finite pixel values", "NaN or inf")
        lo, hi = float(t.min()), float(t.max())
        if lo < 0.0 or hi > 1.0:
            fail(field, "float pixel values in [0, 1]", f"range [{lo:.3g}, {hi:.3g}]")
    return t


def as_mask(mask, *, shape: tuple[int, ...], field: str) -> torch.Tensor:
    """A boolean mask broadcastable to ``shape``; returns ``bool`` of exactly ``shape``."""
    t = as_tensor(mask, field=field)
    if t.dtype != torch.bool:
        fail(field, "a boolean mask", f"dtype {t.dtype}")
    try:
        return torch.broadcast_to(t, shape)
    except RuntimeError:
        fail(field, f"a mask broadcastable to {tuple(shape)}", f"shape {tuple(t.shape)}")


def as_points3(points, *, field: str = "points") -> torch.Tensor:
    """``f[B P 3]`` or ``f[P 3]`` finite points -> ``f32[B P 3]``."""
    t = as_tensor(points, field=field)
    if t.dtype not in _FLOAT:
        fail(field, "floating-point coordinates", f"dtype {t.dtype}")
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[-1] != 3:
        fail(field, "shape [B P 3] or [P 3]", f"shape {tuple(t.shape)}")
    return t.to(torch.float32)
