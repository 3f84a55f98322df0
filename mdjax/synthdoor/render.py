"""Camera, scene meshes and ray-cast rendering (RGB, metric depth, labels).

Camera convention: OpenCV (x right, y down, z forward); ``cam_to_world`` is
a 4×4 matrix taking camera coordinates to the world frame of
:mod:`.layout`. Pixel (u, v) (column, row, 0-based, pixel centres at
integer + 0.5) sees the ray ``K⁻¹ (u + 0.5, v + 0.5, 1)``. Depth is z-depth
along the optical axis in metres (Matterport3D's convention), 0 where the ray
hits nothing. Labels are vocabulary ids, −1 where nothing is hit.

Intrinsics: Matterport3D's undistorted colour cameras are 1280 × 1024 with
fx ≈ fy ≈ 1075 px and the principal point near the centre (horizontal FOV
≈ 61.6°); :func:`matterport_intrinsics` scales that to the render size.

Ray casting: trimesh's embree intersector (``embreex``) when installed;
otherwise an exact numpy slab-method caster over the scene's axis-aligned
boxes (every SynthDoor surface is an AABB face), which gives the same first
hits.
"""

from __future__ import annotations

import numba
import numpy as np

MATTERPORT_SIZE = (1280, 1024)
MATTERPORT_F = 1075.0

#: Base RGB per label (0 other .. 11 floor), 0–1.
COLOURS = np.array([
    [0.82, 0.80, 0.76],  # other (walls, clutter)
    [0.55, 0.35, 0.60],  # bed
    [0.60, 0.42, 0.25],  # cabinet
    [0.85, 0.55, 0.20],  # chair
    [0.25, 0.25, 0.30],  # microwave
    [0.20, 0.60, 0.25],  # plant
    [0.88, 0.90, 0.92],  # refrigerator
    [0.45, 0.30, 0.18],  # shelf
    [0.70, 0.85, 0.90],  # sink
    [0.70, 0.50, 0.30],  # table
    [0.08, 0.08, 0.10],  # tv
    [0.62, 0.55, 0.45],  # floor
])
LIGHT = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])


def matterport_intrinsics(width: int, height: int) -> np.ndarray:
    """f64[3 3] pinhole K: Matterport3D focal length scaled to ``width`` (module docstring)."""
    if width < 8 or height < 8:
        raise ValueError(f"width/height: expected >= 8 pixels, got {width}x{height}")
    f = MATTERPORT_F * width / MATTERPORT_SIZE[0]
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def look_pose(centre, yaw: float, pitch: float) -> np.ndarray:
    """f64[4 4] camera-to-world for a camera at ``centre`` (m) looking along
    heading ``yaw`` (rad, 0 = +y, positive towards +x) tilted by ``pitch``
    (rad, negative = down), roll 0."""
    f = np.array([np.cos(pitch) * np.sin(yaw), np.cos(pitch) * np.cos(yaw), np.sin(pitch)])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, d, f, centre
    return m


def project(points, K: np.ndarray, cam_to_world: np.ndarray):
    """Projects world points into the image.

    Args:
      points: f[P 3] world points (m).

    Returns:
      ``(uv f64[P 2], z f64[P])``: pixel coordinates (continuous, pixel
      centres at +0.5) and camera z-depth (m; ≤ 0 behind the camera).
    """
    p = np.asarray(points, np.float64)
    w2c = np.linalg.inv(cam_to_world)
    pc = p @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


def pixel_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int):
    """World rays through every pixel centre.

    Returns:
      ``(origins f64[H*W 3], dirs f64[H*W 3] unit, zscale f64[H*W])`` with
      ``depth = distance · zscale``; rows in row-major pixel order.
    """
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1)
    dirs = (d / n[:, None]) @ cam_to_world[:3, :3].T
    return np.broadcast_to(cam_to_world[:3, 3], dirs.shape).copy(), dirs, 1.0 / n


