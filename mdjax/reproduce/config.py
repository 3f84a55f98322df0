"""Settings and on-disk state of a reproduce run: :class:`ReproduceConfig`, the run directory's
``state/config.json`` guard, shard ranges and shard file paths, atomic ``.npz`` state files."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from mdjax import validate
from mdjax.io import atomic_path, write_json

#: The source whose worlds the planner uses (planning with all N worlds) and whose tasks are plotted.
PLAN_SOURCE = "room_prior"
#: Planning priors reported (``mdjax.planning`` names its all-worlds prior ``ours``; reproduce names it by
#: the source of its worlds, :data:`PLAN_SOURCE`).
PLAN_METHODS = ("uniform", "one_sample", PLAN_SOURCE, "gt_oracle")
#: Sources a default run evaluates: the paper's methods and baselines, the SPEC §4 fill baselines, the
#: continuation sampler and the λ sweep of the misspecified room prior (λ = 0 is ``room_prior`` itself).
DEFAULT_METHODS = ("room_prior", "no_generation", "uniform", "centroid", "frontier", "gt_oracle", "noisy_oracle",
                   "perception", "object_everywhere", "everything_everywhere", "continuation", "misspecified_025",
                   "misspecified_050", "misspecified_075", "misspecified_100")
#: Sources not planned on by sampler: their worlds hold no generated geometry (planning on them would be
#: planning on the visible cloud alone, which is not a sampler's output).
NO_PLAN_SOURCES = ("no_generation",)


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Settings of a reproduce run.

    Attributes:
      contexts: benchmark contexts (10 queries each).
      samples: N worlds per task.
      seed: benchmark, sampler and planner seed.
      shard_tasks: tasks per shard (the unit of resumable work).
      uniform_seeds: seeds a ``replicated`` source (the uniform baseline) is averaged over.
      plan: run the planning evaluation.
      gate: run the gate study.
      plan_nodes, plan_k: PRM size.
      plan_sources: sources planned on with their own worlds (``results/plan_by_sampler.json``); ``None``:
        every source of ``methods`` but :data:`NO_PLAN_SOURCES`. Only with ``plan``.
      methods: world sources to evaluate (names of :data:`mdjax.sources.SOURCES`; must include
        :data:`PLAN_SOURCE`, whose worlds the planner uses).
      perception_samples: N for the perception-backed sampler (its worlds are
        the slowest to make: ~0.4 s CPU each, render + lift); ``None``: ``samples``.
      width, height: benchmark render size.
      chamfer_voxel: grid Chamfer voxel h.
      max_points: cap on points per sampled world (None: no cap; :func:`mdjax.sources.cap_world`).
      qualitative: number of tasks whose target-support data are kept for plots.
    """

    contexts: int = 100
    samples: int = 100
    seed: int = 0
    shard_tasks: int = 8
    uniform_seeds: int = 3
    plan: bool = True
    gate: bool = True
    plan_nodes: int = 3000
    plan_k: int = 30
    methods: tuple[str, ...] = DEFAULT_METHODS
    plan_sources: tuple[str, ...] | None = None
    perception_samples: int | None = 10
    width: int = 320
    height: int = 256
    chamfer_voxel: float = 0.20
    max_points: int | None = None
    qualitative: int = 6

    def __post_init__(self):
        from mdjax.sources import SOURCES

        for f in ("contexts", "samples", "shard_tasks", "uniform_seeds", "plan_nodes", "plan_k", "width", "height"):
            validate.as_ints([getattr(self, f)], field=f, minimum=1)
        if self.plan_k > self.plan_nodes - 1:
            validate.fail("plan_k", f"at most plan_nodes - 1 = {self.plan_nodes - 1} roadmap neighbours", self.plan_k)
        validate.as_ints([self.seed], field="seed", minimum=0)
        validate.as_ints([self.qualitative], field="qualitative", minimum=0)
        validate.as_positive(self.chamfer_voxel, field="chamfer_voxel")
        if self.max_points is not None:
            validate.as_ints([self.max_points], field="max_points", minimum=1)
        if self.perception_samples is not None:
            validate.as_ints([self.perception_samples], field="perception_samples", minimum=1)
        if isinstance(self.methods, str) or not self.methods:
            validate.fail("methods", f"a non-empty list of names in {SOURCES.names()}", self.methods)
        for m in self.methods:
            SOURCES.get(m, field="methods")
        if len(set(self.methods)) != len(self.methods):
            validate.fail("methods", "distinct names", list(self.methods))
        if self.plan_sources is not None:
            if isinstance(self.plan_sources, str):
                validate.fail("plan_sources", "a list of names of methods", self.plan_sources)
            for m in self.plan_sources:
                if m not in self.methods:
                    validate.fail("plan_sources", f"names in methods {list(self.methods)}", m)
        if PLAN_SOURCE not in self.methods:
            validate.fail("methods", f"a list that includes {PLAN_SOURCE!r} (the planner uses its worlds)",
                          list(self.methods))

    @classmethod
    def quick(cls, **overrides) -> "ReproduceConfig":
        """The ``--quick`` variant: 10 contexts, N = 32, 3 uniform seeds, 1500 PRM nodes."""
        base = dict(contexts=10, samples=32, uniform_seeds=3, plan_nodes=1500, perception_samples=8)
        base.update(overrides)
        return cls(**base)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["methods"] = list(self.methods)
        d["plan_sources"] = None if self.plan_sources is None else list(self.plan_sources)
        return d

    def samples_of(self, method: str) -> int:
        """N for one source (the perception sampler has its own, smaller N)."""
        if method == "perception" and self.perception_samples is not None:
            return min(self.perception_samples, self.samples)
        return self.samples

    def replicates_of(self, method: str) -> range:
        """Replicate seeds of a source: ``uniform_seeds`` of them for a ``replicated`` source, else one."""
        from mdjax.sources import SOURCES

        return range(self.uniform_seeds) if SOURCES.get(method).replicated else range(1)


