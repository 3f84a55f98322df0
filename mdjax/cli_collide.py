"""``mdjax collide``: per-world collision verdicts of SE(2) poses.

``mdjax collide --worlds W.npz --configs C.npy --out O.npy`` reads a one-task
worlds file (``points`` ``[N M 4]`` or ``[1 N M 4]``; ``--task`` picks one
task of a multi-task file), poses ``C: [B, 3]`` float ``(x, y, θ)``, and
writes ``O: [B, N]`` bool (True: the pose may collide in that world; the
verdict is sound, see :mod:`kernels.collision`) atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer

from mdjax import cli_options as O


def _parse_polygon(text: str) -> np.ndarray:
    try:
        pts = [[float(v) for v in p.split(",")] for p in text.replace(" ", "").split(";") if p]
        arr = np.asarray(pts, np.float64)
    except ValueError:
        raise ValueError(f"--polygon: expected 'x,y;x,y;x,y...', got {text!r}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"--polygon: expected 'x,y;x,y;x,y...', got {text!r}")
    return arr


def _parse_bounds(text: str) -> np.ndarray:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4 or not (v[0] < v[2] and v[1] < v[3]):
        raise ValueError(f"--bounds: expected 'xmin,ymin,xmax,ymax' with min < max, got {text!r}")
    return np.array([[v[0], v[1]], [v[2], v[1]], [v[2], v[3]], [v[0], v[3]]], np.float64)


def collide_cmd(
    worlds: Path = typer.Option(..., "--worlds", help="worlds .npz (one task, or pick one with --task)"),
    configs: Path = typer.Option(..., "--configs", help=".npy [B, 3] float poses (x, y, theta)"),
    out: Path = typer.Option(..., "--out", help="output .npy [B, N] bool (True = may collide)"),
    task: Optional[str] = typer.Option(None, "--task", help="task id (or index) in a multi-task file"),
    length: float = typer.Option(0.34, help="footprint length along the heading (m)"),
    width: float = typer.Option(0.33, help="footprint width (m)"),
    height: float = typer.Option(1.4, help="top of the height band = robot height (m)"),
    clearance: float = typer.Option(0.20, help="bottom of the height band (m); lower points are ignored"),
    voxel: float = typer.Option(O.VOXEL, help=O.VOXEL_HELP),
    bins: int = typer.Option(64, help="orientation bins over the full turn (method cspace)"),
    subdiv: int = typer.Option(2, help="C-space cells per voxel edge (method cspace)"),
    method: O.CollideMethod = typer.Option("exact", help="exact (voxel-exact footprint test) or cspace (per-bin "
                                                         "C-space)"),
    polygon: Optional[str] = typer.Option(None, help="convex search polygon 'x,y;x,y;...' (default: points' xy box)"),
    bounds: Optional[str] = typer.Option(None, help="search box 'xmin,ymin,xmax,ymax' (alternative to --polygon)"),
    fuse_visible: bool = typer.Option(O.FUSE_VISIBLE, help=O.FUSE_VISIBLE_HELP),
    allow_outside: bool = typer.Option(False, help="poses outside the volume: judge colliding instead of failing"),
) -> None:
    """Writes the [B, N] collision verdicts of poses in every sampled world."""
    from mdjax import collide as C
    from mdjax.io import atomic_path, load_worlds
    from mdjax.runlock import check_output_file
    from mdjax.tasks import SearchVolume

    try:
        check_output_file(out, field="--out", inputs=[worlds, configs])
        ws, ids, _ = load_worlds(worlds, fuse_visible=fuse_visible)
        t = ws.points.shape[0]
        if task is None:
            if t != 1:
                raise ValueError(f"--task: the worlds file holds {t} tasks; pick one with --task")
            index = 0
        elif ids is not None and task in ids:
            index = ids.index(task)
        elif task.isdigit() and int(task) < t:
            index = int(task)
        else:
            raise ValueError(f"--task: expected one of {ids if ids else list(range(t))}, got {task!r}")
        if not configs.is_file():
            raise ValueError(f"--configs: expected an existing .npy file, got {configs}")
        try:
            cfg = np.load(configs, allow_pickle=False)
        except Exception as e:
            raise ValueError(f"--configs: could not read {configs}: {e}") from None
        if polygon is not None and bounds is not None:
            raise ValueError("--polygon/--bounds: give at most one")
        poly = _parse_polygon(polygon) if polygon else (_parse_bounds(bounds) if bounds else None)
        volume = None if poly is None else {"polygon": poly.tolist(), "z": [clearance, height]}
        robot = C.RobotConfig(length=length, width=width, height=height, clearance=clearance)
        grid = C.GridConfig(voxel=voxel, bins=bins, subdiv=subdiv, method=O.value(method))
        if volume is not None:
            volume = SearchVolume.parse(volume, field="--polygon")
        cs = C.build_cspace(ws[index], volume, robot=robot, grid=grid, require_floor=False)
        verdict = C.collides(cfg, cs, check_volume=not allow_outside)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(code=2)
    with atomic_path(out, suffix=".npy") as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, verdict.astype(bool))
    typer.echo(f"wrote {out}: {verdict.shape[0]} poses x {verdict.shape[1]} worlds, "
               f"p_coll mean {verdict.mean():.3f}")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    del eval_app
    app.command("collide")(collide_cmd)
