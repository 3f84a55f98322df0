"""Staged, resumable shard runner (SPEC §6, issue 5 §4) with a backend protocol per stage.

A *shard* is a list of queries processed into one output directory::

    OUT/manifest.json                 settings, their hash, per-query status and per-stage timings
    OUT/<query id>/<stage>.npz        each stage's outputs for one query (atomic write)

Stages run in order (e.g. gate, outpaint, segment, depth, lift). Each
stage's backend is loaded once per shard, run over every query that needs
it, and released before the next stage loads, so only one heavy model is
resident at a time. A stage output that exists is never recomputed: a
killed run resumes where it stopped. A directory written with other
settings (any stage's ``config()`` or the shard's own settings) is refused
with a ``ValueError`` naming both hashes. Each query's entry records a
fingerprint of its inputs (every field of the query plus, from the caller,
a SHA-256 of every byte of each input file); a query whose inputs changed
under the same id is refused, naming the query and the inputs that differ,
so a stage output is never reused for other data. While a shard runs, it
holds an exclusive lock on ``OUT/.lock`` (:class:`mdjax.runlock.RunLock`):
a second process on the same directory is refused with the holder's pid. Every file is written through
:func:`mdjax.io.atomic_path` (temporary file + rename), so a crash leaves
either the old state or the new one, never half a file.

A backend is anything with this shape (:class:`Backend`): ``name``,
``config() -> dict`` (JSON-serialisable, hashed), ``load()``, ``release()``
and ``run(query, inputs) -> dict[str, np.ndarray]`` where ``inputs`` maps
``"<stage>.<key>"`` to the arrays of earlier stages. A gate stage may
return ``accept`` (a bool scalar); a rejected query skips the remaining
stages and is marked ``"rejected"``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np

from mdjax.io import atomic_path, write_json
from mdjax.validate import fail

MANIFEST = "manifest.json"
FORMAT = 1


@runtime_checkable
class Backend(Protocol):
    """One stage's model (or geometry step)."""

    name: str

    def config(self) -> dict: ...

    def load(self) -> None: ...

    def release(self) -> None: ...

    def run(self, query: "Query", inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


@dataclasses.dataclass(frozen=True)
class Query:
    """One doorway query.

    Attributes:
      id: unique id, used as a directory name (letters, digits, ``-_.``).
      object: queried object class.
      room: target room type.
      num_samples: sampled worlds N; sample k uses seed ``base_seed + seed_step·k``.
      extra: free-form JSON-serialisable fields (image path, intrinsics, ...).
    """

    id: str
    object: str
    room: str
    num_samples: int = 16
    extra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not self.id or not all(c.isalnum() or c in "-_." for c in self.id) or self.id in (".", ".."):
            fail("query.id", "a non-empty name of letters, digits, '-', '_', '.'", repr(self.id))
        if int(self.num_samples) < 1:
            fail(f"query[{self.id}].num_samples", ">= 1", self.num_samples)

    def seeds(self, base: int = 41, step: int = 4) -> list[int]:
        """Seeds of the samples: ``base + step·k`` (paper: 41 + 4k)."""
        return [base + step * k for k in range(self.num_samples)]

    @classmethod
    def from_dict(cls, d: dict) -> "Query":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            fail("query", f"fields {sorted(known)}", f"unknown fields {sorted(unknown)}")
        return cls(**d)


def settings_hash(stages: Sequence[Backend], settings: dict) -> str:
    """SHA-256 (16 hex digits) over the shard settings and every stage's name and config."""
    blob = json.dumps({"format": FORMAT, "settings": settings,
                       "stages": [[s.name, s.config()] for s in stages]}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _stage_path(out: Path, qid: str, stage: str) -> Path:
    return out / qid / f"{stage}.npz"


def _save(path: Path, arrays: dict[str, Any], stage: str) -> None:
    if not isinstance(arrays, dict) or not all(isinstance(k, str) and "." not in k for k in arrays):
        fail(f"stage {stage} output", "a dict of name -> array (names without '.')", type(arrays).__name__)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def query_fingerprint(query: Query, files: dict[str, str] | None = None) -> dict[str, str]:
    """``{"query": sha256 of its fields, "file:<name>": <digest>...}`` (``files``: caller-hashed inputs)."""
    from mdjax.runlock import hash_json

    fp = {"query": hash_json(dataclasses.asdict(query))}
    fp.update({f"file:{k}": v for k, v in (files or {}).items()})
    return fp


def run_shard(queries: Sequence[Query], out: str | Path, stages: Sequence[Backend], *, settings: dict | None = None,
              progress: bool = True, input_digests: dict[str, dict[str, str]] | None = None) -> dict:
    """Locks ``out`` (see the module docstring) and runs :func:`_run_shard`."""
    from mdjax.runlock import RunLock

    with RunLock(out, field="--out (shard directory)"):
        return _run_shard(queries, Path(out), stages, settings=settings, progress=progress,
                          input_digests=input_digests)


def _run_shard(queries: Sequence[Query], out: Path, stages: Sequence[Backend], *, settings: dict | None = None,
               progress: bool = True, input_digests: dict[str, dict[str, str]] | None = None) -> dict:
    """Runs every stage over every query, resuming from what ``out`` already holds.

    Args:
      queries: the shard's queries (ids unique).
      out: shard directory (created).
      stages: backends in execution order (names unique).
      settings: JSON-serialisable shard settings (seeds, resolution, ...), hashed with the stage configs.
      progress: show a tqdm bar per stage.
      input_digests: per query id, ``{name: sha256}`` of its input files (see :func:`query_fingerprint`).

    Returns:
      The manifest dict (also written to ``out/manifest.json``).

    Raises:
      ValueError: duplicate ids or stage names, a backend without the protocol,
        ``out`` made with other settings, a query whose inputs changed, or
        ``out`` in use by another process.
    """
    out = Path(out)
    settings = dict(settings or {})
    names = [getattr(s, "name", None) for s in stages]
    for s in stages:
        if not isinstance(s, Backend):
            fail("stages", "backends with name, config, load, release, run", type(s).__name__)
    if len(set(names)) != len(names):
        fail("stages", "unique stage names", names)
    ids = [q.id for q in queries]
    if len(set(ids)) != len(ids):
        fail("queries", "unique query ids", sorted({i for i in ids if ids.count(i) > 1}))
    digest = settings_hash(stages, settings)
    mpath = out / MANIFEST
    if mpath.exists():
        manifest = json.loads(mpath.read_text())
        if manifest.get("settings_hash") != digest:
            fail(f"shard {out}", f"a directory made with settings hash {digest} (this run)",
                 f"settings hash {manifest.get('settings_hash')} in {mpath}; use a new --out directory "
                 f"or the original settings")
    else:
        manifest = {"format": FORMAT, "settings_hash": digest, "settings": settings,
                    "stages": {s.name: s.config() for s in stages}, "queries": {}}
    from mdjax.runlock import differing

    for q in queries:
        new_fp = query_fingerprint(q, (input_digests or {}).get(q.id))
        old = manifest["queries"].get(q.id)
        if old is not None:
            done = [s.name for s in stages if _stage_path(out, q.id, s.name).exists()]
            if "fingerprint" not in old and done:
                fail(f"query[{q.id}]", "a shard entry with an input fingerprint",
                     f"outputs {done} from an older version without one; use a new --out directory")
            diff = differing(old.get("fingerprint", new_fp), new_fp)
            if diff:
                fail(f"query[{q.id}]", f"the inputs this shard was made from ({out})",
                     f"changed {', '.join(diff)}; use a new --out directory or the original inputs")
    for q in queries:
        entry = manifest["queries"].setdefault(q.id, {})
        entry["fingerprint"] = query_fingerprint(q, (input_digests or {}).get(q.id))
        entry.update(object=q.object, room=q.room, seeds=q.seeds(), status=entry.get("status", "pending"))
        entry.setdefault("timings_s", {})
    write_json(mpath, manifest)

    for stage in stages:
        todo = []
        for q in queries:
            entry = manifest["queries"][q.id]
            if entry["status"] == "rejected" or _stage_path(out, q.id, stage.name).exists():
                continue
            todo.append(q)
        if not todo:
            continue
        t0 = time.perf_counter()
        stage.load()
        manifest.setdefault("load_s", {})[stage.name] = round(time.perf_counter() - t0, 6)
        try:
            bar = _bar(todo, stage.name, progress)
            for q in bar:
                entry = manifest["queries"][q.id]
                inputs = {}
                for prev in stages[: stages.index(stage)]:
                    p = _stage_path(out, q.id, prev.name)
                    if p.exists():
                        inputs.update({f"{prev.name}.{k}": v for k, v in _load(p).items()})
                t = time.perf_counter()
                result = stage.run(q, inputs)
                entry["timings_s"][stage.name] = round(time.perf_counter() - t, 6)
                _save(_stage_path(out, q.id, stage.name), result, stage.name)
                if "accept" in result:
                    accept = bool(np.asarray(result["accept"]))
                    entry["gate"] = {"accept": accept, **{k: _json(v) for k, v in result.items()
                                                          if k != "accept" and np.asarray(v).size == 1}}
                    if not accept:
                        entry["status"] = "rejected"
                if "prompt" in result:
                    entry["prompt"] = str(np.asarray(result["prompt"]))
                if entry["status"] != "rejected":
                    entry["status"] = f"done:{stage.name}"
                write_json(mpath, manifest)
        finally:
            stage.release()
    for q in queries:
        entry = manifest["queries"][q.id]
        if entry["status"] != "rejected":
            entry["status"] = "complete"
    write_json(mpath, manifest)
    return manifest


def _json(v):
    a = np.asarray(v)
    return a.item() if a.dtype.kind in "biuf" else str(a)


def _bar(items, name, progress):
    if not progress:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=name, unit="query", leave=False)


@dataclasses.dataclass
class LiftStage:
    """The geometry stage as a runner backend: ``depth.depth`` f32[N H W], ``segment.labels`` i[N H W],
    optional ``depth.reference`` or ``outpaint.reference`` f32[H W] -> ``points`` f32[N M 4], ``counts``, ``scale``, ``shift``, ``floor_height``.

    Query ``extra["intrinsics"]`` gives ``[fx, fy, cx, cy]`` of the depth images.
    """

    settings: Any = None
    name: str = "lift"

    def config(self) -> dict:
        from perception.chain import LiftSettings

        return dataclasses.asdict(self.settings or LiftSettings())

    def load(self) -> None:
        pass

    def release(self) -> None:
        pass

    def run(self, query: Query, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        from perception.camera import Intrinsics
        from perception.chain import LiftSettings, lift_samples

        for key in ("depth.depth", "segment.labels"):
            if key not in inputs:
                fail(f"query[{query.id}] lift inputs", f"an earlier stage output {key!r}", sorted(inputs))
        intr = query.extra.get("intrinsics")
        if intr is None or len(intr) != 4:
            fail(f"query[{query.id}].extra.intrinsics", "[fx, fy, cx, cy]", intr)
        ref = inputs.get("depth.reference", inputs.get("outpaint.reference"))
        res = lift_samples(inputs["depth.depth"], inputs["segment.labels"], Intrinsics(*intr),
                           reference=ref, settings=self.settings or LiftSettings(),
                           seed=query.seeds()[0])
        outd = {"points": res.points.numpy(), "counts": res.counts.numpy(),
                "floor_height": res.floor.height.numpy(), "rotation": res.rotation.numpy(),
                "translation": res.translation.numpy()}
        if res.fit is not None:
            outd.update(scale=res.fit.scale.numpy(), shift=res.fit.shift.numpy(),
                        inlier_ratio=res.fit.inlier_ratio.numpy())
        return outd
