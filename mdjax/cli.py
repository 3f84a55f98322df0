"""The ``mdjax`` command line (typer).

Sub-command modules register themselves through ``register(app, eval_app)``; those of packages above
mdjax (perception) are announced through the ``mdjax.cli`` entry-point group.
"""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=True, no_args_is_help=True,
                  help="mdjax: planning and evaluation over sampled, semantically labelled 3D worlds.")
eval_app = typer.Typer(add_completion=False, no_args_is_help=True, help="Evaluate sampled worlds against GT.")
app.add_typer(eval_app, name="eval")


@app.callback()
def _main(ctx: typer.Context, compile_cache: str = typer.Option(
        None, "--compile-cache", envvar="MDJAX_COMPILE_CACHE", show_default="~/.cache/mdjax/jax",
        help="Directory of JAX's persistent compilation cache ('off': none): a later run of the same shapes "
             "loads its compiled kernels instead of compiling them. Results do not depend on it.")) -> None:
    from mdjax import compile_cache as cc
    from mdjax import trace_cache

    try:
        path = cc.configure(compile_cache)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--compile-cache") from None
    # traced kernels beside the compiled ones (mdjax.trace_cache), for this command only
    ctx.with_resource(trace_cache.active(trace_cache.for_compile_cache(path)))


def _register_all() -> None:
    import importlib

    from importlib.metadata import entry_points

    for name in ("mdjax.cli_gen", "mdjax.cli_collide", "mdjax.cli_plan", "mdjax.cli_synthdoor", "mdjax.cli_reproduce",
                 "mdjax.cli_matterport", "mdjax.cli_results", "mdjax.cli_view"):
        importlib.import_module(name).register(app, eval_app)
    # command groups of packages above mdjax (perception), announced in pyproject.toml; never imported by name
    for ep in entry_points(group="mdjax.cli"):
        try:
            mod = ep.load()
        except ModuleNotFoundError as e:
            if e.name and ep.value.startswith(e.name):
                continue
            raise
        mod.register(app, eval_app)


_register_all()

if __name__ == "__main__":
    app()
