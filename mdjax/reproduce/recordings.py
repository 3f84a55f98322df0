"""3D recordings of a reproduce run: one rerun ``.rrd`` per figure-worthy task, ``OUT/recordings/``.

The tasks are those whose qualitative data are kept (``results/qualitative/<task_id>.npz``); the plan figure
draws a subset of them (:func:`mdjax.reproduce.figures.pick_plan_tasks`), flagged ``in_plan_figure``. For each,
the planner's source (:data:`mdjax.reproduce.config.PLAN_SOURCE`) draws the task's worlds again from the
run's seed (:func:`mdjax.reproduce.generation.method_worlds`: the same ``SeedSequence([seed, t])``, so the
same N worlds the run evaluated and planned on), and :mod:`mdjax.viewer` builds and logs the scene
(:func:`mdjax.viewer.scene_of`, :func:`mdjax.viewer.with_plan`, :func:`mdjax.viewer.log_scene`): the visible
and GT clouds, the GT boxes, the first :data:`MAX_WORLDS` sampled worlds with their target instances, and
for tasks in ``results/plan.json`` the shared roadmap (rebuilt from all N worlds), each prior's path and
its first GT collision. Every cloud is capped at :data:`MAX_POINTS` points (:func:`mdjax.viewer.subsample`;
target points stay whole).

Two checks are written beside each file in ``recordings/recordings.json``: ``worlds_match_run`` (the
regenerated worlds' target points equal the run's ``qualitative`` ``target_xy``) and
``roadmap_matches_plan`` (the rebuilt roadmap has plan.json's node and edge counts).

Skipped (nothing written) when rerun-sdk is missing or the run kept no qualitative data.
:func:`write_recordings` is an entry of :data:`mdjax.reproduce.report.OUTPUTS` (added there: this module
does not import the report, so the import graph stays acyclic).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from mdjax.io import write_json

#: Cap on points per logged cloud (visible, GT, each sampled world); about 16 bytes a point in the file.
MAX_POINTS = 20_000
#: Sampled worlds per recording (the ``sample`` timeline).
MAX_WORLDS = 8
#: Tasks of the plan figure (as :func:`mdjax.reproduce.figures.fig_plans` picks them).
PLAN_FIGURE_TASKS = 4
SUBDIR = NAME = "recordings"
MANIFEST = "recordings.json"

log = logging.getLogger(__name__)


def run_config(out: Path):
    """The :class:`ReproduceConfig` of a run directory (``state/config.json``)."""
    from mdjax.reproduce.config import ReproduceConfig

    d = json.loads((Path(out) / "state" / "config.json").read_text())
    d["methods"] = tuple(d["methods"])
    return ReproduceConfig(**d)


def recording_tasks(out: Path) -> tuple[list[str], list[str]]:
    """``(task ids with qualitative data, sorted; the plan figure's picks among them)``."""
    from mdjax.reproduce.figures import pick_plan_tasks

    q = Path(out) / "results" / "qualitative"
    ids = sorted(p.stem for p in q.glob("*.npz")) if q.is_dir() else []
    pf = Path(out) / "results" / "plan.json"
    picked = []
    if ids and pf.is_file():
        picked = pick_plan_tasks(json.loads(pf.read_text()).get("tasks", []), ids, PLAN_FIGURE_TASKS)
    return ids, picked


def describe(counts: dict, full: dict, *, num_worlds: int, num_samples: int) -> str:
    """One line saying what a recording holds, from its logged counts."""
    parts = []
    for key, name in (("world/visible", "visible cloud"), ("world/gt/points", "GT cloud")):
        if key in counts:
            n, f = counts[key], full.get(key, counts[key])
            parts.append(f"{name} ({n} of {f} points)" if f > n else f"{name} ({n} points)")
    parts.append(f"{counts.get('world/gt/boxes', 0)} GT box(es)")
    parts.append(f"{num_samples} of {num_worlds} sampled worlds on the 'sample' timeline "
                 f"({counts.get('world/sample/target', 0)} target points, "
                 f"{counts.get('world/sample/instances', 0)} target instances in all)")
    if "plan/roadmap/nodes" in counts:
        parts.append(f"roadmap ({counts['plan/roadmap/nodes']} nodes, {counts['plan/roadmap/edges']} edges)")
    paths = sorted(k.split("/")[2] for k in counts if k.startswith("plan/path/"))
    if paths:
        parts.append("paths of " + ", ".join(paths))
        hits = sorted(k.split("/")[2] for k in counts if k.endswith("/first_collision"))
        parts.append(("first GT collision of " + ", ".join(hits)) if hits else "no path collides in the GT replay")
    return "; ".join(parts)


def _target_xy_matches(q_path: Path, worlds: list, label: int) -> bool | None:
    """The regenerated worlds' target xy equal the run's kept ``target_xy`` (None: the run thinned it)."""
    with np.load(q_path) as z:
        kept = z["target_xy"]
    xy = np.concatenate([w[np.round(w[:, 3]) == label, :2] for w in worlds] + [np.zeros((0, 2), np.float32)])
    if len(xy) != len(kept):
        return None if len(kept) < len(xy) else False
    return bool(np.array_equal(xy.astype(np.float32), kept))


class _Run:
    """What building a task's scene needs from a run directory, read once."""

    def __init__(self, out: Path):
        from mdjax.synthdoor.sampler import load_benchmark

        self.out = Path(out)
        self.cfg = run_config(self.out)
        self.tasks, self.contexts = load_benchmark(self.out / "bench")
        self.index = {t.task_id: i for i, t in enumerate(self.tasks)}
        pf = self.out / "results" / "plan.json"
        self.plan = json.loads(pf.read_text()) if pf.is_file() else {"tasks": [], "config": {}}
        self.rows = {r["task_id"]: r for r in self.plan.get("tasks", [])}


def task_scene(run, task_id: str, *, max_points: int | None = MAX_POINTS, max_worlds: int = MAX_WORLDS):
    """``(scene, worlds)``: the :class:`mdjax.viewer.Scene` of one task of a run (``run``: its directory or a
    ``_Run``), capped, and the task's N regenerated worlds (each f32[M_i 4])."""
    from mdjax import viewer
    from mdjax.reproduce.config import PLAN_SOURCE, context_of
    from mdjax.reproduce.generation import method_worlds, pack_tasks

    run = run if isinstance(run, _Run) else _Run(run)
    if task_id not in run.index:
        raise ValueError(f"task: no task {task_id!r} in {run.out / 'bench'}")
    t = run.index[task_id]
    task = run.tasks[t]
    rec = run.contexts[context_of(task_id)]
    ws = method_worlds(PLAN_SOURCE, task, rec, t, run.cfg)
    worlds = pack_tasks([ws])[0]
    scene = viewer.scene_of(task, worlds, visible=rec["visible_points"], samples=max_worlds)
    row = run.rows.get(task_id)
    if row is not None:
        scene = viewer.with_plan(scene, task, worlds, row, run.plan.get("config", {}))
    return viewer.subsample(scene, max_points), ws


def write_recordings(out: Path, *, max_points: int | None = MAX_POINTS, max_worlds: int = MAX_WORLDS) -> list[Path]:
    """Writes ``OUT/recordings/<task_id>.rrd`` and ``OUT/recordings/recordings.json`` (module docstring);
    returns the written paths (none when skipped)."""
    try:
        import rerun
    except ImportError:
        log.info("recordings: skipped (rerun-sdk not installed: pip install 'mdjax[viz]')")
        return []
    from mdjax import viewer
    from mdjax.reproduce.config import PLAN_SOURCE

    out = Path(out)
    ids, picked = recording_tasks(out)
    if not ids:
        log.info("recordings: skipped (no results/qualitative/*.npz)")
        return []
    run = _Run(out)
    folder = out / SUBDIR
    entries, paths = [], []
    for tid in ids:
        if tid not in run.index:
            continue
        scene, ws = task_scene(run, tid, max_points=max_points, max_worlds=max_worlds)
        row = run.rows.get(tid)
        f = folder / f"{tid}.rrd"
        counts = viewer.log_scene(scene, save=f)
        rel = f.relative_to(out).as_posix()
        entry = {"task_id": tid, "file": rel, "bytes": f.stat().st_size, "counts": counts,
                 "num_worlds": len(ws), "num_samples": len(scene.samples), "in_plan_figure": tid in picked,
                 "in_plan": row is not None, "source": PLAN_SOURCE,
                 "contains": describe(counts, scene.num_points_full, num_worlds=len(ws),
                                      num_samples=len(scene.samples)),
                 "worlds_match_run": _target_xy_matches(out / "results" / "qualitative" / f"{tid}.npz", ws,
                                                        scene.label),
                 "roadmap_matches_plan": None if row is None else bool(
                     counts.get("plan/roadmap/nodes") == row["roadmap"]["num_nodes"]
                     and counts.get("plan/roadmap/edges") == row["roadmap"]["num_edges"]),
                 "command": f"rerun {rel}"}
        entries.append(entry)
        paths.append(f)
    manifest = {"max_points_per_cloud": max_points, "max_worlds": max_worlds, "source": PLAN_SOURCE,
                "note": ("clouds capped at max_points_per_cloud points (seeded uniform draw; target points kept "
                         "whole); worlds redrawn from the run's seed; open with 'rerun FILE.rrd' (rerun-sdk "
                         f"{rerun.__version__})"),
                "recordings": entries}
    write_json(folder / MANIFEST, manifest)
    return paths + [folder / MANIFEST]



def main(argv=None) -> int:
    """``python -m mdjax.reproduce.recordings --run OUT --task ID [--rrd FILE.rrd] [--png FILE.png]``: one
    task's scene of a finished run, as a recording and/or a picture (:func:`mdjax.viewer.render_png`)."""
    import argparse

    from mdjax import viewer

    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a reproduce run directory (OUT)")
    ap.add_argument("--task", required=True, help="task id (with bench/ and results/ of the run)")
    ap.add_argument("--rrd", default=None, help="write the recording here")
    ap.add_argument("--png", default=None, help="draw the same entities here")
    ap.add_argument("--max-points", type=int, default=MAX_POINTS, help="cap per cloud")
    args = ap.parse_args(argv)
    if args.rrd is None and args.png is None:
        ap.error("give --rrd and/or --png")
    scene, _ = task_scene(Path(args.run), args.task, max_points=args.max_points)
    if args.rrd:
        for k, v in viewer.log_scene(scene, save=args.rrd).items():
            print(f"  {k}: {v}")
        print(f"wrote {args.rrd} (open it with: rerun {args.rrd})")
    if args.png:
        viewer.render_png(scene, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
