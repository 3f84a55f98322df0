"""``mdjax reproduce``: the SynthDoor benchmark end to end (:mod:`mdjax.reproduce`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer


def reproduce(
    out: Path = typer.Option(..., "--out", help="Run directory (created; an interrupted run resumes here)."),
    quick: bool = typer.Option(False, "--quick", help="10 contexts, N = 32 (at most ~10 min on 2 cores)."),
    contexts: Optional[int] = typer.Option(None, help="Benchmark contexts (default 100; quick 10)."),
    samples: Optional[int] = typer.Option(None, help="Worlds per task N (default 100; quick 32)."),
    seed: int = typer.Option(0, help="Benchmark / sampler / planner seed."),
    methods: Optional[str] = typer.Option(None, help="World sources to evaluate, comma-separated names of mdjax.sources.SOURCES (default: all of mdjax.reproduce.config.DEFAULT_METHODS: the room prior, the λ sweep misspecified_025…_100, continuation, perception and every baseline)."),
    plan: bool = typer.Option(True, help="Run the planning evaluation."),
    gate: bool = typer.Option(True, help="Run the gate study."),
    plan_nodes: Optional[int] = typer.Option(None, help="PRM nodes (default 3000; quick 1500)."),
    shard_tasks: int = typer.Option(8, help="Tasks per resumable shard."),
    max_points: Optional[int] = typer.Option(None, help="Cap on points per sampled world."),
    force: bool = typer.Option(False, help="Discard a previous run in OUT made with other settings."),
    progress: bool = typer.Option(True, help="Show progress bars."),
    workers: int = typer.Option(0, help="Processes for the gen stage, whole sources each (0: one per CPU, at most 4, as memory allows; 1: in this process). Results do not depend on it."),
):
    """Generates SynthDoor, runs every sampler and baseline, the generative and planning
    evaluations and the gate study, and writes OUT/ with every table and figure, index.html
    and summary.json."""
    import jax

    from mdjax.reproduce import ReproduceConfig, reproduce as run

    # the command line's persistent cache (~/.cache/mdjax/jax unless named), so a later run, in any OUT,
    # loads the kernels an earlier one compiled; with none ('off', or no writable home) the run's own
    # directory: reproduce drops its in-process executables once enough have accumulated
    # (mdjax.reproduce.generation.drop_compiled) and later sources reload them from the cache
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(out / "state" / "jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # every kernel, not only >= 1 s

    try:
        kw = dict(seed=seed, plan=plan, gate=gate, shard_tasks=shard_tasks, max_points=max_points)
        for name, v in (("contexts", contexts), ("samples", samples), ("plan_nodes", plan_nodes)):
            if v is not None:
                kw[name] = v
        if methods is not None:
            kw["methods"] = tuple(m.strip() for m in methods.split(",") if m.strip())
        cfg = ReproduceConfig.quick(**kw) if quick else ReproduceConfig(**kw)
        summary = run(out, cfg, force=force, progress=progress, workers=workers)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    for c in summary["checks"]:
        typer.echo(f"[{'ok' if c['holds'] else 'FAILS'}] {c['check']}: {json.dumps(c['detail'])}")
    typer.echo(stage_split(out))
    typer.echo(f"wrote {out / 'summary.json'} and {out / 'index.html'}")


def stage_split(out: Path) -> str:
    """One line: this call's seconds per stage (``state/runtime.json``) and the gen stage's workers."""
    rt = json.loads((out / "state" / "runtime.json").read_text())
    parts = [f"{k} {v:.0f} s" for k, v in rt.get("stages_s_this_call", {}).items()]
    w = rt.get("gen_workers_this_call")
    total = sum(rt.get("stages_s_this_call", {}).values())
    return f"time this call: {', '.join(parts)} (total {total:.0f} s" + (f"; gen on {w} workers)" if w else ")")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    app.command("reproduce")(reproduce)
