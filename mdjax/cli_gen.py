"""``mdjax eval gen`` and ``mdjax example``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from mdjax import cli_options as O
from mdjax import report


def _split(text: str, cast, field: str):
    try:
        return tuple(cast(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"{field}: expected a comma-separated list, got {text!r}") from None


def eval_gen(
    tasks: Path = typer.Option(..., "--tasks", help="Tasks JSON Lines file."),
    worlds: Path = typer.Option(..., "--worlds", help="Worlds .npz (points [T,N,M,4], task_ids [T])."),
    out: Path = typer.Option(..., "--out", help="Write the JSON report here (atomically)."),
    budgets: Optional[str] = typer.Option(None, "--budgets", help=f"Sample budgets K, comma-separated "
                                                                  f"(default {O.PAPER_BUDGETS}); budgets above "
                                                                  "the N sampled worlds are clipped to N."),
    budgets_alias: Optional[str] = typer.Option(None, "--K", hidden=True, help="Alias of --budgets."),
    tau: str = typer.Option("0.25,0.5,1.0", "--tau", help="OPR tolerances in metres, comma-separated."),
    instance_voxel: Optional[float] = typer.Option(None, "--instance-voxel",
                                                   help="Instance-splitting voxel (m) (default 0.1)."),
    voxel_alias: Optional[float] = typer.Option(None, "--voxel", hidden=True, help="Alias of --instance-voxel."),
    chamfer: O.ChamferMode = typer.Option("exact", help="Chamfer mode."),
    chamfer_voxel: float = typer.Option(0.05, help="Grid-mode Chamfer voxel h (a priori error <= 3*sqrt(3)*h)."),
    chamfer_form: O.ChamferForm = typer.Option("diff", help="Exact-mode distances: diff (exact) | dot (~3x faster)."),
    delta: float = typer.Option(0.05, help="Interval miss probability."),
    interval: O.IntervalMethod = typer.Option("hoeffding", help="Monte-Carlo interval of the indicators."),
    task_batch: int = typer.Option(8, help="Tasks per jitted chunk."),
    fuse_visible: bool = typer.Option(O.FUSE_VISIBLE, help=O.FUSE_VISIBLE_HELP),
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint directory (resume an interrupted run)."),
    metrics: Optional[str] = typer.Option(None, help="Registered metrics to report (default: all)."),
    plugin: Optional[list[Path]] = typer.Option(None, "--plugin", help="Python file registering extra metrics on "
                                                                      "mdjax.registry.METRICS (repeatable); "
                                                                      "installed 'mdjax.metrics' entry points are "
                                                                      "loaded too."),
    d_target: O.DTarget = typer.Option("instance", "--d-target",
                                 help="Placement distance to: instance (the task's own GT box 0, paper) | class "
                                      "(nearest GT box of the class)."),
    deterministic: bool = typer.Option(False, help="One-hypothesis worlds (N = 1): no Monte-Carlo interval."),
    cluster: str = typer.Option("context", help="Task field naming the bootstrap cluster of the task-level "
                                                "intervals (tasks without it: their own cluster; 'task': none)."),
    family: O.Family = typer.Option("bonferroni", help="Simultaneous per-task intervals."),
    resamples: int = typer.Option(2000, help="Bootstrap resamples of the task-level intervals."),
    stop_width: Optional[float] = typer.Option(
        None, "--stop-width", help="Report per task the N at which 'stop when the anytime-valid interval's width "
                                   "<= EPS' stops, and the interval there."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    allow_path_outside: bool = typer.Option(False, help="Allow gt_points paths outside the tasks file's folder."),
    ray_address: Optional[str] = typer.Option(None, "--ray", help="Compute each chunk of --task-batch tasks as a "
                                              "Ray task: 'auto' (attach to or start a local instance) or a "
                                              "cluster address; the report equals the run without Ray."),
):
    """Generative metrics (p_det, mOPR/bOPR over K x tau, energy, Chamfer, D_sem, coverage).

    Every interval says what it covers: mc_worlds (Monte-Carlo over the sampled worlds, tasks fixed),
    tasks (bootstrap over tasks, clustered by --cluster), family_wise (simultaneous over a family).
    """
    import dataclasses

    from mdjax.generative import GenConfig, evaluate_gen
    from mdjax.io import load_worlds, write_json
    from mdjax.plugins import metric_plugins
    from mdjax.runlock import check_output_file, check_run_dir
    from mdjax.tasks import read_tasks

    try:
        # every output path is checked before any work
        check_output_file(out, field="--out", inputs=[tasks, worlds])
        if checkpoint is not None:
            check_run_dir(checkpoint, field="--checkpoint")
            if out.absolute().is_relative_to(checkpoint.absolute()):
                raise ValueError(f"--out: expected a path outside the checkpoint directory, got {out}")
        ks = O.parse_list(O.aliased(budgets, budgets_alias, default=O.PAPER_BUDGETS, flag="--budgets",
                                    alias_flag="--K"), int, "--budgets")
        voxel = O.aliased(instance_voxel, voxel_alias, default=0.10, flag="--instance-voxel", alias_flag="--voxel")
        cfg = GenConfig(ks=ks, taus=_split(tau, float, "tau"), voxel=voxel, chamfer=O.value(chamfer),
                        chamfer_voxel=chamfer_voxel, chamfer_form=O.value(chamfer_form), delta=delta,
                        interval=O.value(interval), task_batch=task_batch,
                        metrics=None if metrics is None else _split(metrics, str, "metrics"),
                        d_target=O.value(d_target), deterministic=deterministic, cluster=cluster,
                        family=O.value(family), num_resamples=resamples, stop_width=stop_width)
        task_list = read_tasks(tasks, allow_path_outside=allow_path_outside)
        check_output_file(out, field="--out", inputs=[tasks.parent / t.gt_points_path for t in task_list
                                                      if t.gt_points_path is not None])
        w, ids, _ = load_worlds(worlds, fuse_visible=fuse_visible)
        clipped, note = O.clip_budgets(cfg.ks, int(w.points.shape[1]))
        if note is not None:
            typer.echo(note, err=True)
            cfg = dataclasses.replace(cfg, ks=clipped)
        with metric_plugins(plugin or ()):
            result = evaluate_gen(task_list, w, task_ids=ids, config=cfg, checkpoint_dir=checkpoint,
                                  progress=progress, ray=ray_address)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    try:
        from mdjax.provenance import stamp

        gt_files = {f"gt_points[{t.task_id}]": tasks.parent / t.gt_points_path for t in task_list
                    if t.gt_points_path is not None}
        write_json(out, stamp(result, inputs={"tasks": tasks, "worlds": worlds, **gt_files}))
    except OSError as e:
        typer.echo(f"error: --out: could not write {out}: {e.strerror or e}", err=True)
        raise typer.Exit(1)
    typer.echo(report.gen_table(result))
    typer.echo(interval_table(result))
    typer.echo(f"wrote {out}")


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def _at(x, j):
    for i in j or ():
        if not isinstance(x, list):
            break
        x = x[i]
    return x


def _span(iv, j=None) -> str:
    """``[lo, hi]`` of an interval record (``n/a`` where it is undefined, e.g. no Monte-Carlo error)."""
    if not iv:
        return "-"
    lo, hi = _at(iv.get("lo"), j), _at(iv.get("hi"), j)
    if lo is None or hi is None:
        return "n/a"
    return f"[{_fmt(lo)}, {_fmt(hi)}]"


def interval_table(result: dict) -> str:
    """The aggregates with both intervals, each column named by what it covers."""
    agg = result["aggregate"]
    ivs = agg.get("intervals") or {}
    rows = []
    ks, taus = result["K"], result["tau"]
    for name, iv in ivs.items():
        val = iv["value"]
        if isinstance(val, list):
            if name in ("mOPR", "bOPR"):
                cells = [(f"{name}@K={ks[-1]},tau={taus[-1]:g}", val[-1][-1], (len(ks) - 1, len(taus) - 1))]
            else:
                cells = [(f"{name}@K={ks[-1]}", val[-1], (len(ks) - 1,))]
        else:
            cells = [(name, val, None)]
        for label, v, j in cells:
            rows.append([label, _fmt(_at(v, j) if j is None else v), _span(iv.get("mc_worlds"), j),
                         _span(iv.get("tasks"), j)])
    if not rows:
        return ""
    lab = agg.get("interval_labels", {})
    head = report.table(["metric", "value", "95% mc_worlds", "95% tasks"], rows)
    notes = [f"mc_worlds: {lab.get('mc_worlds', '')}", f"tasks: {lab.get('tasks', '')}",
             "per-task families: " + ", ".join(f"{f['family']} (size {f['size']}, {f['method']})"
                                               for f in (agg.get("families") or {}).values()),
             agg.get("energy_note", "")] + [f"warning: {w}" for w in agg.get("warnings") or []]
    stop = agg.get("stopping")
    if stop:
        for name, st in stop.items():
            notes.append(f"stop-width {st['eps']:g} on {name}: {st['num_stopped']}/{st['num_tasks']} tasks stop, "
                         f"median N {_fmt(st['median_n_stop'])} ({st['method']})")
    return head + "\n" + "\n".join(n for n in notes if n)


def example(
    out: Path = typer.Argument(..., help="Directory to write tasks.jsonl, worlds.npz and gt/*.npy."),
    tasks: int = typer.Option(6, help="Number of tasks."),
    worlds: int = typer.Option(16, help="Sampled worlds per task."),
    seed: int = typer.Option(0, help="Random seed."),
):
    """Writes the small built-in example dataset (seeded, procedural)."""
    from mdjax.example import write_example

    try:
        info = write_example(out, num_tasks=tasks, num_worlds=worlds, seed=seed)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    typer.echo(json.dumps(info))


BASELINES = ("no_generation", "uniform_random", "centroid_box", "frontier_box", "object_everywhere",
             "everything_everywhere", "gt_oracle")


def baseline(
    name: str = typer.Argument(..., help=f"One of: {', '.join(BASELINES)}."),
    tasks: Path = typer.Option(..., "--tasks", help="Tasks JSON Lines file."),
    out: Path = typer.Option(..., "--out", help="Worlds .npz to write (points [T,N,M,4], task_ids)."),
    samples: Optional[int] = typer.Option(
        None, help="Samples per task: uniform_random draws (default 100); the one-hypothesis baselines write one "
                   "world by default, and SAMPLES identical copies when given (copies are not independent "
                   "samples: evaluate them with --deterministic)."),
    seed: int = typer.Option(0, help="Seed (uniform_random)."),
):
    """Writes a SPEC §4 baseline as a worlds file, to evaluate with ``mdjax eval gen``."""
    from mdjax import baselines
    from mdjax.io import save_worlds
    from mdjax.tasks import read_tasks
    from mdjax.worlds import pad_clouds

    from mdjax.runlock import check_output_file

    if name not in BASELINES:
        typer.echo(f"error: baseline: expected one of {BASELINES}, got {name!r}", err=True)
        raise typer.Exit(2)
    try:
        check_output_file(out, field="--out", inputs=[tasks])
        if samples is None:
            samples = 1 if name in baselines.DETERMINISTIC else 100
        if samples < 1:
            raise ValueError(f"--samples: expected an integer >= 1, got {samples}")
        task_list = read_tasks(tasks)
        fn = getattr(baselines, name)
        kw = {"num_samples": samples}
        if name == "uniform_random":
            kw["seed"] = seed
        worlds = [fn(t, **kw) for t in task_list]
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    m = max(w.shape[1] for w in worlds)
    points = np.stack([pad_clouds(list(w), m) for w in worlds])
    save_worlds(out, points, task_ids=[t.task_id for t in task_list])
    typer.echo(f"wrote {out}: points {list(points.shape)}")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    eval_app.command("gen")(eval_gen)
    app.command("example")(example)
    app.command("baseline")(baseline)
