"""One task in 3D: a rerun recording of its clouds, sampled worlds, roadmap, paths and GT replay.

:func:`record` logs, for one task of a worlds file (and optionally the ``eval plan`` report of the same
tasks), these entities (all in the task's floor frame, metres):

``world/visible``            the observed cloud (``visible`` of the worlds file), static
``world/gt/points``          the GT cloud (the task's ``gt_points``), static, coloured by label
``world/gt/boxes``           the task's GT target boxes, static
``world/search_volume``      the search polygon at floor height, static
``world/sample/points``      sampled world k on the ``sample`` timeline (k = 0 .. K-1)
``world/sample/target``      its points of the queried class
``world/sample/instances``   boxes of its target instances (26-connected voxel components)
``plan/roadmap/nodes``       the shared PRM nodes, rebuilt from the report's config (static)
``plan/roadmap/edges``       its edges as line segments (static)
``plan/path/<method>``       each prior's chosen path (its replayed poses), static
``plan/replay/<method>/first_collision``  the first pose of that path that collides in the GT world

:func:`export_ply` writes one world as an ASCII PLY point cloud with per-point colour and label.
rerun is the ``viz`` extra; nothing here is imported by the light core.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: colour per label (0 other .. 11 floor), 0-255
COLOURS = (np.array([
    [0.82, 0.80, 0.76], [0.55, 0.35, 0.60], [0.60, 0.42, 0.25], [0.85, 0.55, 0.20], [0.25, 0.25, 0.30],
    [0.20, 0.60, 0.25], [0.88, 0.90, 0.92], [0.45, 0.30, 0.18], [0.70, 0.85, 0.90], [0.70, 0.50, 0.30],
    [0.08, 0.08, 0.10], [0.62, 0.55, 0.45]]) * 255).astype(np.uint8)
PATH_COLOURS = {"uniform": [120, 120, 255], "one_sample": [255, 170, 0], "ours": [0, 200, 80],
                "room_prior": [0, 200, 80], "gt_oracle": [200, 0, 200]}
INSTANCE_VOXEL = 0.10


def colours_of(labels) -> np.ndarray:
    lab = np.clip(np.round(np.asarray(labels)).astype(np.int64), 0, len(COLOURS) - 1)
    return COLOURS[lab]


def valid(points) -> np.ndarray:
    p = np.asarray(points, np.float32)
    return p[p[:, 3] >= 0]


def instance_boxes(points, label: int, voxel: float = INSTANCE_VOXEL) -> np.ndarray:
    """f64[I 6] ``(min xyz, max xyz)`` of the 26-connected voxel components of the points with ``label``."""
    from scipy import ndimage

    p = valid(points)
    xyz = p[np.round(p[:, 3]) == label][:, :3].astype(np.float64)
    if len(xyz) == 0:
        return np.zeros((0, 6))
    cell = np.floor(xyz / voxel).astype(np.int64)
    lo = cell.min(0)
    grid = np.zeros(tuple(cell.max(0) - lo + 1), bool)
    idx = tuple((cell - lo).T)
    grid[idx] = True
    comp, num = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    of_point = comp[idx]
    return np.array([np.r_[xyz[of_point == c].min(0), xyz[of_point == c].max(0)] for c in range(1, num + 1)])


def _boxes3d(rr, boxes, colour):
    b = np.asarray(boxes, np.float64).reshape(-1, 6)
    return rr.Boxes3D(mins=b[:, :3], sizes=b[:, 3:] - b[:, :3], colors=[colour] * len(b))


def _load(tasks_path, worlds_path, task_id):
    from mdjax.io import load_worlds
    from mdjax.tasks import read_tasks

    tasks = read_tasks(tasks_path)
    w, ids, visible = load_worlds(worlds_path)
    ids = list(ids) if ids is not None else [t.task_id for t in tasks][: w.points.shape[0]]
    if task_id is None:
        task_id = ids[0]
    if task_id not in ids:
        raise ValueError(f"--task: no task {task_id!r} in {worlds_path} (task_ids {ids[:5]}...)")
    by_id = {t.task_id: t for t in tasks}
    if task_id not in by_id:
        raise ValueError(f"--task: no task {task_id!r} in {tasks_path}")
    t = ids.index(task_id)
    vis = None
    if visible is not None:
        vis = np.asarray(visible)
        vis = vis[t] if vis.ndim == 3 else vis
    fused, _, _ = load_worlds(worlds_path, fuse_visible=True)
    return by_id[task_id], np.asarray(w.points[t]), vis, np.asarray(fused.points[t]), w.vocab


def record(tasks_path, worlds_path, *, task_id: str | None = None, plan_path=None, gt_path=None, samples: int = 8,
           roadmap: bool = True, save: str | Path | None = None, spawn: bool = False) -> dict:
    """Logs one task (module docstring) to ``save`` (an ``.rrd`` file) or a spawned viewer.

    ``gt_path``: GT worlds ``.npz`` (points ``[T, 1, M, 4]``, as ``eval plan --gt``); default: the task's
    ``gt_points``.

    Returns ``{entity path: number of logged items}`` (points, boxes, segments or poses; per sample entities
    summed over samples), what a reader of the recording should find.
    """
    try:
        import rerun as rr
    except ImportError as e:
        raise ValueError("mdjax view needs rerun-sdk (pip install 'mdjax[viz]')") from e
    if samples < 1:
        raise ValueError(f"--samples: expected a positive number of worlds, got {samples}")
    task, pts, vis, fused, vocab = _load(tasks_path, worlds_path, task_id)
    label = task.label if getattr(task, "label", None) is not None else vocab.label_of(task.object)
    gt_world = None if task.gt_points is None else np.asarray(task.gt_points, np.float32)
    if gt_path is not None:
        from mdjax.io import load_worlds

        g, gids, _ = load_worlds(gt_path)
        gids = list(gids) if gids is not None else []
        if task.task_id not in gids:
            raise ValueError(f"--gt: no task {task.task_id!r} in {gt_path}")
        gt_world = np.asarray(g.points[gids.index(task.task_id), 0])
    counts: dict[str, int] = {}

    rec = rr.RecordingStream("mdjax_view", recording_id=f"mdjax-{task.task_id}")
    if save is not None:
        rec.save(str(save))
    elif spawn:
        rec.spawn()
    else:
        raise ValueError("view: give --save FILE.rrd or let it spawn the viewer")

    def log(path, obj, n, static=True):
        rec.log(path, obj, static=static)
        counts[path] = counts.get(path, 0) + int(n)

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if vis is not None and len(valid(vis)):
        v = valid(vis)
        log("world/visible", rr.Points3D(v[:, :3], colors=colours_of(v[:, 3]), radii=0.01), len(v))
    if gt_world is not None:
        g = valid(gt_world)
        log("world/gt/points", rr.Points3D(g[:, :3], colors=colours_of(g[:, 3]), radii=0.01), len(g))
    log("world/gt/boxes", _boxes3d(rr, task.gt_boxes, [255, 0, 0]), len(np.reshape(task.gt_boxes, (-1, 6))))
    poly = np.asarray(task.search_volume.polygon, np.float64)
    ring = np.c_[np.r_[poly, poly[:1]], np.zeros(len(poly) + 1)]
    log("world/search_volume", rr.LineStrips3D([ring], colors=[[255, 255, 0]]), len(poly))

    k_max = min(samples, pts.shape[0])
    for k in range(k_max):
        rec.set_time("sample", sequence=k)
        p = valid(pts[k])
        tgt = p[np.round(p[:, 3]) == label]
        log("world/sample/points", rr.Points3D(p[:, :3], colors=colours_of(p[:, 3]), radii=0.01), len(p), False)
        log("world/sample/target", rr.Points3D(tgt[:, :3], colors=[[255, 60, 60]] * len(tgt), radii=0.02),
            len(tgt), False)
        boxes = instance_boxes(p, label)
        log("world/sample/instances", _boxes3d(rr, boxes, [255, 60, 60]), len(boxes), False)
    rec.reset_time()

    if plan_path is not None:
        _log_plan(rr, rec, log, task, fused, gt_world, plan_path, vocab=vocab, roadmap=roadmap)
    rec.flush()
    if save is not None:
        rec.disconnect()
    return counts


def _log_plan(rr, rec, log, task, fused, gt_world, plan_path, *, vocab, roadmap: bool) -> None:
    """Roadmap, paths and GT replay; ``fused``: the task's worlds fused with the observed cloud, as eval plan
    (``--fuse-visible``, its default) builds its C-space from them."""
    import json

    from mdjax import collide as C
    from mdjax import planning as P

    rep = json.loads(Path(plan_path).read_text())
    rows = [t for t in rep.get("tasks", []) if t.get("task_id") == task.task_id]
    if not rows:
        raise ValueError(f"--plan: no task {task.task_id!r} in {plan_path}")
    row, cfgj = rows[0], rep.get("config", {})
    robot = C.RobotConfig(**cfgj.get("robot", {}))
    grid = C.GridConfig(**cfgj.get("grid", {}))
    if roadmap:
        cs = C.build_cspace(fused, task.search_volume, label=task.label, robot=robot, grid=grid, vocab=vocab)
        cfg = P.PlanConfig(robot=robot, grid=grid, num_nodes=int(cfgj.get("num_nodes", 3000)),
                           k=int(cfgj.get("k", 30)), seed=int(cfgj.get("seed", 0)),
                           goal_radius=float(cfgj.get("goal_radius", 0.25)))
        rm = C.build_roadmap(cs, task.start, **P._roadmap_kwargs(cfg))
        nodes = np.asarray(rm.nodes)
        edges = np.asarray(rm.edges)[: rm.num_edges]
        z = 0.05
        log("plan/roadmap/nodes", rr.Points3D(np.c_[nodes[:, :2], np.full(len(nodes), z)], radii=0.015,
                                              colors=[[150, 150, 150]] * len(nodes)), len(nodes))
        segs = np.stack([np.c_[nodes[edges[:, 0], :2], np.full(len(edges), z)],
                         np.c_[nodes[edges[:, 1], :2], np.full(len(edges), z)]], 1)
        log("plan/roadmap/edges", rr.LineStrips3D(segs, colors=[[180, 180, 180]] * len(segs), radii=0.003),
            len(segs))
    gt_cs = None
    if gt_world is not None:
        gt_cs = C.build_cspace(gt_world[None], task.search_volume, label=task.label,
                               robot=robot, grid=grid, vocab=vocab, require_floor=False)
    for method, m in row.get("methods", {}).items():
        poses = np.asarray(m.get("poses") or [], np.float64).reshape(-1, 3)
        if len(poses) < 2:
            continue
        colour = PATH_COLOURS.get(method, [255, 255, 255])
        log(f"plan/path/{method}", rr.LineStrips3D([np.c_[poses[:, :2], np.full(len(poses), 0.1)]],
                                                   colors=[colour], radii=0.02), len(poses))
        if gt_cs is not None:
            hit = np.asarray(C.collides(poses.astype(np.float32), gt_cs, check_volume=False))[:, 0]
            if hit.any():
                i = int(np.argmax(hit))
                log(f"plan/replay/{method}/first_collision",
                    rr.Points3D([[poses[i, 0], poses[i, 1], 0.1]], colors=[[255, 0, 0]], radii=0.08,
                                labels=[f"{method}: first GT collision at pose {i}"]), 1)


def read_recording(path) -> dict:
    """``{entity path: items}`` of an ``.rrd`` file (positions, boxes or strips per row, summed), for checks."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        for col in ("Points3D:positions", "Boxes3D:half_sizes", "LineStrips3D:strips"):
            if col in batch.schema.names:
                values = batch.column(col).to_pylist()
                n = sum(len(v) for v in values if v is not None)
                if col == "LineStrips3D:strips" and chunk.entity_path.startswith("/plan/path/"):
                    n = sum(len(s) for v in values if v for s in v)  # a path: its poses
                elif col == "LineStrips3D:strips" and chunk.entity_path == "/world/search_volume":
                    n = sum(len(s) - 1 for v in values if v for s in v)  # a closed ring: its corners
                path = chunk.entity_path.lstrip("/")
                counts[path] = counts.get(path, 0) + n
    return counts


