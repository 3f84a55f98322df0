"""World sources: every sampler and baseline as one registered function.

A *world source* turns one task (and, where it needs one, the task's context
record) into worlds, each ``f32[M_i 4]`` rows ``(x, y, z, label)``. Every
consumer (``mdjax reproduce``, ``mdjax synthdoor sample``, the tables) reads
the names and flags from :data:`SOURCES`, so a new sampler is one function in
one file::

    import numpy as np
    from mdjax.sources import SOURCES

    @SOURCES.register("target_at_start", deterministic=True)
    def target_at_start(task, context, num_worlds, rng, **params):
        \"\"\"One box-sized blob of the queried label at the robot start.\"\"\"
        xyz = np.asarray(task.start, np.float32)[None] + rng.uniform(-0.2, 0.2, (50, 3)).astype(np.float32)
        return [np.c_[xyz, np.full(50, task.label, np.float32)]]

Signature: ``fn(task, context, num_worlds, rng, **params) -> list of f32[M_i 4]``
with ``task`` an :class:`mdjax.tasks.Task`, ``context`` the context record
(a dict from a SynthDoor ``contexts.jsonl`` with ``visible_points`` loaded,
or ``None`` where the source does not need one), ``num_worlds`` N ≥ 1 and
``rng`` a :class:`numpy.random.Generator` (the only randomness a source may
use, so a run is reproducible from its seed).

Flags of :meth:`SourceRegistry.register` (each stored on the :class:`Source`):

* ``deterministic`` — the source is *one hypothesis*: it returns exactly one
  world whatever N is. Its N worlds are never N independent samples:
  consumers evaluate the one world and tile per-sample statistics to N
  (identical to evaluating copies, since every statistic is per sample) or
  write N copies where a file needs ``[T N M 4]``; nothing counts them as N
  draws.
* ``scene`` — the worlds contain scene geometry (room structure, furniture),
  so scene metrics (Chamfer to the GT cloud) are defined; box and fill
  baselines emit no scene and their Chamfer is reported as undefined.
* ``fuse_visible`` — the source returns the *hypothesised* rows only and the
  registry appends the context's visible observed cloud (deduplicated on the
  :data:`mdjax.synthdoor.sampler.VISIBLE_VOXEL` grid) to every world, last.
  This is the one place where fusion is decided (SPEC §2: observed geometry
  is part of every sampled world of a sampler). Requires a context.
* ``needs_context`` — the source reads the context record (implied by
  ``fuse_visible``); calling it with ``context=None`` is a ValueError.
* ``replicated`` — the source is a seeded baseline that the paper averages
  over several seeds (the uniform baseline): ``reproduce`` runs it once per
  replicate seed and averages the reports.

Capping (:func:`cap_world`, also the one place): a world above
``max_points`` loses hypothesis rows uniformly at random (the rng passed to
the source, after the source drew from it); fused visible rows are never
dropped (a cap below the visible cloud is a ValueError naming ``max_points``).

Sources in their own modules (``mdjax.synthdoor.misspecified``,
``mdjax.synthdoor.continuation``, and the render-backed ``perception`` sampler,
which lives in the ``perception`` package above ``mdjax``) register themselves
on import and are announced through the entry-point group ``mdjax.sources``
(``[project.entry-points."mdjax.sources"]`` in pyproject.toml); :data:`SOURCES`
loads that group on its first lookup, so this module never imports them (no
import circle, no upward import).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from mdjax import validate

#: Entry-point group through which packages above ``mdjax`` announce their sources.
ENTRY_POINT_GROUP = "mdjax.sources"


@dataclasses.dataclass(frozen=True)
class Source:
    """A registered world source (module docstring for the flags)."""

    name: str
    fn: Callable
    deterministic: bool = False
    scene: bool = False
    fuse_visible: bool = False
    needs_context: bool = False
    replicated: bool = False
    description: str = ""


def visible_rows(context: dict) -> np.ndarray:
    """The visible observed cloud fused into worlds: ``context["visible_points"]`` on the
    :data:`mdjax.synthdoor.sampler.VISIBLE_VOXEL` grid (f32[V 4])."""
    from mdjax.synthdoor.generator import voxel_dedup
    from mdjax.synthdoor.sampler import VISIBLE_VOXEL

    return voxel_dedup(context["visible_points"], VISIBLE_VOXEL)


def cap_world(world: np.ndarray, num_visible: int, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    """Caps one world to ``max_points`` rows; its last ``num_visible`` rows (the fused
    visible cloud) are kept, the others are dropped uniformly at random (order kept)."""
    if max_points is None or len(world) <= max_points:
        return world
    hyp = len(world) - num_visible
    room = max_points - num_visible
    if room < 0:
        validate.fail("max_points", f">= the visible cloud's {num_visible} points", max_points)
    keep = np.sort(rng.choice(hyp, size=room, replace=False))
    return np.concatenate([world[:hyp][keep], world[hyp:]])


def _as_world(w, name: str, i: int) -> np.ndarray:
    a = np.asarray(w, np.float32)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"source {name!r}: world {i} must be f32[M 4], got shape {a.shape}")
    return a


class SourceRegistry:
    """Name → :class:`Source`; decorator :meth:`register`, lookups :meth:`get` / :meth:`names`,
    and :meth:`worlds`, the one call path that fuses, checks and caps."""

    def __init__(self, entry_point_group: str | None = ENTRY_POINT_GROUP):
        self._sources: dict[str, Source] = {}
        self._group = entry_point_group
        self._plugins_loaded = entry_point_group is None

    # -- registration ----------------------------------------------------------------
    def register(self, name: str, *, deterministic: bool = False, scene: bool = False, fuse_visible: bool = False,
                 needs_context: bool = False, replicated: bool = False, replace: bool = False):
        """Decorator registering ``fn(task, context, num_worlds, rng, **params)`` under ``name``.

        A second registration of a name is a ValueError unless ``replace=True``.
        """
        if not isinstance(name, str) or not name.isidentifier():
            validate.fail("name", "a source name that is a Python identifier", repr(name))

        def deco(fn):
            if name in self._sources and not replace:
                raise ValueError(f"name: source {name!r} is already registered (pass replace=True to override)")
            doc = (fn.__doc__ or "").strip().splitlines()
            self._sources[name] = Source(name, fn, bool(deterministic), bool(scene), bool(fuse_visible),
                                         bool(needs_context or fuse_visible), bool(replicated),
                                         doc[0] if doc else "")
            return fn

        return deco

    def unregister(self, name: str) -> None:
        """Removes a source (tests register toy sources and remove them)."""
        self._sources.pop(name, None)

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        from importlib.metadata import entry_points

        for ep in entry_points(group=self._group):
            try:
                ep.load()
            except ImportError:   # the announcing package's optional dependencies are missing: source absent
                continue

    # -- lookup ----------------------------------------------------------------------
    def names(self, *, deterministic: bool | None = None, scene: bool | None = None) -> tuple[str, ...]:
        """Registered names in registration order, optionally filtered by flag."""
        self._load_plugins()
        return tuple(n for n, s in self._sources.items()
                     if (deterministic is None or s.deterministic == deterministic)
                     and (scene is None or s.scene == scene))

    def get(self, name: str, *, field: str = "method") -> Source:
        """The source ``name``; a ValueError naming ``field`` and the valid names otherwise."""
        self._load_plugins()
        if not isinstance(name, str) or name not in self._sources:
            validate.fail(field, f"one of {self.names()}", repr(name))
        return self._sources[name]

    def __contains__(self, name) -> bool:
        self._load_plugins()
        return name in self._sources

    def __iter__(self):
        return iter(self.names())

    # -- the call path -----------------------------------------------------------------
    def worlds(self, name: str, task, context: dict | None, num_worlds: int, rng: np.random.Generator, *,
               max_points: int | None = None, **params) -> list[np.ndarray]:
        """Runs source ``name``: one world for a deterministic source, ``num_worlds`` otherwise,
        the visible cloud fused last (``fuse_visible``) and each world capped (:func:`cap_world`)."""
        src = self.get(name)
        n = validate.as_ints([num_worlds], field="num_worlds", minimum=1)[0]
        if max_points is not None:
            max_points = validate.as_ints([max_points], field="max_points", minimum=1)[0]
        if src.needs_context and context is None:
            validate.fail("context", f"a context record (source {name!r} reads it)", None)
        ws = [_as_world(w, name, i) for i, w in enumerate(src.fn(task, context, n, rng, **params))]
        want = 1 if src.deterministic else n
        if len(ws) != want:
            raise ValueError(f"source {name!r}: returned {len(ws)} worlds, expected {want}"
                             + (" (deterministic: one hypothesis)" if src.deterministic else ""))
        nv = 0
        if src.fuse_visible:
            vis = visible_rows(context)
            nv = len(vis)
            ws = [np.concatenate([w, vis]) for w in ws]
        return [cap_world(w, nv, max_points, rng) for w in ws]


SOURCES = SourceRegistry()


# -- the sources of mdjax ------------------------------------------------------------------
def _real_rows(padded: np.ndarray) -> list[np.ndarray]:
    """A baseline's padded ``f32[N M 4]`` as a list of worlds without pad rows."""
    return [a[a[:, 3] >= 0] for a in padded]


