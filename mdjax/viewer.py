"""One task in 3D: a rerun recording of its clouds, sampled worlds, roadmap, paths and GT replay.

The data of one recording is a :class:`Scene` (everything in memory, in the task's floor frame, metres);
:func:`scene_from_files` builds it from a worlds file (and optionally the ``eval plan`` report of the same
tasks), ``mdjax reproduce`` builds it from its own state (:mod:`mdjax.reproduce.recordings`), and
:func:`log_scene` writes it (an ``.rrd`` file or a spawned viewer) as these entities:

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

:func:`subsample` caps every cloud of a scene at a number of points (a seeded uniform draw without
replacement; a sampled world's target points and instance boxes are taken from the whole world first,
so they are never thinned). :func:`render_png` draws the same scene as a picture (matplotlib: a 3D view
and a top-down view). :func:`export_ply` writes one world as an ASCII PLY point cloud with per-point colour
and label. rerun is the ``viz`` extra; nothing here is imported by the light core.
"""

from __future__ import annotations

import dataclasses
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
ROADMAP_Z = 0.05   # m: height the roadmap is drawn at
PATH_Z = 0.1       # m: height the paths are drawn at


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


@dataclasses.dataclass(frozen=True)
class SampleWorld:
    """One sampled world as shown: ``points`` f32[P 4] its valid points (label last), ``target`` f32[Q 4]
    its points of the queried class, ``instances`` f64[I 6] its target instance boxes (min xyz, max xyz)."""

    points: np.ndarray
    target: np.ndarray
    instances: np.ndarray


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything one recording shows (floor frame, metres).

    Attributes:
      task_id: the task.
      label: the queried class's label id.
      gt_boxes: f64[B 6] GT target boxes (min xyz, max xyz).
      polygon: f64[V 2] search polygon (floor height).
      visible: f32[O 4] observed cloud or None.
      gt_points: f32[G 4] GT cloud or None.
      samples: the K sampled worlds shown, in order (the ``sample`` timeline).
      roadmap_nodes: f64[R 3] PRM nodes (x, y, θ) or None; roadmap_edges: i64[E 2] node pairs or None.
      paths: method -> f64[P 3] replayed poses (x, y, θ) of its chosen path (paths of < 2 poses left out).
      first_collision: method -> index into ``paths[method]`` of the first pose colliding in the GT world
        (methods whose replay never collides, or with no GT cloud, left out).
      num_points_full: entity path -> number of points before :func:`subsample` (what the cap cut).
    """

    task_id: str
    label: int
    gt_boxes: np.ndarray
    polygon: np.ndarray
    visible: np.ndarray | None = None
    gt_points: np.ndarray | None = None
    samples: tuple = ()
    roadmap_nodes: np.ndarray | None = None
    roadmap_edges: np.ndarray | None = None
    paths: dict = dataclasses.field(default_factory=dict)
    first_collision: dict = dataclasses.field(default_factory=dict)
    num_points_full: dict = dataclasses.field(default_factory=dict)


def sample_world(points, label: int) -> SampleWorld:
    """f32[M 4] world (pad label −1) -> :class:`SampleWorld` (valid points, target points, instance boxes)."""
    p = valid(points)
    return SampleWorld(p, p[np.round(p[:, 3]) == label], instance_boxes(p, label))


def scene_of(task, worlds, *, label: int | None = None, visible=None, gt_points=None, samples: int = 8) -> Scene:
    """A :class:`Scene` without the plan part: ``worlds`` f32[N M 4] (the first ``samples`` shown),
    ``visible`` f32[O 4], ``gt_points`` f32[G 4] (default: the task's)."""
    if samples < 1:
        raise ValueError(f"--samples: expected a positive number of worlds, got {samples}")
    label = int(task.label if label is None else label)
    gt = task.gt_points if gt_points is None else gt_points
    worlds = np.asarray(worlds, np.float32)
    return Scene(task_id=task.task_id, label=label, gt_boxes=np.asarray(task.gt_boxes, np.float64).reshape(-1, 6),
                 polygon=np.asarray(task.search_volume.polygon, np.float64).reshape(-1, 2),
                 visible=None if visible is None else valid(visible),
                 gt_points=None if gt is None else valid(gt),
                 samples=tuple(sample_world(w, label) for w in worlds[: min(samples, len(worlds))]))


def with_plan(scene: Scene, task, fused, row: dict, plan_config: dict, *, gt_points=None, vocab=None,
              roadmap: bool = True) -> Scene:
    """``scene`` with the roadmap, paths and GT replay of one ``eval plan`` task row.

    Args:
      fused: f32[N M 4] all N worlds the plan used, the visible scene fused (the shared roadmap is built
        in their C-space, as ``eval plan`` does); only needed with ``roadmap``.
      row: the report's task row (``methods[m]["poses"]``).
      plan_config: the report's ``config`` (robot, grid, PRM size and seed).
      gt_points: f32[G 4] the GT world the replay collides against (default: ``scene.gt_points``).
    """
    from mdjax import collide as C
    from mdjax import planning as P
    from mdjax.vocab import DEFAULT_VOCAB

    vocab = DEFAULT_VOCAB if vocab is None else vocab
    robot = C.RobotConfig(**plan_config.get("robot", {}))
    grid = C.GridConfig(**plan_config.get("grid", {}))
    nodes = edges = None
    if roadmap:
        cs = C.build_cspace(np.asarray(fused, np.float32), task.search_volume, label=task.label, robot=robot,
                            grid=grid, vocab=vocab)
        cfg = P.PlanConfig(robot=robot, grid=grid, num_nodes=int(plan_config.get("num_nodes", 3000)),
                           k=int(plan_config.get("k", 30)), seed=int(plan_config.get("seed", 0)),
                           goal_radius=float(plan_config.get("goal_radius", 0.25)))
        rm = C.build_roadmap(cs, task.start, **P._roadmap_kwargs(cfg))
        nodes = np.asarray(rm.nodes, np.float64)
        edges = np.asarray(rm.edges)[: rm.num_edges].astype(np.int64)
    gt = scene.gt_points if gt_points is None else valid(gt_points)
    gt_cs = None
    if gt is not None:
        gt_cs = C.build_cspace(np.asarray(gt, np.float32)[None], task.search_volume, label=task.label,
                               robot=robot, grid=grid, vocab=vocab, require_floor=False)
    paths, first = {}, {}
    for method, m in row.get("methods", {}).items():
        poses = np.asarray(m.get("poses") or [], np.float64).reshape(-1, 3)
        if len(poses) < 2:
            continue
        paths[method] = poses
        if gt_cs is not None:
            hit = np.asarray(C.collides(poses.astype(np.float32), gt_cs, check_volume=False))[:, 0]
            if hit.any():
                first[method] = int(np.argmax(hit))
    return dataclasses.replace(scene, roadmap_nodes=nodes, roadmap_edges=edges, paths=paths, first_collision=first)


def _cap(points, max_points: int | None, rng) -> np.ndarray:
    if points is None or max_points is None or len(points) <= max_points:
        return points
    return points[np.sort(rng.choice(len(points), max_points, replace=False))]


def subsample(scene: Scene, max_points: int | None, *, seed: int = 0) -> Scene:
    """Every cloud of ``scene`` capped at ``max_points`` points (a uniform draw without replacement from
    ``default_rng(seed)``, order kept): the visible and GT clouds and each sampled world's points. A
    sampled world's target points and instance boxes stay whole (they were taken from the whole world).
    ``None``: unchanged."""
    if max_points is None:
        return scene
    rng = np.random.default_rng(seed)
    full = {"world/visible": 0 if scene.visible is None else len(scene.visible),
            "world/gt/points": 0 if scene.gt_points is None else len(scene.gt_points),
            "world/sample/points": sum(len(s.points) for s in scene.samples)}
    samples = tuple(dataclasses.replace(s, points=_cap(s.points, max_points, rng)) for s in scene.samples)
    return dataclasses.replace(scene, visible=_cap(scene.visible, max_points, rng),
                               gt_points=_cap(scene.gt_points, max_points, rng), samples=samples,
                               num_points_full=full)


def _boxes3d(rr, boxes, colour):
    b = np.asarray(boxes, np.float64).reshape(-1, 6)
    return rr.Boxes3D(mins=b[:, :3], sizes=b[:, 3:] - b[:, :3], colors=[colour] * len(b))


def log_scene(scene: Scene, *, save: str | Path | None = None, spawn: bool = False) -> dict:
    """Logs ``scene`` (module docstring) to ``save`` (an ``.rrd`` file, written atomically) or a spawned
    viewer. Returns ``{entity path: number of logged items}`` (points, boxes, segments or poses; per sample
    entities summed over samples), what a reader of the recording should find."""
    try:
        import rerun as rr
    except ImportError as e:
        raise ValueError("mdjax view needs rerun-sdk (pip install 'mdjax[viz]')") from e
    if save is None and not spawn:
        raise ValueError("view: give --save FILE.rrd or let it spawn the viewer")
    if save is None:
        return _log(rr, scene, None, spawn=True)
    from mdjax.io import atomic_path

    with atomic_path(save, suffix=".rrd") as tmp:
        return _log(rr, scene, tmp, spawn=False)


def _log(rr, scene: Scene, save, *, spawn: bool) -> dict:
    counts: dict[str, int] = {}
    rec = rr.RecordingStream("mdjax_view", recording_id=f"mdjax-{scene.task_id}")
    if save is not None:
        rec.save(str(save))
    else:
        rec.spawn()

    def log(path, obj, n, static=True):
        rec.log(path, obj, static=static)
        counts[path] = counts.get(path, 0) + int(n)

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if scene.visible is not None and len(scene.visible):
        v = scene.visible
        log("world/visible", rr.Points3D(v[:, :3], colors=colours_of(v[:, 3]), radii=0.01), len(v))
    if scene.gt_points is not None:
        g = scene.gt_points
        log("world/gt/points", rr.Points3D(g[:, :3], colors=colours_of(g[:, 3]), radii=0.01), len(g))
    log("world/gt/boxes", _boxes3d(rr, scene.gt_boxes, [255, 0, 0]), len(scene.gt_boxes))
    poly = scene.polygon
    ring = np.c_[np.r_[poly, poly[:1]], np.zeros(len(poly) + 1)]
    log("world/search_volume", rr.LineStrips3D([ring], colors=[[255, 255, 0]]), len(poly))
    for k, s in enumerate(scene.samples):
        rec.set_time("sample", sequence=k)
        log("world/sample/points", rr.Points3D(s.points[:, :3], colors=colours_of(s.points[:, 3]), radii=0.01),
            len(s.points), False)
        log("world/sample/target", rr.Points3D(s.target[:, :3], colors=[[255, 60, 60]] * len(s.target), radii=0.02),
            len(s.target), False)
        log("world/sample/instances", _boxes3d(rr, s.instances, [255, 60, 60]), len(s.instances), False)
    rec.reset_time()
    if scene.roadmap_nodes is not None:
        nodes, edges = scene.roadmap_nodes, scene.roadmap_edges
        z = ROADMAP_Z
        log("plan/roadmap/nodes", rr.Points3D(np.c_[nodes[:, :2], np.full(len(nodes), z)], radii=0.015,
                                              colors=[[150, 150, 150]] * len(nodes)), len(nodes))
        segs = np.stack([np.c_[nodes[edges[:, 0], :2], np.full(len(edges), z)],
                         np.c_[nodes[edges[:, 1], :2], np.full(len(edges), z)]], 1)
        log("plan/roadmap/edges", rr.LineStrips3D(segs, colors=[[180, 180, 180]] * len(segs), radii=0.003),
            len(segs))
    for method, poses in scene.paths.items():
        colour = PATH_COLOURS.get(method, [255, 255, 255])
        log(f"plan/path/{method}", rr.LineStrips3D([np.c_[poses[:, :2], np.full(len(poses), PATH_Z)]],
                                                   colors=[colour], radii=0.02), len(poses))
        if method in scene.first_collision:
            i = scene.first_collision[method]
            log(f"plan/replay/{method}/first_collision",
                rr.Points3D([[poses[i, 0], poses[i, 1], PATH_Z]], colors=[[255, 0, 0]], radii=0.08,
                            labels=[f"{method}: first GT collision at pose {i}"]), 1)
    rec.flush()
    if save is not None:
        rec.disconnect()
    return counts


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


def scene_from_files(tasks_path, worlds_path, *, task_id: str | None = None, plan_path=None, gt_path=None,
                     samples: int = 8, roadmap: bool = True) -> Scene:
    """The :class:`Scene` of one task of a worlds file (``mdjax view``'s inputs).

    ``gt_path``: GT worlds ``.npz`` (points ``[T, 1, M, 4]``, as ``eval plan --gt``); default: the task's
    ``gt_points``. ``plan_path``: the ``eval plan`` report of these tasks (roadmap, paths, GT replay).
    """
    import json

    if samples < 1:
        raise ValueError(f"--samples: expected a positive number of worlds, got {samples}")
    task, pts, vis, fused, vocab = _load(tasks_path, worlds_path, task_id)
    label = task.label if getattr(task, "label", None) is not None else vocab.label_of(task.object)
    gt_world = None
    if gt_path is not None:
        from mdjax.io import load_worlds

        g, gids, _ = load_worlds(gt_path)
        gids = list(gids) if gids is not None else []
        if task.task_id not in gids:
            raise ValueError(f"--gt: no task {task.task_id!r} in {gt_path}")
        gt_world = np.asarray(g.points[gids.index(task.task_id), 0])
    scene = scene_of(task, pts, label=label, visible=vis, gt_points=gt_world, samples=samples)
    if plan_path is not None:
        rep = json.loads(Path(plan_path).read_text())
        rows = [t for t in rep.get("tasks", []) if t.get("task_id") == task.task_id]
        if not rows:
            raise ValueError(f"--plan: no task {task.task_id!r} in {plan_path}")
        scene = with_plan(scene, task, fused, rows[0], rep.get("config", {}), vocab=vocab, roadmap=roadmap)
    return scene


def record(tasks_path, worlds_path, *, task_id: str | None = None, plan_path=None, gt_path=None, samples: int = 8,
           roadmap: bool = True, save: str | Path | None = None, spawn: bool = False,
           max_points: int | None = None, png: str | Path | None = None) -> dict:
    """Logs one task (module docstring) to ``save`` (an ``.rrd`` file) or a spawned viewer
    (:func:`scene_from_files`, :func:`subsample` at ``max_points``, :func:`log_scene`); ``png``: also (or
    only, without ``save`` and ``spawn``) draws it with :func:`render_png`.

    Returns ``{entity path: number of logged items}`` (points, boxes, segments or poses; per sample entities
    summed over samples), what a reader of the recording should find.
    """
    if save is None and not spawn and png is None:
        raise ValueError("view: give --save FILE.rrd or let it spawn the viewer")
    if save is not None or spawn:
        try:
            import rerun  # noqa: F401
        except ImportError as e:
            raise ValueError("mdjax view needs rerun-sdk (pip install 'mdjax[viz]')") from e
    scene = subsample(scene_from_files(tasks_path, worlds_path, task_id=task_id, plan_path=plan_path,
                                       gt_path=gt_path, samples=samples, roadmap=roadmap), max_points)
    counts = log_scene(scene, save=save, spawn=spawn) if save is not None or spawn else scene_counts(scene)
    if png is not None:
        render_png(scene, png)
    return counts


def scene_counts(scene: Scene) -> dict:
    """``{entity path: items}`` that :func:`log_scene` logs for ``scene`` (without logging it)."""
    c: dict[str, int] = {}
    if scene.visible is not None and len(scene.visible):
        c["world/visible"] = len(scene.visible)
    if scene.gt_points is not None:
        c["world/gt/points"] = len(scene.gt_points)
    c["world/gt/boxes"] = len(scene.gt_boxes)
    c["world/search_volume"] = len(scene.polygon)
    if scene.samples:
        c["world/sample/points"] = sum(len(s.points) for s in scene.samples)
        c["world/sample/target"] = sum(len(s.target) for s in scene.samples)
        c["world/sample/instances"] = sum(len(s.instances) for s in scene.samples)
    if scene.roadmap_nodes is not None:
        c["plan/roadmap/nodes"] = len(scene.roadmap_nodes)
        c["plan/roadmap/edges"] = len(scene.roadmap_edges)
    for m, p in scene.paths.items():
        c[f"plan/path/{m}"] = len(p)
        if m in scene.first_collision:
            c[f"plan/replay/{m}/first_collision"] = 1
    return c


def render_png(scene: Scene, path, *, sample: int = 0, dpi: int = 110) -> Path:
    """The entities of ``scene`` as a picture (written atomically): left, a 3D view of the GT cloud (grey,
    thinned), the visible cloud, sampled world ``sample``'s target points and instance boxes (red), the GT
    boxes (green) and the paths; right, top-down: the search polygon, every shown world's target points
    (red, one shade per world), the GT boxes, the roadmap edges (grey), each method's path and its first GT
    collision (red ×). A rendering with matplotlib of the same data, not a screenshot of rerun's viewer."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mdjax.io import atomic_path

    fig = Figure(figsize=(11, 5), layout="constrained")
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    rng = np.random.default_rng(0)

    def thin(p, n):
        return p if p is None or len(p) <= n else p[np.sort(rng.choice(len(p), n, replace=False))]

    for cloud, name, alpha in ((scene.gt_points, "GT cloud", 0.15), (scene.visible, "visible", 0.5)):
        if cloud is not None and len(cloud):
            c = thin(cloud, 6000)
            ax3.scatter(c[:, 0], c[:, 1], c[:, 2], s=0.4, c=colours_of(c[:, 3]) / 255.0, alpha=alpha, label=name,
                        depthshade=False)
    boxes_of = []
    if scene.samples:
        s = scene.samples[min(sample, len(scene.samples) - 1)]
        if len(s.target):
            t = thin(s.target, 4000)
            ax3.scatter(t[:, 0], t[:, 1], t[:, 2], s=1.5, c="red", label=f"sample {sample}: target", depthshade=False)
        boxes_of.append((s.instances, "red"))
    boxes_of.append((scene.gt_boxes, "green"))
    for boxes, colour in boxes_of:
        for b in np.asarray(boxes).reshape(-1, 6):
            _box_edges(ax3, b, colour)
    shades = np.linspace(0.35, 1.0, max(len(scene.samples), 1))
    for k, s in enumerate(scene.samples):
        if len(s.target):
            t = thin(s.target, 2000)
            ax2.scatter(t[:, 0], t[:, 1], s=0.5, color=(shades[k], 0.15, 0.15), alpha=0.35,
                        label="sampled targets (K worlds)" if k == 0 else None)
    poly = np.r_[scene.polygon, scene.polygon[:1]]
    ax2.plot(poly[:, 0], poly[:, 1], color="goldenrod", lw=1.2, label="search polygon")
    for b in scene.gt_boxes:
        ax2.add_patch(_rect(b, "green"))
    if scene.roadmap_nodes is not None and len(scene.roadmap_edges):
        from matplotlib.collections import LineCollection

        n, e = scene.roadmap_nodes, scene.roadmap_edges
        ax2.add_collection(LineCollection(np.stack([n[e[:, 0], :2], n[e[:, 1], :2]], 1), colors="0.6", lw=0.2,
                                          alpha=0.25, zorder=0, label="roadmap"))
    for m, poses in scene.paths.items():
        colour = np.asarray(PATH_COLOURS.get(m, [80, 80, 80])) / 255.0
        ax2.plot(poses[:, 0], poses[:, 1], color=colour, lw=1.8, label=m)
        ax3.plot(poses[:, 0], poses[:, 1], np.full(len(poses), PATH_Z), color=colour, lw=1.8)
        if m in scene.first_collision:
            i = scene.first_collision[m]
            ax2.plot(poses[i, 0], poses[i, 1], marker="x", color="red", ms=9, mew=2, ls="none")
    ax2.plot([], [], marker="x", color="red", ls="none", label="first GT collision")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax2.set_title(f"{scene.task_id}: top-down, {len(scene.samples)} sampled worlds", fontsize=9)
    ax3.set_title(f"{scene.task_id}: GT and visible clouds, sample {sample}", fontsize=9)
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.view_init(elev=35, azim=-60)
    ax3.legend(fontsize=7, loc="upper left", markerscale=8)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def _rect(b, colour):
    from matplotlib.patches import Rectangle

    return Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], fill=False, ec=colour, lw=1.5)


def _box_edges(ax, b, colour):
    lo, hi = np.asarray(b[:3]), np.asarray(b[3:])
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(c[i] - c[j]) > 0) == 1:
                ax.plot(*c[[i, j]].T, color=colour, lw=1.0)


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


__all__ = ["Scene", "SampleWorld", "export_ply", "instance_boxes", "log_scene", "read_recording", "record", "render_png",
           "scene_counts", "scene_from_files", "scene_of", "subsample", "with_plan"]
