"""``mdjax eval plan``: sampled-belief planning and GT replay over many tasks.

``mdjax eval plan --tasks F --worlds F --gt F --out F``

Inputs:

- ``--tasks``: tasks JSON Lines (:mod:`mdjax.tasks`); every task needs
  ``search_volume``, ``start`` and ``gt_boxes``.
- ``--worlds``: worlds ``.npz`` (:mod:`mdjax.io`): ``points`` f32[T N M 4]
  with ``task_ids`` [T] (or one task ``[N M 4]``); an optional ``visible``
  f32[V 4] observed cloud is fused into every world (``--fuse-visible``,
  default on) and is the Uniform prior's scene.
- ``--gt``: GT worlds ``.npz`` in the same format with **one world per
  task**: ``points`` f32[T 1 M 4] (or [1 M 4] for one task) and
  ``task_ids`` [T] matching the tasks (pad rows label -1). Optional: without
  it each task's ``gt_points`` (tasks file) is used; a task with neither is
  an error.

Output (``--out``, JSON, written atomically; undefined values are null)::

    {"config": {...}, "gt_format": "...",
     "tasks": [{"task_id", "num_worlds", "p_det", "roadmap": {num_nodes, num_edges},
                "runtime_s": {"roadmap_build", <method>: {occupancy_cspace, edge_checks, search}},
                "methods": {<method>: {"path_found", "path", "poses", "count", "p_plan_in_sample",
                                       "p_plan_heldout", "metrics", ...}}}, ...],
     "summary": {"means", "task_intervals", "means_with_path", "p_plan_heldout",
                 "paired": {"ours_vs_uniform": {"bootstrap", "counts", "transitions"}, ...},
                 "paired_family", "cluster", "covers"}}

Methods: ``uniform``, ``one_sample``, ``ours``, ``gt_oracle`` (see
:mod:`mdjax.planning`).

What each number is (also printed): ``p_plan_in_sample`` is **optimistic**
(the path was chosen to maximise it on the same worlds; no interval);
``p_plan_heldout`` is the chosen-on-the-planning-part path's success on
held-out worlds (``--holdout``), with Hoeffding / Clopper–Pearson intervals
that cover Monte-Carlo error over worlds (``mc_worlds``). Every ``[lo, hi]``
in the summary carries ``covers``: ``mc_worlds``, ``tasks`` (cluster
bootstrap over tasks; ``--cluster`` names the task field, default
``context``) or ``family_wise`` (Bonferroni over the stated family of paired
differences). The printed table shows means over **all tasks** (a method
without a path scores p_coll 0, χ 1) and, on a second line, over the tasks
where that method found a path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer

from mdjax import cli_options as O

GT_FORMAT = "worlds npz: points f32[T 1 M 4] (one GT world per task), task_ids [T]"


def _match(ids, task_id: str, t: int, field: str, num_tasks: int) -> int:
    if ids is None:
        if t == 1 and num_tasks == 1:
            return 0
        raise ValueError(f"{field}: a file with task_ids is needed for {num_tasks} tasks")
    if task_id not in ids:
        raise ValueError(f"{field}: no entry for task {task_id!r} (task_ids {ids[:5]}...)")
    return ids.index(task_id)


def eval_plan(
    tasks: Path = typer.Option(..., "--tasks", help="Tasks JSON Lines file (search_volume, start, gt_boxes)."),
    worlds: Path = typer.Option(..., "--worlds", help="Sampled worlds .npz (points [T,N,M,4], task_ids [T])."),
    out: Path = typer.Option(..., "--out", help="Write the JSON results here (atomically)."),
    gt: Optional[Path] = typer.Option(None, "--gt", help="GT worlds .npz (points [T,1,M,4], task_ids [T]); "
                                                        "default: the tasks' gt_points."),
    num_nodes: int = typer.Option(3000, help="PRM nodes (including the start)."),
    neighbours: Optional[int] = typer.Option(None, "--neighbours", help="PRM roadmap neighbours per node "
                                                                       "(default 30)."),
    k_alias: Optional[int] = typer.Option(None, "--k", hidden=True, help="Alias of --neighbours."),
    seed: int = typer.Option(0, help="Roadmap / split / uniform-target seed."),
    goal_radius: float = typer.Option(0.25, help="Planning reach radius (m)."),
    threshold: float = typer.Option(1.0, help="GT replay success distance (m)."),
    delta: float = typer.Option(0.05, help="Hoeffding interval miss probability."),
    holdout: float = typer.Option(0.5, help="Fraction of worlds held out for p_plan_heldout (0: off); split "
                                            "before any roadmap is built."),
    roadmap: O.RoadmapMode = typer.Option("shared", help="shared (paper: one roadmap in Ours' C_F) | per_prior (each "
                                               "prior samples its own C_F roadmap, same seed and parameters)."),
    cluster: str = typer.Option("context", help="Task field whose values are resampled as whole clusters in "
                                                "the bootstrap (tasks without it: one cluster each)."),
    search: O.SearchMode = typer.Option("greedy", help="Graph search (exact: small instances only)."),
    refine: int = typer.Option(2, help="Greedy goal-masked refinement passes."),
    length: float = typer.Option(0.34, help="Footprint length (m)."),
    width: float = typer.Option(0.33, help="Footprint width (m)."),
    height: float = typer.Option(1.4, help="Robot height = top of the height band (m)."),
    clearance: float = typer.Option(0.20, help="Bottom of the height band (m)."),
    voxel: float = typer.Option(O.VOXEL, help=O.VOXEL_HELP),
    fuse_visible: bool = typer.Option(O.FUSE_VISIBLE, help=O.FUSE_VISIBLE_HELP),
    resamples: int = typer.Option(10_000, help="Bootstrap resamples."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    ompl_log: Optional[Path] = typer.Option(None, "--ompl-log", help="Also write an OMPL benchmark log (priors = "
                                                                    "planners, tasks = runs) for "
                                                                    "ompl_benchmark_statistics.py / Planner Arena."),
    allow_path_outside: bool = typer.Option(False, help="Allow gt_points paths outside the tasks file's folder."),
    ray_address: Optional[str] = typer.Option(None, "--ray", help="Plan each task as a Ray task: 'auto' (attach to "
                                                                  "or start a local instance) or a cluster address; "
                                                                  "the summary is made here from every task's "
                                                                  "result, in task order."),
):
    """Plans every task with Uniform, 1-sample, Ours and GT oracle; replays against GT."""
    from tqdm import tqdm

    from mdjax import collide as C
    from mdjax import planning as P
    from mdjax.io import load_worlds, write_json
    from mdjax.tasks import read_tasks
    from mdjax_kernels.search import LabelBudgetExceeded
    from mdjax.runlock import check_output_file

    try:
        check_output_file(out, field="--out", inputs=[tasks, worlds, gt])  # before any work
        robot = C.RobotConfig(length=length, width=width, height=height, clearance=clearance)
        cfg = P.PlanConfig(robot=robot, grid=C.GridConfig(voxel=voxel, goal_radius=max(goal_radius, 0.25)),
                           num_nodes=num_nodes, k=O.aliased(neighbours, k_alias, default=30, flag="--neighbours",
                                                            alias_flag="--k"),
                           seed=seed, goal_radius=goal_radius, success_threshold=threshold, delta=delta,
                           holdout=holdout, roadmap=O.value(roadmap), search=O.value(search), refine=refine)
        if resamples < 1:
            raise ValueError(f"--resamples: expected a positive integer, got {resamples}")
        task_list = read_tasks(tasks, allow_path_outside=allow_path_outside)
        w, ids, visible = load_worlds(worlds, fuse_visible=fuse_visible)
        gt_pts, gt_ids = None, None
        if gt is not None:
            g, gt_ids, _ = load_worlds(gt)
            gt_pts = np.asarray(g.points)
            if gt_pts.shape[1] != 1:
                raise ValueError(f"--gt: expected one GT world per task (points [T, 1, M, 4]), "
                                 f"got shape {gt_pts.shape}")
        if ray_address is not None:
            jobs = []
            for i, task in enumerate(task_list):  # every input matched before any planning
                wi = _match(ids, task.task_id, w.points.shape[0], "--worlds", len(task_list))
                jobs.append((i, task, wi, _gt_world(task, gt_pts, gt_ids, len(task_list))))
            results = _plan_on_ray(ray_address, jobs, w, visible, cfg, progress=progress)
        else:
            results = []
            for i, task in enumerate(tqdm(task_list, desc="plan", unit="task", disable=not progress)):
                wi = _match(ids, task.task_id, w.points.shape[0], "--worlds", len(task_list))
                gt_world = _gt_world(task, gt_pts, gt_ids, len(task_list))
                try:
                    r = P.plan_task(task, w[wi], gt_world, visible=visible, config=cfg, task_index=i, vocab=w.vocab)
                    r.update(room=task.room, object=task.object, split=task.split)
                    results.append(r)
                except (ValueError, LabelBudgetExceeded) as e:
                    raise type(e)(f"task {task.task_id!r}: {e}") from None
        summary = P.summarize(results, num_resamples=resamples, cluster=cluster, delta=delta)
    except (ValueError, LabelBudgetExceeded) as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    from mdjax.provenance import stamp

    gt_files = {f"gt_points[{t.task_id}]": tasks.parent / t.gt_points_path for t in task_list
                if gt is None and t.gt_points_path is not None}
    report = stamp({"config": _config_json(cfg), "gt_format": GT_FORMAT, "tasks": results, "summary": summary},
                   inputs={"tasks": tasks, "worlds": worlds, "gt": gt, **gt_files})
    write_json(out, report)
    if ompl_log is not None:
        from mdjax.ompl_log import write_benchmark_log

        write_benchmark_log(report, ompl_log, name=out.stem)
        typer.echo(f"wrote {ompl_log} (OMPL benchmark log)")
    for line in format_table(summary):
        typer.echo(line)
    typer.echo(f"wrote {out}")


def _gt_world(task, gt_pts, gt_ids, num_tasks: int):
    if gt_pts is not None:
        return gt_pts[_match(gt_ids, task.task_id, gt_pts.shape[0], "--gt", num_tasks), 0]
    if task.gt_points is not None:
        return task.gt_points
    raise ValueError(f"task {task.task_id!r}: no GT world (give --gt or gt_points in the tasks file)")


def _plan_one(i, task, points, vocab, gt_world, visible, cfg) -> dict:
    """One task, as :func:`eval_plan` plans it without Ray (run in a Ray worker)."""
    from mdjax import planning as P
    from mdjax.worlds import Worlds
    from mdjax_kernels.search import LabelBudgetExceeded

    import jax.numpy as jnp

    try:
        r = P.plan_task(task, Worlds(jnp.asarray(points), vocab), gt_world, visible=visible, config=cfg,
                        task_index=i, vocab=vocab)
    except (ValueError, LabelBudgetExceeded) as e:
        raise ValueError(f"task {task.task_id!r}: {e}") from None
    r.update(room=task.room, object=task.object, split=task.split)
    return r


def _plan_on_ray(address: str, jobs, w, visible, cfg, *, progress: bool) -> list[dict]:
    """``eval plan --ray``: one Ray task per planning task (retried on a lost worker), results in task
    order (:func:`mdjax.raytools.run_remote`; Ray is imported only there, never without ``--ray``)."""
    from mdjax.raytools import run_remote

    calls = [(i, task, np.asarray(w.points[wi]), w.vocab, gt_world) for i, task, wi, gt_world in jobs]
    return run_remote(address, _plan_one, calls, shared=(visible, cfg), desc="plan (ray)", progress=progress)


def format_table(summary: dict) -> list[str]:
    """The printed planning table; every interval says what it covers."""
    def fmt(x):
        return "n/a" if x is None else f"{x:.3f}"

    def ivs(d):
        return f"{fmt(d['value'])} [{fmt(d['lo'])}, {fmt(d['hi'])}]"

    cl = summary["cluster"]
    lines = [f"planning: {summary['num_tasks']} tasks, {cl['num_clusters']} clusters (field {cl['field']!r}); "
             f"[lo, hi] = {round(100 * summary['level'])} % interval over tasks (cluster bootstrap)",
             *([f"WARNING: {cl['warning']}"] if cl.get("warning") else []),
             "means over ALL tasks (no path = robot stays at start: p_coll 0, chi 1); "
             "p_plan_in_sample is OPTIMISTIC (path selected on the same worlds)"]
    for m, row in summary["means"].items():
        ti = summary["task_intervals"][m]
        lines.append(f"  {m:11s} path_found {fmt(row['path_found'])}  p_tgt {ivs(ti['p_tgt'])}  "
                     f"p_coll {ivs(ti['p_coll'])}  d_tgt {fmt(row['d_tgt'])}  chi {ivs(ti['chi_gt'])}  "
                     f"C_f {fmt(row['c_f'])}  p_plan_in_sample(optimistic) {fmt(row['p_plan_in_sample'])}")
    lines.append("means over tasks WITH A PATH (per method)")
    for m, row in summary["means_with_path"].items():
        lines.append(f"  {m:11s} tasks {row['num_tasks']}  p_tgt {ivs(row['p_tgt'])}  p_coll {ivs(row['p_coll'])}  "
                     f"chi {ivs(row['chi_gt'])}  C_f {ivs(row['c_f'])}")
    for m, h in summary["p_plan_heldout"].items():
        s = h["all_tasks_simultaneous"]
        lines.append(f"  {m:11s} p_plan_heldout {ivs(h['mean'])} (tasks); replayed p_tgt {ivs(h['replayed_p_tgt'])} "
                     f"(tasks); per task ± {s['half_width']:.3f} for all {s['num_hypotheses']} tasks at once "
                     f"(family_wise, Hoeffding, delta {s['delta']})")
    fam = summary["paired_family"]
    lines.append(f"paired deltas ours − baseline: [lo, hi] over tasks; {{lo, hi}} family-wise "
                 f"(Bonferroni over the {fam['size']} paired differences)")
    for pair, d in summary["paired"].items():
        for f in ("p_tgt", "p_coll", "chi_gt"):
            e = d["bootstrap"][f]
            bf = e.get("bonferroni") or {"lo": None, "hi": None}
            lines.append(f"  {pair:20s} {f:7s} {fmt(e['mean_delta'])} [{fmt(e['lo'])}, {fmt(e['hi'])}] "
                         f"{{{fmt(bf['lo'])}, {fmt(bf['hi'])}}}  p_holm {fmt(e.get('p_holm'))}")
    return lines


def _config_json(cfg) -> dict:
    import dataclasses

    d = dataclasses.asdict(cfg)
    return {k: (v if not isinstance(v, float) or np.isfinite(v) else None) for k, v in d.items()}


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    del app
    eval_app.command("plan")(eval_plan)
