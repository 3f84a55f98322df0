"""Decoders for the public RGB-D formats used as references (see ../shared/data/README.md).

Each returns depth as ``f32[H W]`` metres with 0 where missing, plus the
intrinsics in this package's 0-based pixel convention.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from mdjax.validate import fail
from perception.camera import Intrinsics


def _read_u16(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        fail("path", "a readable 16-bit image", str(path))
    if img.dtype != np.uint16 or img.ndim != 2:
        fail(str(path), "a single-channel uint16 depth image", f"{img.dtype} {img.shape}")
    return img


def primesense_intrinsics(path) -> Intrinsics:
    """Open3D's ``camera_primesense.json`` (column-major ``intrinsic_matrix``)."""
    d = json.loads(Path(path).read_text())
    k = np.asarray(d["intrinsic_matrix"], np.float64).reshape(3, 3).T
    return Intrinsics.from_matrix(k)


def tum_depth(path) -> np.ndarray:
    """TUM RGB-D: uint16 / 5000 = metres."""
    return (_read_u16(path) / 5000.0).astype(np.float32)


def sun3d_depth(path) -> np.ndarray:
    """SUN3D: ``d = (raw >> 3) | (raw << 13)`` as uint16, then / 1000 = metres."""
    raw = _read_u16(path)
    d = ((raw >> 3) | (raw << 13)).astype(np.uint16)
    return (d / 1000.0).astype(np.float32)


def nyu_depth(path) -> np.ndarray:
    """NYUv2 raw ``.pgm``: little-endian uint16 disparity; metres = 351.3 / (1092.5 − raw), <= 0 invalid."""
    data = Path(path).read_bytes()
    # PGM header: magic, width, height, maxval separated by whitespace (comments with '#').
    tokens, pos = [], 0
    while len(tokens) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    pos += 1
    if tokens[0] != b"P5":
        fail(str(path), "a binary P5 PGM", tokens[0])
    w, h = int(tokens[1]), int(tokens[2])
    raw = np.frombuffer(data[pos:pos + 2 * w * h], dtype="<u2").reshape(h, w).astype(np.float64)
    with np.errstate(divide="ignore"):
        m = 351.3 / (1092.5 - raw)
    return np.where(m > 0, m, 0.0).astype(np.float32)


def mm_depth(path) -> np.ndarray:
    """uint16 millimetres (Redwood, SUN RGB-D's re-encoded depth), 0 invalid."""
    return (_read_u16(path) / 1000.0).astype(np.float32)


def sunrgbd_calib(path) -> tuple[np.ndarray, Intrinsics]:
    """SUN RGB-D ``calib/*.txt``: line 1 Rtilt, line 2 K, both column-major.

    Returns ``(Rtilt f64[3 3], intrinsics)`` with the principal point moved to
    0-based pixels (the dataset's toolbox uses 1-based ``u, v``).
    """
    lines = Path(path).read_text().split("\n")
    rt = np.array([float(v) for v in lines[0].split()], np.float64).reshape(3, 3).T
    k = np.array([float(v) for v in lines[1].split()], np.float64).reshape(3, 3).T
    return rt, Intrinsics(k[0, 0], k[1, 1], k[0, 2] - 1.0, k[1, 2] - 1.0)


#: Camera frame (x right, y down, z forward) -> SUN RGB-D's pre-tilt frame ``[x, z, −y]``.
CAM_TO_SUNRGBD = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)
