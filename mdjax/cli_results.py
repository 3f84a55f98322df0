"""``mdjax results collect``: a run's JSON reports as one tidy table (CSV or Parquet)."""

from __future__ import annotations

from pathlib import Path

import typer


def collect_cmd(
    run_dir: Path = typer.Argument(..., help="Run folder (mdjax reproduce --out, or a folder of eval gen / eval "
                                             "plan JSON reports), or one report."),
    out: Path = typer.Option(..., "--out", help="results.csv or results.parquet (pyarrow), written atomically."),
):
    """One row per task x method x metric x K x tau with the interval columns (mdjax.results)."""
    from mdjax import results

    try:
        rows = results.collect(run_dir)
        results.write(rows, out)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    sources = sorted({r["source"] for r in rows})
    typer.echo(f"wrote {out}: {len(rows)} rows from {len(sources)} reports ({', '.join(sources[:4])}"
               f"{', ...' if len(sources) > 4 else ''})")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    results_app = typer.Typer(add_completion=False, no_args_is_help=True,
                              help="Tidy tables of a run's results (pandas / seaborn ready).")
    results_app.command("collect")(collect_cmd)
    app.add_typer(results_app, name="results")
