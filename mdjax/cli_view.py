"""``mdjax view`` (a rerun recording of one task) and ``mdjax export --ply`` (one world as a PLY cloud)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def view_cmd(
    tasks: Path = typer.Option(..., "--tasks", help="Tasks JSON Lines file."),
    worlds: Path = typer.Option(..., "--worlds", help="Worlds .npz (points [T,N,M,4], task_ids, visible)."),
    task: Optional[str] = typer.Option(None, "--task", help="Task id (default: the file's first)."),
    plan: Optional[Path] = typer.Option(None, "--plan", help="eval plan report of these tasks: roadmap, paths, "
                                                             "GT replay."),
    gt: Optional[Path] = typer.Option(None, "--gt", help="GT worlds .npz (points [T,1,M,4], task_ids); default: "
                                                         "the task's gt_points."),
    samples: int = typer.Option(8, "--samples", help="Sampled worlds on the 'sample' timeline (at most N)."),
    roadmap: bool = typer.Option(True, help="Rebuild and show the shared roadmap (with --plan)."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write the recording to FILE.rrd (no window)."),
    png: Optional[Path] = typer.Option(None, "--png", help="Also draw the same entities to FILE.png (matplotlib, "
                                                           "3D and top-down; alone: no recording, no window)."),
    max_points: Optional[int] = typer.Option(None, "--max-points", help="Cap every cloud at this many points "
                                                                        "(seeded uniform draw; targets kept whole)."),
):
    """One task in 3D with rerun: clouds, GT boxes, sampled worlds, target instances, roadmap, paths, replay."""
    from mdjax import viewer

    try:
        counts = viewer.record(tasks, worlds, task_id=task, plan_path=plan, gt_path=gt, samples=samples,
                               roadmap=roadmap, save=save, spawn=save is None and png is None,
                               max_points=max_points, png=png)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    for path, n in counts.items():
        typer.echo(f"  {path}: {n}")
    if save is not None:
        typer.echo(f"wrote {save} (open it with: rerun {save})")
    if png is not None:
        typer.echo(f"wrote {png}")


def export_cmd(
    worlds: Path = typer.Option(..., "--worlds", help="Worlds .npz."),
    ply: Path = typer.Option(..., "--ply", help="Write this PLY point cloud (atomically)."),
    task: Optional[str] = typer.Option(None, "--task", help="Task id (needed for a multi-task file)."),
    sample: int = typer.Option(0, "--sample", help="Which sampled world (0-based)."),
    fuse_visible: bool = typer.Option(True, help="Fuse the worlds file's 'visible' (observed) cloud into every "
                                                 "sampled world."),
):
    """One sampled world as a PLY point cloud (xyz, colour by label, label)."""
    from mdjax import viewer

    try:
        n = viewer.export_ply(worlds, ply, task=task, sample=sample, fuse_visible=fuse_visible)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    typer.echo(f"wrote {ply}: {n} points")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    app.command("view")(view_cmd)
    app.command("export")(export_cmd)