def export_ply(worlds_path, out, *, task: str | None = None, sample: int = 0, fuse_visible: bool = True) -> int:
    """Writes sampled world ``sample`` of one task as an ASCII PLY (x y z, red green blue, label); returns
    the number of points. Readable by Open3D, trimesh, MeshLab and CloudCompare."""
    from mdjax.io import atomic_write_text, load_worlds

    w, ids, _ = load_worlds(worlds_path, fuse_visible=fuse_visible)
    pts = np.asarray(w.points)
    ids = list(ids) if ids is not None else [str(i) for i in range(pts.shape[0])]
    if task is None:
        if pts.shape[0] != 1:
            raise ValueError(f"--task: the worlds file holds {pts.shape[0]} tasks; pick one with --task")
        t = 0
    elif task in ids:
        t = ids.index(task)
    else:
        raise ValueError(f"--task: no task {task!r} in {worlds_path} (task_ids {ids[:5]}...)")
    if not 0 <= sample < pts.shape[1]:
        raise ValueError(f"--sample: expected 0 .. {pts.shape[1] - 1}, got {sample}")
    p = valid(pts[t, sample])
    col = colours_of(p[:, 3])
    head = ["ply", "format ascii 1.0", f"comment mdjax world task={ids[t]} sample={sample}",
            f"element vertex {len(p)}", "property float x", "property float y", "property float z",
            "property uchar red", "property uchar green", "property uchar blue", "property int label", "end_header"]
    body = [f"{x:.6g} {y:.6g} {z:.6g} {r} {g} {b} {int(round(lab))}"
            for (x, y, z, lab), (r, g, b) in zip(p.tolist(), col.tolist())]
    atomic_write_text(out, "\n".join(head + body) + "\n")
    return len(p)


__all__ = ["export_ply", "instance_boxes", "read_recording", "record"]