def boxes_mesh(boxes, labels):
    """One trimesh mesh of many boxes with per-face labels and box ids.

    Args:
      boxes: f[B 6] AABBs (m).
      labels: int[B].

    Returns:
      ``(mesh, face_label int[F], face_box int[F])``.
    """
    import trimesh

    boxes = np.asarray(boxes, np.float64)
    # 8 vertices and 12 triangles per box, outward winding (trimesh.creation.box layout)
    unit = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    uv, uf = np.asarray(unit.vertices), np.asarray(unit.faces)
    lo, size = boxes[:, None, :3], (boxes[:, 3:] - boxes[:, :3])[:, None, :]
    verts = (lo + uv[None] * size).reshape(-1, 3)
    faces = (uf[None] + 8 * np.arange(len(boxes))[:, None, None]).reshape(-1, 3)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    face_box = np.repeat(np.arange(len(boxes)), len(uf))
    return mesh, np.asarray(labels, np.int64)[face_box], face_box


def has_embree() -> bool:
    try:
        import trimesh

        return bool(trimesh.ray.has_embree)
    except Exception:  # pragma: no cover
        return False


def cast_boxes(origins, dirs, boxes, *, chunk: int = 8192):
    """Exact first hit of rays on axis-aligned boxes (slab method, numpy).

    Args:
      origins: f[R 3]; dirs: f[R 3] unit directions; boxes: f[B 6].

    Returns:
      ``(t f64[R] distance or inf, box int[R] or −1, normal f64[R 3])``.
    """
    boxes = np.asarray(boxes, np.float64)
    R = len(origins)
    t_out = np.full(R, np.inf)
    b_out = np.full(R, -1, np.int64)
    n_out = np.zeros((R, 3))
    lo, hi = boxes[None, :, :3], boxes[None, :, 3:]
    for s in range(0, R, chunk):
        o, d = origins[s:s + chunk, None, :], dirs[s:s + chunk, None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0, t1 = (lo - o) * inv, (hi - o) * inv
        t0 = np.where(np.isnan(t0), -np.inf, t0)
        t1 = np.where(np.isnan(t1), np.inf, t1)
        tmin, tmax = np.minimum(t0, t1), np.maximum(t0, t1)
        near = tmin.max(-1)
        far = tmax.min(-1)
        hit = (far >= near) & (far > 1e-9) & (near > 1e-9)
        tt = np.where(hit, near, np.inf)
        k = tt.argmin(1)
        tk = tt[np.arange(len(k)), k]
        axis = tmin[np.arange(len(k)), k].argmax(-1)
        sign = -np.sign(d[:, 0][np.arange(len(k)), axis])
        nrm = np.zeros((len(k), 3))
        nrm[np.arange(len(k)), axis] = sign
        ok = np.isfinite(tk)
        t_out[s:s + chunk] = tk
        b_out[s:s + chunk] = np.where(ok, k, -1)
        n_out[s:s + chunk] = nrm
    return t_out, b_out, n_out


def cast(origins, dirs, boxes, *, engine: str = "auto"):
    """First hits of rays on the scene boxes.

    Args:
      engine: ``"embree"`` (trimesh + embreex), ``"numpy"`` (:func:`cast_boxes`)
        or ``"auto"`` (embree when installed).

    Returns:
      ``(t f64[R] or inf, box int[R] or −1, normal f64[R 3])``.
    """
    return _cast(origins, dirs, boxes, engine=engine)


def _cast(origins, dirs, boxes, *, engine: str, unit=None):
    """:func:`cast`; ``unit``: optional ``(f64[R 3], f32[R 3])`` trimesh-unitised ``dirs`` (:func:`_view_rays`).

    The embree path gives the same arrays as trimesh's ``RayMeshIntersector(mesh).intersects_location(
    origins, dirs, multiple_hits=False)`` followed by the distance along ``dirs`` (trimesh 4.x
    ``ray_pyembree.intersects_id``): its unitised directions (reused across the renders of one
    camera), the same embree scene and query, then :func:`_plane_hits` in place of its
    ``planes_lines`` on the hit rays and without the passes only its multiple-hit loop needs (ray
    offsets, copies of all rays, duplicate-hit bookkeeping: on a first query no ray has a previous
    hit). tests/test_perception_source_equivalence.py compares the two bit for bit.
    """
    if engine not in ("auto", "embree", "numpy"):
        raise ValueError(f"engine: expected auto | embree | numpy, got {engine!r}")
    if engine == "numpy" or (engine == "auto" and not has_embree()):
        return cast_boxes(origins, dirs, boxes)
    from trimesh import util
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    origins = np.asarray(origins, np.float64)
    dirs = np.asarray(dirs, np.float64)
    if unit is None:
        du = util.unitize(np.array(dirs, dtype=np.float64))
        du32 = du.astype(np.float32)
    else:
        du, du32 = unit
    if origins.shape != du.shape:
        raise ValueError("Ray origin and direction don't match!")
    mesh, _, face_box = boxes_mesh(boxes, np.zeros(len(boxes), np.int64))
    wrap = RayMeshIntersector(mesh)._scene
    query = wrap.scene.run(((origins - wrap.origin) * wrap.scale).astype(np.float32), du32)
    n = len(origins)
    t = np.full(n, np.inf)
    b = np.full(n, -1, np.int64)
    nrm = np.zeros((n, 3))
    rays = np.empty(n, np.int64)
    diff, dsel = np.empty((n, 3)), np.empty((n, 3))
    m = _plane_hits(np.ascontiguousarray(query), np.ascontiguousarray(origins), np.ascontiguousarray(du),
                    np.ascontiguousarray(dirs), np.ascontiguousarray(mesh.vertices, np.float64),
                    np.ascontiguousarray(mesh.faces, np.int64), np.ascontiguousarray(mesh.face_normals, np.float64),
                    face_box, rays, diff, dsel, b, nrm)
    t[rays[:m]] = np.einsum("ij,ij->i", diff[:m], dsel[:m])
    return t, b, nrm


@numba.njit(cache=True, nogil=True)
def _plane_hits(query, origins, unit, dirs, vertices, faces, normals, face_box, rays, diff, dsel, box, nrm):
    """Where each ray meets the plane of the triangle embree hit: trimesh's ``planes_lines``, one pass.

    For ray ``r`` hitting face ``f`` (``query[r] >= 0``), with ``u`` its unit direction, ``o`` its
    origin, ``p`` the face's first vertex and ``n`` its normal: ``den = u·n`` and ``num = (p − o)·n``
    (each ``((0 + x0 y0) + x1 y1) + x2 y2``, the order of trimesh's ``diagonal_dot``, a BLAS
    ``gemv`` with ones; for a box mesh two of the three products are ±0, so every order is
    exact), the ray is dropped unless ``|den| > 1e-5``, ``loc = u · (num / den) + o`` (two roundings,
    as numpy's multiply then add). Writes the kept rays' ``r`` (ascending), ``loc − o`` and ``dirs[r]``
    to rows ``0..m−1`` of ``rays``, ``diff``, ``dsel``, and ``box[r] = face_box[f]``, ``nrm[r] = n``;
    returns ``m``. The distance ``einsum("ij,ij->i", diff, dsel)`` stays in numpy (its summation
    order is numpy's own).
    """
    m = 0
    for r in range(query.shape[0]):
        f = query[r]
        if f < 0:
            continue
        n0, n1, n2 = normals[f, 0], normals[f, 1], normals[f, 2]
        u0, u1, u2 = unit[r, 0], unit[r, 1], unit[r, 2]
        den = ((0.0 + u0 * n0) + u1 * n1) + u2 * n2
        if not abs(den) > 1e-5:
            continue
        o0, o1, o2 = origins[r, 0], origins[r, 1], origins[r, 2]
        v = faces[f, 0]
        num = ((0.0 + (vertices[v, 0] - o0) * n0) + (vertices[v, 1] - o1) * n1) + (vertices[v, 2] - o2) * n2
        dist = num / den
        diff[m, 0] = (u0 * dist + o0) - o0
        diff[m, 1] = (u1 * dist + o1) - o1
        diff[m, 2] = (u2 * dist + o2) - o2
        dsel[m, 0], dsel[m, 1], dsel[m, 2] = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        rays[m] = r
        box[r] = face_box[f]
        nrm[r, 0], nrm[r, 1], nrm[r, 2] = n0, n1, n2
        m += 1
    return m


#: rays of recently rendered cameras (:func:`_view_rays`), newest last.
_RAYS: dict = {}
_RAYS_KEEP = 4
#: pixel selections kept per camera.
_SELECTIONS_KEEP = 2


def _view_rays(K, cam_to_world, width: int, height: int, pixels=None):
    """:func:`pixel_rays` of a camera with trimesh's unitised directions (f64 and f32), cached.

    Every sample of a view renders through the same camera (and the outpainter through the same
    pixels): the arrays are computed once per camera (keyed by the bytes of ``K`` and
    ``cam_to_world`` and the size) and per ``pixels`` mask, and returned read-only.

    Returns:
      ``(sel, origins, dirs, zscale, unit f64, unit f32)``: ``sel`` i64[R] the flat pixel index of
      each row (None with ``pixels=None``: every pixel, row-major), then the rows of those pixels.
    """
    from trimesh import util

    K, c2w = np.asarray(K), np.asarray(cam_to_world)
    key = (K.dtype.str, K.shape, K.tobytes(), c2w.dtype.str, c2w.shape, c2w.tobytes(), int(width), int(height))
    entry = _RAYS.pop(key, None)
    if entry is None:
        o, d, zs = pixel_rays(K, c2w, width, height)
        du = util.unitize(np.array(d, dtype=np.float64))
        full = (None, o, d, zs, du, du.astype(np.float32))
        for a in full[1:]:
            a.setflags(write=False)
        entry = (full, {})
        while len(_RAYS) >= _RAYS_KEEP:
            _RAYS.pop(next(iter(_RAYS)))
    _RAYS[key] = entry
    full, selections = entry
    if pixels is None:
        return full
    mkey = np.packbits(pixels.reshape(-1)).tobytes()
    got = selections.pop(mkey, None)
    if got is None:
        sel = np.flatnonzero(pixels.reshape(-1))
        got = (sel,) + tuple(np.take(a, sel, axis=0) for a in full[1:])
        for a in got:
            a.setflags(write=False)
        while len(selections) >= _SELECTIONS_KEEP:
            selections.pop(next(iter(selections)))
    selections[mkey] = got
    return got


def render(boxes, labels, K, cam_to_world, width: int, height: int, *, rng: np.random.Generator,
           tints=None, engine: str = "auto", pixels=None):
    """Renders RGB, z-depth and label images of a box scene.

    Args:
      boxes: f[B 6] scene boxes (m); labels: int[B] vocabulary labels.
      K: f[3 3]; cam_to_world: f[4 4] (module docstring).
      rng: numpy Generator for the texture noise.
      tints: optional f[B 3] multiplicative colour per box (instance variation).
      pixels: optional bool[H W]: cast only these pixels; the others come back as no hit (rgb 0,
        depth 0, label −1, hit 0). The noise is drawn for every pixel either way (the same draw
        from ``rng``), and each pixel's values depend on its own ray only, so the cast pixels are
        the same as in a full render.

    Returns:
      ``(rgb u8[H W 3], depth f32[H W] m (0 = no hit), label i8[H W] (−1 = no hit),
      hit f32[H W 3] world hit points (0 where none))``.
    """
    if pixels is not None:
        pixels = np.asarray(pixels)
        if pixels.shape != (height, width) or pixels.dtype != bool:
            raise ValueError(f"pixels: expected bool[{height} {width}], got {pixels.dtype} {pixels.shape}")
    n = int(height) * int(width)
    sel, o, d, zs, du, du32 = _view_rays(K, cam_to_world, width, height, pixels)
    t, b, nrm = _cast(o, d, boxes, engine=engine, unit=(du, du32))
    # Per pixel the full-image expressions (same operations, same order), evaluated on the hit
    # pixels only: a missed pixel is 0 / −1 in every output whatever its ray. The elementwise
    # arithmetic runs in two compiled passes around numpy's sin (_hit_shading, _compose).
    ok = np.flatnonzero(b >= 0)
    bh = b[ok]
    lab_h = np.asarray(labels)[bh]
    base = COLOURS[np.maximum(lab_h, 0)]
    if tints is not None:
        base = base * np.asarray(tints)[bh]
    hit_h, shade = np.empty((len(ok), 3)), np.empty(len(ok))
    _hit_shading(ok, o, d, t, nrm, LIGHT, hit_h, shade)
    texture = 1.0 + 0.06 * np.sin(23.0 * hit_h[:, 0]) * np.sin(23.0 * hit_h[:, 1]) * np.sin(23.0 * hit_h[:, 2])
    noise = rng.normal(0.0, 0.025, size=(n, 3))
    px = ok if pixels is None else sel[ok]
    rgb = np.zeros((n, 3), np.uint8)
    depth = np.zeros(n, np.float32)
    lab = np.full(n, -1, np.int8)
    hit = np.zeros((n, 3), np.float32)
    _compose(ok, px, np.ascontiguousarray(base, np.float64), shade, texture, noise, t, zs,
             np.ascontiguousarray(lab_h, np.int64), hit_h, rgb, depth, lab, hit)
    shape = (height, width)
    return rgb.reshape(*shape, 3), depth.reshape(shape), lab.reshape(shape), hit.reshape(*shape, 3)


@numba.njit(cache=True, nogil=True)
def _hit_shading(ok, o, d, t, nrm, light, hit, shade):
    """For the hit rows ``r = ok[j]``: ``hit[j] = o[r] + d[r] * t[r]`` and
    ``shade[j] = 0.45 + 0.55 |nrm[r] · light|`` (numpy's ``nrm @ LIGHT``, a BLAS gemv summing
    ``((0 + x0 y0) + x1 y1) + x2 y2``; box normals have two ±0 components, so any order is exact)."""
    for j in range(ok.shape[0]):
        r = ok[j]
        tr = t[r]
        for c in range(3):
            hit[j, c] = o[r, c] + d[r, c] * tr
        dot = ((0.0 + nrm[r, 0] * light[0]) + nrm[r, 1] * light[1]) + nrm[r, 2] * light[2]
        shade[j] = 0.45 + 0.55 * abs(dot)


@numba.njit(cache=True, nogil=True)
def _compose(ok, px, base, shade, texture, noise, t, zs, lab_h, hit_h, rgb, depth, lab, hit):
    """Writes pixel ``p = px[j]`` of hit row ``r = ok[j]``: ``rgb = round(255 clip(base (shade texture)
    + noise[p], 0, 1))`` (round half to even, as numpy's ``round``), ``depth = f32(t[r] zs[r])``,
    ``lab = i8(lab_h)``, ``hit = f32(hit_h)`` — render's numpy expressions, each rounding the same."""
    for j in range(ok.shape[0]):
        r, p = ok[j], px[j]
        st = shade[j] * texture[j]
        for c in range(3):
            v = min(max(base[j, c] * st + noise[p, c], 0.0), 1.0)
            rgb[p, c] = np.uint8(np.rint(v * 255.0))
            hit[p, c] = np.float32(hit_h[j, c])
        depth[p] = np.float32(t[r] * zs[r])
        lab[p] = np.int8(lab_h[j])


def polygon_hits_rect(poly2d, rect) -> bool:
    """Whether the convex hull of 2D points intersects an axis-aligned rectangle
    ``(u0, v0, u1, v1)`` (separating-axis test, touching counts)."""
    from scipy.spatial import ConvexHull

    p = np.asarray(poly2d, np.float64)
    u0, v0, u1, v1 = rect
    if p[:, 0].max() < u0 or p[:, 0].min() > u1 or p[:, 1].max() < v0 or p[:, 1].min() > v1:
        return False
    try:
        hull = p[ConvexHull(p).vertices]
    except Exception:  # degenerate (collinear) hull: the AABB test above is exact enough
        return True
    corners = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    for a, b in zip(hull, np.roll(hull, -1, 0)):
        n = np.array([b[1] - a[1], a[0] - b[0]])
        if (corners @ n).min() > (hull @ n).max() + 1e-9 or (corners @ n).max() < (hull @ n).min() - 1e-9:
            return False
    return True


def box_corners(box) -> np.ndarray:
    """f64[8 3] corners of an AABB ``f[6]``."""
    b = np.asarray(box, np.float64)
    return np.array([[b[i], b[j], b[k]] for i in (0, 3) for j in (1, 4) for k in (2, 5)])


__all__ = ["matterport_intrinsics", "look_pose", "project", "pixel_rays", "boxes_mesh", "cast", "cast_boxes",
           "render", "polygon_hits_rect", "box_corners", "COLOURS", "has_embree"]
