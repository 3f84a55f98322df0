"""SynthDoor: a procedural doorway benchmark built by MatterDoor's dataset rules.

A *context* is one house view: a target room of one of the five types seen
from a corridor through a doorway; the completion side (left/right) is the
side of the doorway where most of the room lies, hidden from the camera.
Each context yields 10 queries (one per class) with GT presence and the room
plausibility π(o | r), and one task per GT-present instance.

Everything is seeded and deterministic: context ``i`` of a benchmark with
seed ``s`` draws from ``numpy.random.default_rng(SeedSequence([s, i]))``, so
contexts do not depend on how many others are generated. Room types follow
MatterDoor's mix (:func:`room_schedule`: bathroom 4 %, bedroom 25 %, kitchen
18 %, living room 37 %, office 16 %; paper appendix table
``tab:app_room_generation_accounting``, contexts = queries / 10), allocated
by largest remainder and shuffled with a seeded permutation.

``synthdoor-3`` (the paper's rules; what moved from ``synthdoor-2``):

* an instance whose projected 2-D box lies more than 50 % inside the crop
  (:func:`crop_fraction` > :data:`MAX_CROP_FRACTION`) is not a task (paper,
  "Scene--Object Pairs": such targets are mostly visible); it stays in the
  room and counts in the query's ``visible_instances``; a query is GT-present
  when at least one instance of its class is a task;
* object presence ``α_r π(o | r)`` (:func:`.prior.presence_probabilities`):
  MatterDoor's GT-present queries per context (bathroom 1.25, bedroom 1.24,
  kitchen 2.28, living room 1.16, office 1.50; same table) instead of π,
  which gave 2.2–4.7 present classes per context;
* room areas, aspect ratios and L-shaped rooms from the ProcTHOR house and
  the Rent3D++ plan (:mod:`.layout`), up to 40 m² (was 4–30 m² boxes);
* the robot starts in the doorway (:data:`START_IN_DOOR`: on the opening's
  centre line, in the middle of the wall's thickness, facing in), not
  0.35 m inside; the search footprint is the room rectangle extended by
  the doorway opening (its convex hull), so the start lies in it;
* 10 queries per context (one per class) as before; instances per
  GT-present query follow from the layout (chairs 1–4).

**The generator's parameters are fixed.** Every number (room, door,
furniture sizes in :mod:`.layout`, the prior in :mod:`.prior`, camera ranges
below) was set from the cited references before any sampler or baseline was
scored, and none may be tuned to make a sampler win.

Camera (:data:`CAMERA`): height 1.38–1.54 m above the floor (the paper's
MatterDoor camera heights, appendix "Floor estimation"); 2.2–3.2 m outside
the door plane, within ±0.3 m of the doorway's centre line, aimed at the
doorway (±4° heading noise) and pitched 4–12° down. The distance was chosen
so that the doorway fills roughly 10–50 % of the image, the range the
MatterDoor crop rule accepts (SPEC §6); Matterport-like intrinsics
(:func:`.render.matterport_intrinsics`), 320 × 256 px by default.

Per context, in the frame of :mod:`.layout`:

* ``crop``: ``[u0, v0, u1, v1]`` (pixels, u1/v1 exclusive) — the image box of
  the doorway opening (both faces of the wall), clipped to the image;
* ``hidden_polygon``: the room's floor part beyond the ray from the camera
  through the doorway's jamb on the completion side (CCW, convex) — what the
  doorway view cannot see on that side;
* ``search_volume``: the convex hull of the room interior (rectangle, inset
  0.02 m) and the doorway opening ``[x0, x1] × [−t, 0]``, × ``[0, H]``;
* ``start``: the robot start in the doorway (:data:`START_IN_DOOR`), facing in (+y);
* ``crop_fractions`` per instance: the share of its projected 2-D box inside
  the crop (:func:`crop_fraction`);
* ``split`` per instance: ``partially_in_crop`` when the convex hull of its
  AABB's projected corners meets the crop box, else ``not_in_crop``
  (occlusion ignored, as in the paper's "GT box projected into the crop");
* the GT room cloud: points sampled area-uniformly on the room's structure
  meshes (floor, walls, ceiling; :data:`GT_DENSITY` per m²) and kept inside
  the room's closed interior (door reveal and outer faces dropped), plus every
  furniture part's surface on a regular grid (:data:`GT_PART_SPACING`,
  corners included — :func:`mdjax.baselines.render_box`), so that each GT
  instance is one connected component under the 0.10 m instance voxel whose
  AABB is exactly its GT box (the GT oracle then scores d = 0 and energy 0);
  labelled by the mesh they lie on;
* the visible observed cloud: the world hit points of the crop's pixels that
  lie in the room (door reveal included), labelled from the label image,
  deduplicated on a 0.05 m voxel grid — perfect depth, the best a perception
  stack could lift from the crop.

Files (:func:`write_benchmark`): ``tasks.jsonl`` (:mod:`mdjax.tasks`),
``queries.jsonl``, ``contexts.jsonl``, ``gt/<context>.npy`` f32[P 4],
``visible/<context>.npy`` f32[V 4], ``images/<context>.npz`` (``rgb``
u8[H W 3], ``depth`` f32[H W] z-depth m, ``label`` i8[H W]) and
``manifest.json``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from mdjax.baselines import render_box
from mdjax.io import atomic_path, atomic_write_text, write_json
from mdjax.synthdoor import layout as L
from mdjax.synthdoor import render as R
from mdjax.synthdoor.prior import MATTERDOOR_SOURCE, PRIOR_SOURCE, prior_matrix
from mdjax.tasks import ROOMS, SearchVolume, Task, write_tasks
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB

GENERATOR_VERSION = "synthdoor-3"

#: Camera placement ranges (module docstring).
CAMERA = {"height": (1.38, 1.54), "distance": (2.2, 3.2), "lateral": 0.3, "yaw_noise_deg": 4.0,
          "pitch_deg": (-12.0, -4.0)}
GT_DENSITY = 120.0       # GT cloud points per m² of structure surface (floor, walls, ceiling)
GT_PART_SPACING = 0.08   # GT furniture parts: regular surface grid, corners included (< the 0.10 m instance voxel)
VISIBLE_VOXEL = 0.05     # dedup voxel of the observed cloud (m)
#: Robot start: on the doorway's centre line at this fraction of the wall thickness from the
#: room side (0.5: the middle of the opening), facing into the room (the paper's setting).
START_IN_DOOR = 0.5
#: Instances more than this share of whose projected 2-D box lies inside the crop are not tasks.
MAX_CROP_FRACTION = 0.5
SPLITS = ("partially_in_crop", "not_in_crop")


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Render settings (array-free). The scene distribution itself is fixed (module docstring).

    Attributes:
      width: image width (pixels).
      height: image height (pixels).
      gt_density: GT cloud points per m².
      visible_voxel: observed-cloud dedup voxel (m).
      engine: ray caster: auto | embree | numpy (:func:`.render.cast`).
    """

    width: int = 320
    height: int = 256
    gt_density: float = GT_DENSITY
    visible_voxel: float = VISIBLE_VOXEL
    engine: str = "auto"

    def __post_init__(self):
        for f in ("width", "height"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 16:
                raise ValueError(f"{f}: expected an int >= 16 pixels, got {getattr(self, f)!r}")
        for f in ("gt_density", "visible_voxel"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f}: expected > 0, got {getattr(self, f)!r}")


@dataclasses.dataclass(frozen=True)
class Context:
    """One generated doorway context (module docstring for every field).

    Attributes:
      context_id: id, e.g. ``c007``.
      room: room type; side: completion side.
      shell: the room shell; instances: all object instances (vocabulary and clutter).
      K: f64[3 3]; cam_to_world: f64[4 4] (OpenCV camera).
      crop: int[4] ``(u0, v0, u1, v1)``.
      rgb: u8[H W 3]; depth: f32[H W] m; label: i8[H W].
      visible: f32[V 4] observed cloud; gt_cloud: f32[P 4] GT room cloud.
      hidden_polygon: f64[Q 2] CCW; search_volume: SearchVolume; start: f32[3].
      splits: split per instance (same order as ``instances``).
    """

    context_id: str
    seed: list
    room: str
    side: str
    shell: L.Shell
    instances: list
    K: np.ndarray
    cam_to_world: np.ndarray
    crop: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    label: np.ndarray
    visible: np.ndarray
    gt_cloud: np.ndarray
    hidden_polygon: np.ndarray
    search_volume: SearchVolume
    start: np.ndarray
    splits: list
    crop_fractions: list = dataclasses.field(default_factory=list)


def clip_halfplane(poly: np.ndarray, a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Clips a convex polygon ``[P 2]`` to ``{x : (x − a)·n ≥ 0}`` (Sutherland–Hodgman)."""
    out = []
    s = (poly - a) @ n
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if s[i] >= 0:
            out.append(poly[i])
        if (s[i] >= 0) != (s[j] >= 0):
            t = s[i] / (s[i] - s[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out, np.float64).reshape(-1, 2)


def hidden_polygon(shell: L.Shell, side: str, cam_xy) -> np.ndarray:
    """The room part beyond the sight line through the completion-side jamb.

    Returns:
      f64[Q 2] convex CCW polygon (module docstring).
    """
    w, d = shell.width, shell.depth
    rect = np.array([[0, 0], [w, 0], [w, d], [0, d]], np.float64)
    jamb = np.array([shell.door[1] if side == "right" else shell.door[0], 0.0])
    ray = jamb - np.asarray(cam_xy, np.float64)
    n = np.array([ray[1], -ray[0]]) if side == "right" else np.array([-ray[1], ray[0]])  # points to the side
    return clip_halfplane(rect, jamb, n)


def door_crop(shell: L.Shell, K, cam_to_world, width: int, height: int) -> np.ndarray:
    """int[4] ``(u0, v0, u1, v1)``: image box of the doorway opening, clipped to the image."""
    x0, x1, dh = shell.door
    t = shell.thickness
    corners = np.array([[x, y, z] for x in (x0, x1) for y in (-t, 0.0) for z in (0.0, dh)])
    uv, z = R.project(corners, K, cam_to_world)
    if np.any(z <= 0):
        raise ValueError("camera: the doorway is (partly) behind the camera")
    u0, v0 = np.floor(uv.min(0)).astype(int)
    u1, v1 = np.ceil(uv.max(0)).astype(int)
    return np.array([max(u0, 0), max(v0, 0), min(u1, width), min(v1, height)], np.int64)


def visibility_split(box, K, cam_to_world, crop) -> str:
    """``partially_in_crop`` if the AABB's projected hull meets the crop box, else ``not_in_crop``."""
    uv, z = R.project(R.box_corners(box), K, cam_to_world)
    if np.all(z <= 0):
        return SPLITS[1]
    uv = uv[z > 0]
    return SPLITS[0] if R.polygon_hits_rect(uv, crop) else SPLITS[1]


def crop_fraction(box, K, cam_to_world, crop) -> float:
    """Share of the AABB's projected 2-D box (bounding rectangle of its corners in front of the
    camera, not clipped to the image) that lies inside the crop box; 0 when it is behind the camera."""
    uv, z = R.project(R.box_corners(box), K, cam_to_world)
    if np.all(z <= 0):
        return 0.0
    uv = uv[z > 0]
    u0, v0 = uv.min(0)
    u1, v1 = uv.max(0)
    area = (u1 - u0) * (v1 - v0)
    if area <= 0:
        return 0.0
    cu0, cv0, cu1, cv1 = (float(c) for c in crop)
    iw = max(0.0, min(u1, cu1) - max(u0, cu0))
    ih = max(0.0, min(v1, cv1) - max(v0, cv0))
    return float(iw * ih / area)


def search_polygon(shell: L.Shell, inset: float = 0.02) -> np.ndarray:
    """f64[Q 2] CCW convex hull of the room rectangle (inset) and the doorway opening."""
    from scipy.spatial import ConvexHull

    w, d, t = shell.width, shell.depth, shell.thickness
    x0, x1, _ = shell.door
    pts = np.array([[inset, inset], [w - inset, inset], [w - inset, d - inset], [inset, d - inset],
                    [x0, -t], [x1, -t], [x0, 0.0], [x1, 0.0]], np.float64)
    return pts[ConvexHull(pts).vertices]


def sample_cloud(boxes, labels, count: int, rng: np.random.Generator) -> np.ndarray:
    """Area-uniform labelled points on the faces of boxes (trimesh's surface sampler).

    Returns:
      f32[count 4] rows (x, y, z, label).
    """
    import trimesh

    mesh, face_label, _ = R.boxes_mesh(boxes, labels)
    xyz, face = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(2**31)))
    return np.c_[xyz, face_label[face]].astype(np.float32)


