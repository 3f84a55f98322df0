"""From a parsed house and its region meshes to what the benchmark needs.

Per region (paper, appendix "Dataset Structure" and "Evaluation mesh and
search-volume preparation"): a labelled point cloud sampled from the region
mesh (per-face raw category → our vocabulary), the AABBs of the objects of the
ten classes (from the ``.house`` oriented boxes), the door portals, and a
convex, floor-aligned :class:`mdjax.tasks.SearchVolume` from the region's floor
polygon and height. :func:`build_tasks` turns a house into core-format tasks
(one per object instance of a target class in a region of one of the five room
types). What MatterDoor adds on top — doorway crops, completion sides,
visibility splits, the target room chosen by a camera ray — needs the images
and annotations and is not built here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from mdjax.matterport.house import House, Object, Portal
from mdjax.matterport.labels import embedded_labels, label_lookup, label_of, map_ids
from mdjax.matterport.ply import RegionMesh
from mdjax.tasks import SearchVolume, Task
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary


def face_objects(mesh: RegionMesh, house: House, *, region: int | None = None,
                 convention: str = "auto") -> tuple[np.ndarray, str]:
    """i32[F] the ``.house`` object index of each face through its segment id, and the id convention used.

    The per-face ``material_id`` (:attr:`RegionMesh.segment_ids`) names a segment; the
    ``E`` record with that id gives the object (habitat-sim builds its semantic mesh this way:
    ``Mp3dInstanceMeshData::saveSemMeshPLY`` maps ``materialId`` through the house's segment →
    object table). House ids are ``region * 1e6 + local id``
    (:data:`mdjax.matterport.house.SEGMENT_ID_STRIDE`).

    Args:
      mesh: a house or region mesh.
      house: the parsed ``.house``.
      region: the region a region mesh belongs to (needed for the ``"region"`` convention).
      convention: ``"house"`` (material ids are ``E`` ids), ``"region"`` (material ids are
        local, ``E`` id = ``region * 1e6 + material id``) or ``"auto"`` (the one that resolves
        more faces; ``"house"`` on a tie).

    Returns:
      ``(object index per face, -1 where unresolved or no object; the convention used)``.
    """
    from mdjax.matterport.house import SEGMENT_ID_STRIDE

    if convention not in ("auto", "house", "region"):
        raise ValueError(f"face_objects.convention: expected 'auto', 'house' or 'region', got {convention!r}")
    if convention == "region" and region is None:
        raise ValueError("face_objects.region: the 'region' convention needs the region index, got None")
    table = house.segment_objects
    ids = np.asarray(mesh.segment_ids, np.int64)

    def resolve(offset):
        keys = np.where(ids >= 0, ids + offset, -1)
        return np.array([table.get(int(k), -1) if k >= 0 else -1 for k in keys], np.int32), \
            int(sum(int(k) in table for k in keys if k >= 0))

    by_house, n_house = resolve(0)
    if convention == "house" or (convention == "auto" and region is None):
        return by_house, "house"
    by_region, n_region = resolve(int(region) * SEGMENT_ID_STRIDE)
    if convention == "region" or n_region > n_house:
        return by_region, "region"
    return by_house, "house"


def face_labels(mesh: RegionMesh, *, house: House | None = None, mapping: Mapping[int, int] | None = None,
                source: str = "category", vocab: Vocabulary = DEFAULT_VOCAB, region: int | None = None) -> np.ndarray:
    """i32[F] our label per face.

    Args:
      mesh: the region mesh.
      house: needed for ``source="object"``.
      mapping: ``{raw category id: label}`` for ``source="category"``
        (default: the shipped table; pass ``load_category_mapping(p).labels()``
        to use a tsv read at runtime).
      source: ``"category"`` maps the per-face ``category_id`` as a
        ``category_mapping.tsv`` index (what the documentation says);
        ``"house_category"`` reads it as an index into the house's ``C``
        records instead; ``"object"`` follows the per-face object id into the
        house's ``O`` and ``C`` records; ``"segment"`` follows the per-face
        segment id through the ``E`` records to the object (habitat-sim's
        route, :func:`face_objects`). Comparing them on real data shows
        which convention a file follows (:func:`label_agreement`).
      region: the mesh's region index (``source="segment"`` on region meshes).
    """
    if source == "category":
        lut = label_lookup(mapping if mapping is not None else embedded_labels(vocab=vocab), vocab=vocab)
        return map_ids(mesh.category_ids, lut, other=vocab.other)
    if source in ("object", "house_category", "segment"):
        if house is None:
            raise ValueError(f"face_labels: source={source!r} needs the house")
        if source == "segment":
            lut = np.array([object_label(house, o, vocab=vocab) for o in house.objects] + [vocab.other], np.int32)
            obj, _ = face_objects(mesh, house, region=region)
            return lut[obj]  # -1 → the appended "other"
        if source == "object":
            lut = np.array([object_label(house, o, vocab=vocab) for o in house.objects], np.int32)
            return map_ids(mesh.object_ids, lut, other=vocab.other)
        lut = np.array([label_of(c.mapping_name, c.mpcat40_name, vocab=vocab) for c in house.categories], np.int32)
        return map_ids(mesh.category_ids, lut, other=vocab.other)
    raise ValueError(f"face_labels.source: expected 'category', 'house_category', 'object' or 'segment', "
                     f"got {source!r}")


def label_agreement(mesh: RegionMesh, house: House, *, mapping: Mapping[int, int] | None = None,
                    vocab: Vocabulary = DEFAULT_VOCAB) -> dict[str, float]:
    """Area-weighted fraction of object faces whose ``source="object"`` label equals each other source's.

    Returns:
      ``{"category": f, "house_category": g}``; NaN when no face has an object id.
    """
    ref = face_labels(mesh, house=house, source="object", vocab=vocab)
    w = mesh.face_areas() * ((mesh.object_ids >= 0) & (mesh.object_ids < len(house.objects)))
    out = {}
    for src in ("category", "house_category"):
        lab = face_labels(mesh, house=house, mapping=mapping, source=src, vocab=vocab)
        out[src] = float((w * (lab == ref)).sum() / w.sum()) if w.sum() > 0 else float("nan")
    return out


def object_id_agreement(mesh: RegionMesh, house: House, *, region: int | None = None) -> dict:
    """Which id indexes the ``.house`` objects per face: ``face_segment`` directly, or the segment route.

    Returns:
      ``{"convention": the segment id convention of :func:`face_objects`, "resolved": area fraction of
      faces whose segment id names an ``E`` record, "object_id_equal": area fraction of those faces
      whose per-face object id (``segment_id`` / ``face_segment``) equals the ``E`` record's object
      index}`` (NaN when nothing resolves). A value near 1 says the per-face object id is the house
      object index; near 0 says it is a region-local instance id and only the segment route reaches
      the house objects.
    """
    obj, conv = face_objects(mesh, house, region=region)
    area = mesh.face_areas()
    ok = obj >= 0
    total = area.sum()
    res = float(area[ok].sum() / total) if total > 0 else float("nan")
    eq = float(area[ok & (mesh.object_ids == obj)].sum() / area[ok].sum()) if area[ok].sum() > 0 else float("nan")
    return {"convention": conv, "resolved": res, "object_id_equal": eq}


def object_label(house: House, obj: Object, *, vocab: Vocabulary = DEFAULT_VOCAB) -> int:
    """Our label of a ``.house`` object (through its ``C`` record; no category → other)."""
    cat = house.object_category(obj)
    if cat is None:
        return vocab.other
    return label_of(cat.mapping_name, cat.mpcat40_name, vocab=vocab)


def sample_surface(mesh: RegionMesh, labels: np.ndarray, num_points: int, *, seed: int = 0) -> np.ndarray:
    """f32[P 4] points sampled uniformly by area on the mesh, with the face label last.

    Faces are drawn with probability ∝ area, points uniformly inside each
    triangle (``u, v`` reflected into the triangle). Seeded and deterministic.
    """
    labels = np.asarray(labels)
    if labels.shape != (len(mesh.faces),):
        raise ValueError(f"sample_surface.labels: expected shape ({len(mesh.faces)},), got {labels.shape}")
    if num_points < 0:
        raise ValueError(f"sample_surface.num_points: expected >= 0, got {num_points}")
    area = mesh.face_areas()
    total = area.sum()
    if num_points == 0 or total <= 0:
        return np.zeros((0, 4), np.float32)
    rng = np.random.default_rng(seed)
    f = rng.choice(len(area), size=num_points, p=area / total)
    uv = rng.random((num_points, 2))
    flip = uv.sum(1) > 1
    uv[flip] = 1 - uv[flip]
    t = mesh.vertices.astype(np.float64)[mesh.faces[f]]
    xyz = t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])
    return np.concatenate([xyz, labels[f, None]], 1).astype(np.float32)


def region_volume(house: House, region: int) -> SearchVolume:
    """The region's prism as a convex search volume.

    The floor polygon is the convex hull of the region's surface vertices
    (the region's bbox footprint when it has fewer than 3); z runs from the
    lowest of those vertices (bbox zlo without them) to that plus the region
    ``height`` (bbox zhi when the height is not positive).
    """
    from scipy.spatial import ConvexHull, QhullError

    reg = house.regions[region]
    poly = house.floor_polygon(region)
    xy = poly[:, :2]
    hull = None
    if len(xy) >= 3:
        try:
            h = ConvexHull(xy)
            hull = xy[h.vertices]  # counter-clockwise in 2-D
        except QhullError:  # collinear or duplicate points
            hull = None
    if hull is None:
        x0, y0, _, x1, y1, _ = reg.bbox
        hull = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)
    z0 = float(poly[:, 2].min()) if len(poly) else float(reg.bbox[2])
    z1 = z0 + reg.height if reg.height > 0 else float(reg.bbox[5])
    return SearchVolume.parse({"polygon": hull.tolist(), "z": [z0, max(z1, z0)]},
                              field=f"{house.path}: region {region} volume")


def clip_volume(volume: SearchVolume, point, normal) -> SearchVolume:
    """The part of a convex volume on the side ``n · (x − p) ≥ 0`` of a vertical plane.

    Args:
      volume: the convex search volume.
      point: f64[2] a point of the plane (x, y).
      normal: f64[2] the plane normal pointing into the kept side.

    Raises:
      ValueError: when less than a sliver (zero area) is left.
    """
    p, n = np.asarray(point, np.float64), np.asarray(normal, np.float64)
    poly = volume.polygon.astype(np.float64)
    d = (poly - p) @ n
    out = []
    for i in range(len(poly)):  # Sutherland–Hodgman against one half-plane
        j = (i + 1) % len(poly)
        if d[i] >= 0:
            out.append(poly[i])
        if (d[i] >= 0) != (d[j] >= 0):
            t = d[i] / (d[i] - d[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    if len(out) < 3:
        raise ValueError(f"clip_volume: expected the plane through {p.tolist()} with normal {n.tolist()} to keep "
                         f"part of the volume, got nothing")
    return SearchVolume.parse({"polygon": np.asarray(out).tolist(), "z": volume.z.tolist()}, field="clip_volume")


@dataclasses.dataclass(frozen=True)
class Door:
    """A portal as a door: centre, horizontal opening width, height, unit direction along the opening."""

    portal: int
    center: np.ndarray  # f64[3]
    width: float
    height: float
    along: np.ndarray  # f64[2] unit, along the opening (x, y)
    regions: tuple[int, int]


def portal_door(portal: Portal) -> Door:
    """The door of a portal from its box.

    The box stores the opening's span (two corners); a portal is a vertical
    planar opening, so its width is the longer horizontal side of the box (the
    diagonal when both sides are long, i.e. a door not aligned with an axis —
    whose orientation the box alone leaves ambiguous; we take the lo→hi
    diagonal).
    """
    lo, hi = portal.bbox[:3], portal.bbox[3:]
    d = hi[:2] - lo[:2]
    width = float(np.hypot(*d))
    along = d / width if width > 0 else np.array([1.0, 0.0])
    return Door(portal=portal.index, center=(lo + hi) / 2, width=width, height=float(hi[2] - lo[2]), along=along,
                regions=(portal.region0, portal.region1))


def door_start(door: Door, volume: SearchVolume, *, distance: float = 1.0) -> np.ndarray:
    """f32[3] a robot start ``(x, y, θ)``: ``distance`` m outside the door, facing into the volume."""
    n = np.array([-door.along[1], door.along[0]])
    inward = volume.centroid[:2] - door.center[:2]
    if n @ inward < 0:
        n = -n
    xy = door.center[:2] - distance * n
    return np.array([xy[0], xy[1], np.arctan2(n[1], n[0])], np.float32)


def region_objects(house: House, region: int, *,
                   vocab: Vocabulary = DEFAULT_VOCAB) -> list[tuple[int, int, np.ndarray]]:
    """``[(object index, our label, f64[6] AABB)]`` of the region's objects, file order."""
    return [(o.index, object_label(house, o, vocab=vocab), o.aabb()) for o in house.objects if o.region == region]


def build_tasks(house: House, meshes: Mapping[int, RegionMesh], *, points_per_region: int = 50_000,
                seed: int = 0, mapping: Mapping[int, int] | None = None, vocab: Vocabulary = DEFAULT_VOCAB,
                rooms: Sequence[str] | None = None, start_distance: float = 1.0,
                house_id: str | None = None) -> tuple[list[Task], dict[str, np.ndarray]]:
    """Core-format tasks of a house: one per target-class object instance per room.

    Args:
      house: the parsed ``.house``.
      meshes: ``{region index: RegionMesh}``; regions without a mesh get no GT cloud.
      points_per_region: GT cloud size per region.
      mapping: raw category id → label for the mesh faces (default shipped table).
      rooms: room types to keep (default all five).
      house_id: prefix of task ids (default the house name).

    Returns:
      ``(tasks, clouds)``: tasks with ``gt_points_path`` ``gt/<house>_r<k>.npy``
      set where a mesh exists, and ``{that path: f32[P 4] cloud}``. Box 0 of a
      task is its instance; the other boxes are the region's other instances of
      the class. The start is ``start_distance`` outside the region's first
      portal (None without portals).
    """
    hid = house_id or house.name or "house"
    rooms = tuple(rooms) if rooms is not None else None
    tasks, clouds = [], {}
    for reg in house.regions:
        room = reg.room_type
        if room is None or (rooms is not None and room not in rooms):
            continue
        objs = [(i, lab, box) for i, lab, box in region_objects(house, reg.index, vocab=vocab)
                if lab in vocab.object_labels]
        if not objs:
            continue
        volume = region_volume(house, reg.index)
        portals = house.region_portals(reg.index)
        start = door_start(portal_door(portals[0]), volume, distance=start_distance) if portals else None
        gt_path, gt_points = None, None
        if reg.index in meshes:
            mesh = meshes[reg.index]
            gt_path = f"gt/{hid}_r{reg.index}.npy"
            gt_points = sample_surface(mesh, face_labels(mesh, mapping=mapping, vocab=vocab), points_per_region,
                                       seed=seed + reg.index)
            clouds[gt_path] = gt_points
        for i, lab, box in objs:
            same = [b for j, lb, b in objs if lb == lab and j != i]
            boxes = np.stack([box, *same]).astype(np.float32)
            tasks.append(Task(task_id=f"{hid}_r{reg.index}_o{i}", room=room, object=vocab.names[lab], label=lab,
                              gt_boxes=boxes, gt_points=gt_points, score_region=volume.bounds,
                              search_volume=volume, start=start, gt_points_path=gt_path,
                              context=f"{hid}_r{reg.index}"))
    return tasks, clouds


def read_region_meshes(ply_dir, house: House, *, pattern: str = "region{index}.ply",
                       progress: bool = False) -> dict[int, RegionMesh]:
    """``{region index: RegionMesh}`` for every region whose ``ply_dir/region<k>.ply`` exists."""
    from pathlib import Path

    from tqdm import tqdm

    from mdjax.matterport.ply import read_ply

    ply_dir = Path(ply_dir)
    if not ply_dir.is_dir():
        raise ValueError(f"ply directory: expected an existing directory, got {ply_dir}")
    out = {}
    for reg in tqdm(house.regions, desc="region meshes", disable=not progress):
        p = ply_dir / pattern.format(index=reg.index)
        if p.is_file():
            out[reg.index] = read_ply(p)
    return out


def oracle_worlds(tasks: Sequence[Task], clouds: Mapping[str, np.ndarray], *, pad: int = -1) -> np.ndarray:
    """f32[T 1 M 4] one world per task, its GT cloud, padded with label ``pad`` rows at the origin."""
    missing = [t.task_id for t in tasks if t.gt_points_path not in clouds]
    if missing:
        raise ValueError(f"oracle_worlds: expected a GT cloud for every task, missing for {missing[:5]}")
    m = max(len(clouds[t.gt_points_path]) for t in tasks)
    out = np.zeros((len(tasks), 1, m, 4), np.float32)
    out[..., 3] = pad
    for i, t in enumerate(tasks):
        c = clouds[t.gt_points_path]
        out[i, 0, : len(c)] = c
    return out


def write_tasks_and_clouds(out, tasks: Sequence[Task], clouds: Mapping[str, np.ndarray], *,
                           worlds: str | None = None, vocab: Vocabulary = DEFAULT_VOCAB) -> dict:
    """Writes ``out`` (tasks JSON Lines), the GT clouds beside it and optionally the oracle worlds ``.npz``.

    Returns:
      ``{"tasks", "clouds", "worlds"}`` counts and paths.
    """
    from pathlib import Path

    from mdjax.io import atomic_path, save_worlds
    from mdjax.tasks import write_tasks

    if not tasks:
        raise ValueError("write_tasks_and_clouds: expected at least one task, got none "
                         "(no region of the five room types holds an object of the ten classes)")
    out = Path(out)
    for rel, pts in clouds.items():
        with atomic_path(out.parent / rel, suffix=".npy") as tmp:
            np.save(tmp, np.asarray(pts, np.float32))
    write_tasks(out, tasks)
    info = {"tasks": len(tasks), "clouds": len(clouds), "out": str(out), "worlds": None}
    if worlds is not None:
        save_worlds(worlds, oracle_worlds(tasks, clouds, pad=vocab.pad), task_ids=[t.task_id for t in tasks])
        info["worlds"] = str(worlds)
    return info