@SOURCES.register("room_prior", scene=True, fuse_visible=True)
def room_prior(task, context, num_worlds, rng, *, conditioned: bool = True):
    """The SynthDoor room-prior sampler (:func:`mdjax.synthdoor.sampler.room_prior_hypotheses`): the
    paper's "Ours" row in this repository, the well-specified reference."""
    from mdjax.synthdoor.sampler import room_prior_hypotheses

    return room_prior_hypotheses(context, task.object, num_worlds, rng, conditioned=conditioned)


@SOURCES.register("noisy_oracle", scene=True, fuse_visible=True)
def noisy_oracle(task, context, num_worlds, rng, *, miss: float = 0.2, jitter: float = 0.3):
    """The GT layout with misses and jitter (a sanity check, not a method)."""
    from mdjax.synthdoor.sampler import noisy_oracle_hypotheses

    return noisy_oracle_hypotheses(context, num_worlds, rng, miss=miss, jitter=jitter)


@SOURCES.register("no_generation", deterministic=True)
def no_generation(task, context, num_worlds, rng):
    """No generated geometry (p_det = 0, d = inf)."""
    return [np.zeros((0, 4), np.float32)]


@SOURCES.register("uniform", replicated=True)
def uniform(task, context, num_worlds, rng, **params):
    """Uniform target-sized boxes in the search volume, one per world (:func:`mdjax.baselines.uniform_random`;
    its integer seed is drawn from ``rng``)."""
    from mdjax import baselines as B

    return _real_rows(B.uniform_random(task, num_samples=num_worlds, seed=int(rng.integers(2**31)), **params))


def _one_hypothesis_baseline(name: str, function: str, doc: str, *, scene: bool = False) -> None:
    """Registers :func:`mdjax.baselines.<function>` (one padded world) as the deterministic source ``name``."""
    def source(task, context, num_worlds, rng, **params):
        from mdjax import baselines as B

        return _real_rows(getattr(B, function)(task, **params))

    source.__name__ = source.__qualname__ = name
    source.__doc__ = f"{doc} (:func:`mdjax.baselines.{function}`)."
    SOURCES.register(name, deterministic=True, scene=scene)(source)


for _args, _scene in ((("centroid", "centroid_box", "A target-sized box at the search polygon's centroid"), False),
                      (("frontier", "frontier_box", "A target-sized box at the doorway-side frontier"), False),
                      (("object_everywhere", "object_everywhere", "The queried label filling the search volume"), False),
                      (("everything_everywhere", "everything_everywhere",
                        "Every object class filling the search volume"), False),
                      (("gt_oracle", "gt_oracle", "The GT cloud, the ceiling of every metric"), True)):
    _one_hypothesis_baseline(*_args, scene=_scene)


__all__ = ["SOURCES", "Source", "SourceRegistry", "cap_world", "visible_rows", "ENTRY_POINT_GROUP"]