def voxel_dedup(points: np.ndarray, voxel: float) -> np.ndarray:
    """Keeps the first point per voxel (deterministic, order preserved)."""
    if len(points) == 0:
        return points
    key = np.floor(points[:, :3] / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return points[np.sort(first)]


def generate_context(index: int, *, seed: int = 0, room: str, side: str | None = None,
                     config: GeneratorConfig = GeneratorConfig()) -> Context:
    """Generates context ``index`` (deterministic in ``(seed, index)``).

    Args:
      index: context index (>= 0).
      seed: benchmark seed.
      room: room type (one of ``ROOMS``).
      side: completion side; None draws it.
      config: render settings.
    """
    if room not in ROOMS:
        raise ValueError(f"room: expected one of {ROOMS}, got {room!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    side = side or ("left", "right")[int(rng.integers(2))]
    shell = L.sample_shell(room, side, rng)
    instances = L.sample_layout(shell, room, rng, prior=prior_matrix())

    # camera outside the doorway
    x0, x1, _ = shell.door
    cx = 0.5 * (x0 + x1) + rng.uniform(-CAMERA["lateral"], CAMERA["lateral"])
    cy = -shell.thickness - rng.uniform(*CAMERA["distance"])
    cz = rng.uniform(*CAMERA["height"])
    aim = np.arctan2(0.5 * (x0 + x1) - cx, -cy)
    yaw = aim + np.deg2rad(rng.uniform(-CAMERA["yaw_noise_deg"], CAMERA["yaw_noise_deg"]))
    pitch = np.deg2rad(rng.uniform(*CAMERA["pitch_deg"]))
    pose = R.look_pose([cx, cy, cz], yaw, pitch)
    K = R.matterport_intrinsics(config.width, config.height)

    shell_b = L.shell_boxes(shell)
    boxes = [b for b, _, _ in shell_b] + [p for inst in instances for p in inst.parts]
    labels = [lab for _, lab, _ in shell_b] + [inst.label for inst in instances for _ in inst.parts]
    tints = [np.ones(3)] * len(shell_b)
    for inst in instances:
        tint = rng.uniform(0.85, 1.15, 3)
        tints += [tint] * len(inst.parts)
    boxes, labels, tints = np.array(boxes), np.array(labels), np.array(tints)
    rgb, depth, lab, hit = R.render(boxes, labels, K, pose, config.width, config.height, rng=rng, tints=tints,
                                    engine=config.engine)
    crop = door_crop(shell, K, pose, config.width, config.height)

    # visible observed cloud: crop pixels hitting the room (door reveal included)
    u0, v0, u1, v1 = crop
    ph, pl = hit[v0:v1, u0:u1].reshape(-1, 3), lab[v0:v1, u0:u1].reshape(-1)
    t, eps = shell.thickness, 1e-6
    inroom = ((pl >= 0) & (ph[:, 1] >= -t - eps) & (ph[:, 0] >= -t - eps) & (ph[:, 0] <= shell.width + t + eps)
              & (ph[:, 1] <= shell.depth + t + eps))
    visible = voxel_dedup(np.c_[ph[inroom], pl[inroom]].astype(np.float32), config.visible_voxel)

    # GT room cloud: structure sampled area-uniformly, furniture parts on a regular grid
    room_idx = [i for i, (_, _, role) in enumerate(shell_b) if role == "room"]
    rb, rl = boxes[room_idx], labels[room_idx]
    area = float(np.sum([2 * ((b[3] - b[0]) * (b[4] - b[1]) + (b[3] - b[0]) * (b[5] - b[2])
                              + (b[4] - b[1]) * (b[5] - b[2])) for b in rb]))
    cloud = sample_cloud(rb, rl, int(area * config.gt_density), rng)
    e = 1e-4
    keep = ((cloud[:, 0] >= -e) & (cloud[:, 0] <= shell.width + e) & (cloud[:, 1] >= -e)
            & (cloud[:, 1] <= shell.depth + e) & (cloud[:, 2] >= -e) & (cloud[:, 2] <= shell.height + e))
    cloud = cloud[keep]
    parts = [render_box(p, lab, spacing=GT_PART_SPACING)
             for p, lab in zip(boxes[len(shell_b):], labels[len(shell_b):])]
    cloud = np.concatenate([cloud] + parts).astype(np.float32)

    poly = search_polygon(shell).astype(np.float32)
    volume = SearchVolume(poly, np.array([0.0, shell.height], np.float32))
    start = np.array([0.5 * (x0 + x1), -START_IN_DOOR * shell.thickness, np.pi / 2], np.float32)
    splits = [visibility_split(inst.box, K, pose, crop) for inst in instances]
    fracs = [crop_fraction(inst.box, K, pose, crop) for inst in instances]
    return Context(context_id=f"c{index:03d}", seed=[int(seed), int(index)], room=room, side=side, shell=shell,
                   instances=instances, K=K, cam_to_world=pose, crop=crop, rgb=rgb, depth=depth, label=lab,
                   visible=visible, gt_cloud=cloud, hidden_polygon=hidden_polygon(shell, side, (cx, cy)),
                   search_volume=volume, start=start, splits=splits, crop_fractions=fracs)


def room_counts(num: int) -> dict[str, int]:
    """Contexts per room type for ``num`` contexts: MatterDoor's mix (:func:`.prior.room_mix`)
    by largest remainder (ties to the earlier room in ``ROOMS``)."""
    from mdjax.synthdoor.prior import room_mix

    share = room_mix() * num
    n = np.floor(share).astype(int)
    order = sorted(range(len(ROOMS)), key=lambda i: (-(share[i] - n[i]), i))
    for i in order[: num - int(n.sum())]:
        n[i] += 1
    return {r: int(k) for r, k in zip(ROOMS, n)}


def room_schedule(num: int, seed: int) -> list[str]:
    """Room type per context: a seeded permutation of the :func:`room_counts` list."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2**31 - 1]))
    rooms = [r for r, k in room_counts(num).items() for _ in range(k)]
    return [rooms[i] for i in rng.permutation(num)]


def is_task(ctx: Context, i: int) -> bool:
    """Whether instance ``i`` is a task: not more than :data:`MAX_CROP_FRACTION` inside the crop."""
    fr = ctx.crop_fractions[i] if ctx.crop_fractions else 0.0
    return fr <= MAX_CROP_FRACTION


def context_tasks(ctx: Context) -> list[Task]:
    """One task per instance of the ten classes that is not mostly inside the crop
    (:func:`is_task`; box 0 = the instance, then the class's other instances, all of them)."""
    tasks = []
    w, d, h = ctx.shell.width, ctx.shell.depth, ctx.shell.height
    region = np.array([0.0, 0.0, 0.0, w, d, h - 0.05], np.float32)  # Chamfer: the room below the ceiling
    for name in DEFAULT_CLASSES:
        idx = [i for i, inst in enumerate(ctx.instances) if inst.name == name]
        for k, i in enumerate(i for i in idx if is_task(ctx, i)):
            order = [i] + [j for j in idx if j != i]
            tasks.append(Task(task_id=f"{ctx.context_id}_{name}_{k}", room=ctx.room, object=name,
                              label=DEFAULT_VOCAB.label_of(name),
                              gt_boxes=np.array([ctx.instances[j].box for j in order], np.float32),
                              gt_points=ctx.gt_cloud, score_region=region, search_volume=ctx.search_volume,
                              split=ctx.splits[i], start=ctx.start, gt_points_path=f"gt/{ctx.context_id}.npy",
                              hidden_polygon=np.asarray(ctx.hidden_polygon, np.float32), context=ctx.context_id))
    return tasks


def context_queries(ctx: Context, tasks: list[Task]) -> list[dict]:
    """The 10 queries of a context: GT presence (a task exists), plausibility π(o | r), task ids,
    and ``visible_instances``: instances of the class not made tasks (mostly inside the crop)."""
    pi = prior_matrix()[:, ROOMS.index(ctx.room)]
    out = []
    for c, name in enumerate(DEFAULT_CLASSES):
        ids = [t.task_id for t in tasks if t.object == name]
        out.append({"query_id": f"{ctx.context_id}_{name}", "context": ctx.context_id, "room": ctx.room,
                    "side": ctx.side, "object": name, "gt_present": bool(ids), "plausibility": float(pi[c]),
                    "num_instances": len(ids), "task_ids": ids,
                    "visible_instances": sum(1 for i, inst in enumerate(ctx.instances)
                                             if inst.name == name and not is_task(ctx, i)),
                    "splits": [t.split for t in tasks if t.object == name]})
    return out


def context_record(ctx: Context) -> dict:
    """JSON-ready description of a context (geometry, camera, crop, instances, files)."""
    s = ctx.shell
    return {"context": ctx.context_id, "seed": ctx.seed, "room": ctx.room, "side": ctx.side,
            "shell": {"width": s.width, "depth": s.depth, "height": s.height, "thickness": s.thickness,
                      "door": list(s.door), "notch": None if s.notch is None else list(s.notch)},
            "camera": {"K": ctx.K.tolist(), "cam_to_world": ctx.cam_to_world.tolist(),
                       "width": int(ctx.rgb.shape[1]), "height": int(ctx.rgb.shape[0]),
                       "convention": "opencv (x right, y down, z forward); depth = z-depth in m"},
            "crop": [int(v) for v in ctx.crop], "hidden_polygon": ctx.hidden_polygon.tolist(),
            "search_volume": ctx.search_volume.to_json(), "start": ctx.start.tolist(),
            "instances": [{"name": i.name, "label": int(i.label), "box": i.box.tolist(), "parts": i.parts.tolist(),
                           "wall": i.wall, "split": sp, "crop_fraction": fr}
                          for i, sp, fr in zip(ctx.instances, ctx.splits, ctx.crop_fractions)],
            "gt_points": f"gt/{ctx.context_id}.npy", "visible": f"visible/{ctx.context_id}.npy",
            "images": f"images/{ctx.context_id}.npz"}


def _save_npy(path: Path, arr: np.ndarray) -> None:
    with atomic_path(path, suffix=".npy") as tmp:
        np.save(tmp, arr)


def write_benchmark(out_dir, *, contexts: int = 100, seed: int = 0, config: GeneratorConfig = GeneratorConfig(),
                    progress: bool = True) -> dict:
    """Generates and writes a SynthDoor benchmark (module docstring lists the files).

    Args:
      out_dir: output directory (created).
      contexts: number of contexts (>= 1); 10 queries each.
      seed: benchmark seed.
      config: render settings.
      progress: tqdm progress bar.

    Returns:
      the manifest (also written to ``manifest.json``).
    """
    if not isinstance(contexts, int) or contexts < 1:
        raise ValueError(f"contexts: expected an int >= 1, got {contexts!r}")
    out = Path(out_dir)
    for sub in ("gt", "visible", "images"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    rooms = room_schedule(contexts, seed)
    tasks, queries, records = [], [], []
    t0 = time.perf_counter()
    it = range(contexts)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="synthdoor generate", unit="ctx")
    for i in it:
        ctx = generate_context(i, seed=seed, room=rooms[i], config=config)
        ts = context_tasks(ctx)
        tasks += ts
        queries += context_queries(ctx, ts)
        records.append(context_record(ctx))
        _save_npy(out / "gt" / f"{ctx.context_id}.npy", ctx.gt_cloud)
        _save_npy(out / "visible" / f"{ctx.context_id}.npy", ctx.visible)
        with atomic_path(out / "images" / f"{ctx.context_id}.npz", suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, rgb=ctx.rgb, depth=ctx.depth, label=ctx.label)
    if not tasks:
        raise ValueError("contexts: no GT-present instance was generated; use more contexts")
    write_tasks(out / "tasks.jsonl", tasks)
    atomic_write_text(out / "queries.jsonl", "".join(json.dumps(q) + "\n" for q in queries))
    atomic_write_text(out / "contexts.jsonl", "".join(json.dumps(r) + "\n" for r in records))
    manifest = {"generator": GENERATOR_VERSION, "seed": int(seed), "contexts": contexts, "queries": len(queries),
                "rooms": room_counts(contexts), "composition_source": MATTERDOOR_SOURCE,
                "visible_instances_dropped": int(sum(q["visible_instances"] for q in queries)),
                "tasks": len(tasks), "gt_present_queries": int(sum(q["gt_present"] for q in queries)),
                "config": dataclasses.asdict(config), "prior_source": PRIOR_SOURCE,
                "ray_engine": "embree" if (config.engine != "numpy" and R.has_embree()) else "numpy",
                "seconds": round(time.perf_counter() - t0, 2),
                "files": {"tasks": "tasks.jsonl", "queries": "queries.jsonl", "contexts": "contexts.jsonl"}}
    from mdjax.provenance import stamp

    write_json(out / "manifest.json", stamp(manifest, settings={"contexts": contexts, "seed": seed, "config": config}))
    return manifest
