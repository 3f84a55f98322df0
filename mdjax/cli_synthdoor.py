"""``mdjax synthdoor generate`` and ``mdjax synthdoor sample`` (any registered world source, :mod:`mdjax.sources`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

QUICK_CONTEXTS = 10


def generate(
    out: Path = typer.Option(..., "--out", help="Benchmark directory to write."),
    contexts: int = typer.Option(100, "--contexts", help="Number of doorway contexts (10 queries each)."),
    seed: int = typer.Option(0, "--seed", help="Benchmark seed."),
    quick: bool = typer.Option(False, "--quick", help=f"Small variant: {QUICK_CONTEXTS} contexts."),
    width: int = typer.Option(320, help="Render width (pixels)."),
    height: int = typer.Option(256, help="Render height (pixels)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
):
    """Generates the SynthDoor benchmark (tasks, queries, contexts, GT and visible clouds, images)."""
    from mdjax.synthdoor.generator import GeneratorConfig, write_benchmark

    try:
        cfg = GeneratorConfig(width=width, height=height)
        manifest = write_benchmark(out, contexts=QUICK_CONTEXTS if quick else contexts, seed=seed, config=cfg,
                                   progress=progress)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    typer.echo(json.dumps({k: manifest[k] for k in ("contexts", "queries", "tasks", "seconds")}))


def sample(
    bench: Path = typer.Option(..., "--bench", help="Benchmark directory (from `synthdoor generate`)."),
    method: str = typer.Option(..., "--method", help="A world source of mdjax.sources.SOURCES: room_prior, noisy_oracle, perception (render-backed perception chain), the baselines (uniform, centroid, frontier, no_generation, object_everywhere, everything_everywhere, gt_oracle; one-hypothesis baselines write N = 1)."),
    out: Path = typer.Option(..., "--out", help="Worlds .npz to write (points [T,N,M,4], task_ids)."),
    samples: int = typer.Option(100, "--samples", help="Worlds per task (N)."),
    seed: int = typer.Option(0, "--seed", help="Sampler seed."),
    max_points: Optional[int] = typer.Option(None, "--max-points", help="Cap on points per world (M)."),
    miss: float = typer.Option(0.2, help="noisy_oracle: miss rate."),
    jitter: float = typer.Option(0.3, help="noisy_oracle: horizontal jitter std (m)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
):
    """Samples N worlds per task with a registered world source and writes a worlds file."""
    import inspect

    from mdjax.sources import SOURCES
    from mdjax.synthdoor.sample import write_samples

    try:
        accepted = inspect.signature(SOURCES.get(method).fn).parameters
        params = {k: v for k, v in (("miss", miss), ("jitter", jitter)) if k in accepted}
        info = write_samples(bench, method, out, num_samples=samples, seed=seed, max_points=max_points,
                             progress=progress, **params)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    typer.echo(json.dumps(info))


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Adds the ``synthdoor`` command group to the ``mdjax`` app."""
    sd = typer.Typer(add_completion=False, no_args_is_help=True, help="SynthDoor procedural doorway benchmark.")
    sd.command("generate")(generate)
    sd.command("sample")(sample)
    app.add_typer(sd, name="synthdoor")
