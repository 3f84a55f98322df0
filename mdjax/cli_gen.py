"""``mdjax eval gen`` and ``mdjax example``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer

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
    k: str = typer.Option("1,2,4,8,16,32,64,100", "--K", help="Sample budgets, comma-separated (each <= N)."),
    tau: str = typer.Option("0.25,0.5,1.0", "--tau", help="OPR tolerances in metres, comma-separated."),
    voxel: float = typer.Option(0.10, help="Instance-splitting voxel (m)."),
    chamfer: str = typer.Option("exact", help="Chamfer mode: exact | grid | none."),
    chamfer_voxel: float = typer.Option(0.05, help="Grid-mode Chamfer voxel h (a priori error <= 3*sqrt(3)*h)."),
    chamfer_form: str = typer.Option("diff", help="Exact-mode distances: diff (exact) | dot (~3x faster)."),
    delta: float = typer.Option(0.05, help="Interval miss probability."),
    interval: str = typer.Option("hoeffding", help="hoeffding | wilson | clopper_pearson | bernstein."),
    task_batch: int = typer.Option(8, help="Tasks per jitted chunk."),
    fuse_visible: bool = typer.Option(False, help="Fuse the file's 'visible' cloud into every world."),
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint directory (resume an interrupted run)."),
    metrics: Optional[str] = typer.Option(None, help="Registered metrics to report (default: all)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    allow_path_outside: bool = typer.Option(False, help="Allow gt_points paths outside the tasks file's folder."),
):
    """Generative metrics (p_det, mOPR/bOPR over K x tau, energy, Chamfer, D_sem, coverage)."""
    from mdjax.generative import GenConfig, evaluate_gen
    from mdjax.io import load_worlds, write_json
    from mdjax.runlock import check_output_file, check_run_dir
    from mdjax.tasks import read_tasks

    try:
        # every output path is checked before any work
        check_output_file(out, field="--out", inputs=[tasks, worlds])
        if checkpoint is not None:
            check_run_dir(checkpoint, field="--checkpoint")
            if out.absolute().is_relative_to(checkpoint.absolute()):
                raise ValueError(f"--out: expected a path outside the checkpoint directory, got {out}")
        cfg = GenConfig(ks=_split(k, int, "K"), taus=_split(tau, float, "tau"), voxel=voxel, chamfer=chamfer,
                        chamfer_voxel=chamfer_voxel, chamfer_form=chamfer_form, delta=delta, interval=interval,
                        task_batch=task_batch,
                        metrics=None if metrics is None else _split(metrics, str, "metrics"))
        task_list = read_tasks(tasks, allow_path_outside=allow_path_outside)
        check_output_file(out, field="--out", inputs=[tasks.parent / t.gt_points_path for t in task_list
                                                      if t.gt_points_path is not None])
        w, ids, _ = load_worlds(worlds, fuse_visible=fuse_visible)
        result = evaluate_gen(task_list, w, task_ids=ids, config=cfg, checkpoint_dir=checkpoint, progress=progress)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    try:
        write_json(out, result)
    except OSError as e:
        typer.echo(f"error: --out: could not write {out}: {e.strerror or e}", err=True)
        raise typer.Exit(1)
    typer.echo(report.gen_table(result))
    typer.echo(f"wrote {out}")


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
    samples: int = typer.Option(100, help="Samples per task (uniform_random draws; others tile copies)."),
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