# -- files ------------------------------------------------------------------------------
def save_npz(path: Path, arrays: dict) -> None:
    """Writes arrays to ``path`` atomically (temp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def shards(num: int, size: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` task ranges of ``size`` tasks."""
    return [(lo, min(lo + size, num)) for lo in range(0, num, size)]


def gen_shard_path(state: Path, method: str, shard: int, replicate: int = 0, *, replicated: bool = False) -> Path:
    """``state/gen/<method>/shard_<k>.npz`` (``shard_<k>_seed<u>.npz`` for a replicated source's seeds)."""
    name = f"shard_{shard:03d}" + (f"_seed{replicate}" if replicated else "")
    return state / "gen" / method / f"{name}.npz"


def plan_shard_path(state: Path, shard: int) -> Path:
    return state / "plan" / f"shard_{shard:03d}.json"


def plan_by_sampler_path(state: Path, method: str, shard: int) -> Path:
    """``state/plan_by_sampler/<method>/shard_<k>.json``: one source's own all-worlds planning of a shard."""
    return state / "plan_by_sampler" / method / f"shard_{shard:03d}.json"


def plans_by_sampler(cfg: "ReproduceConfig") -> tuple[str, ...]:
    """Sources of ``cfg`` planned on with their own worlds (:data:`PLAN_SOURCE` first: its rows are the
    main planning shards' ``ours``, not planned again)."""
    if not cfg.plan:
        return ()
    want = cfg.methods if cfg.plan_sources is None else cfg.plan_sources
    return tuple(m for m in cfg.methods if m in want and m not in NO_PLAN_SOURCES)


def progress_bar(total, desc, progress, unit="shard"):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)


def context_of(task_id: str) -> str:
    return task_id.split("_", 1)[0]


#: Modules whose source changes a reproduce run's numbers (fingerprinted in ``state/code.json``).
REPRODUCE_CODE = ("mdjax_kernels", "mdjax.generative", "mdjax.registry", "mdjax.bounds", "mdjax.worlds",
                  "mdjax.tasks", "mdjax.validate", "mdjax.collide", "mdjax.planning", "mdjax.sources",
                  "mdjax.synthdoor", "mdjax.estimators", "mdjax.reproduce.generation", "mdjax.reproduce.merge")


def check_state(out: Path, cfg: ReproduceConfig, force: bool) -> None:
    """Refuses to resume ``out`` with other settings (the differing fields named) unless ``force``,
    which discards the old state; then records ``cfg`` in ``state/config.json``."""
    state = out / "state"
    path = state / "config.json"
    want = cfg.to_json()
    if path.is_file():
        have = json.loads(path.read_text())
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff and not force:
            raise ValueError(
                f"out: {out} holds a run made with other settings ({', '.join(f'{k}: {have.get(k)!r} -> {want.get(k)!r}' for k in diff)}); "
                "use another --out or --force to discard it")
        if diff and force:
            for sub in ("state", "results", "tables", "figures", "bench"):
                if (out / sub).exists():
                    shutil.rmtree(out / sub)
    # the code that computes the numbers (a shard made by other code is never mixed in)
    from mdjax.runlock import code_version

    code, code_path = code_version(*REPRODUCE_CODE), state / "code.json"
    if code_path.is_file() and json.loads(code_path.read_text()).get("code") != code:
        if not force:
            raise ValueError(f"out: {out} holds a run made with other code (the source of {', '.join(REPRODUCE_CODE)} "
                             "differs); use another --out or --force to discard it")
        for sub in ("state", "results", "tables", "figures", "bench"):
            if (out / sub).exists():
                shutil.rmtree(out / sub)
    state.mkdir(parents=True, exist_ok=True)
    write_json(path, want)
    write_json(code_path, {"code": code, "modules": list(REPRODUCE_CODE)})
