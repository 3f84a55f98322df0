"""The ``mdjax`` command line (typer).

Sub-command modules register themselves through ``register(app, eval_app)``.
"""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="mdjax: planning and evaluation over sampled, semantically labelled 3D worlds.")
eval_app = typer.Typer(add_completion=False, no_args_is_help=True, help="Evaluate sampled worlds against GT.")
app.add_typer(eval_app, name="eval")


def _register_all() -> None:
    import importlib

    for name in ("mdjax.cli_gen", "mdjax.cli_collide", "mdjax.cli_plan", "mdjax.cli_synthdoor", "mdjax.cli_reproduce",
                 "mdjax.cli_matterport", "perception.cli"):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(app, eval_app)


_register_all()

if __name__ == "__main__":
    app()
