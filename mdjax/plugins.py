"""User metrics from outside the package: ``eval gen --plugin FILE.py`` and the ``mdjax.metrics`` entry points.

A plugin file is plain Python that registers metrics on :data:`mdjax.registry.METRICS` with the
decorator (the registry's module docstring has an example)::

    # my_metrics.py
    import jax.numpy as jnp
    from mdjax.registry import METRICS

    @METRICS.register("target_high", indicator=True)
    def target_high(points, task):
        \"\"\"1[some target point lies above 1 m].\"\"\"
        lab = jnp.round(points[:, 3]).astype(jnp.int32)
        return jnp.any((lab == task.label) & (points[:, 2] > 1.0))

An installed package announces metrics through the entry-point group ``mdjax.metrics``; each entry point
names a callable ``register(registry)`` that adds its metrics to the registry it is given (a callable, not a
module, so it can register again into a fresh registry)::

    [project.entry-points."mdjax.metrics"]
    my_metrics = "my_package.metrics:register"

:func:`metric_plugins` loads both for the duration of one evaluation and removes what they added afterwards,
so running twice in one process (tests, notebooks) does not collide with itself.
"""

from __future__ import annotations

import contextlib
import importlib.util
import itertools
from collections.abc import Iterator, Sequence
from importlib.metadata import entry_points
from pathlib import Path

GROUP = "mdjax.metrics"
_counter = itertools.count()


def _load_file(path: Path) -> None:
    if path.suffix != ".py" or not path.is_file():
        raise ValueError(f"--plugin: expected an existing Python file (.py), got {path}")
    spec = importlib.util.spec_from_file_location(f"mdjax_plugin_{next(_counter)}_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ValueError as e:
        raise ValueError(f"--plugin {path}: {e}") from None
    except Exception as e:  # a plugin's own bug: name the file, keep the cause
        raise ValueError(f"--plugin {path}: failed to load: {type(e).__name__}: {e}") from e


@contextlib.contextmanager
def metric_plugins(paths: Sequence[str | Path] = (), *, registry=None, use_entry_points: bool = True
                   ) -> Iterator[list[str]]:
    """Registers the metrics of plugin files and ``mdjax.metrics`` entry points; yields their names.

    On exit every metric added here is removed from ``registry`` (default :data:`mdjax.registry.METRICS`).
    """
    from mdjax.registry import METRICS

    registry = METRICS if registry is None else registry
    before = set(registry.names())
    try:
        if use_entry_points:
            for ep in entry_points(group=GROUP):
                fn = ep.load()
                if not callable(fn):
                    raise ValueError(f"entry point {GROUP}:{ep.name}: expected a callable register(registry), "
                                     f"got {type(fn).__name__}")
                fn(registry)
        for p in paths:
            _load_file(Path(p))
        yield [n for n in registry.names() if n not in before]
    finally:
        for n in [n for n in registry.names() if n not in before]:
            registry.remove(n)


__all__ = ["GROUP", "metric_plugins"]
