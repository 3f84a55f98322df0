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

Sequential stopping (``stop=``:class:`StopRule`, ``perceive --stop-width``):
the stages in ``stop.once`` (the gate) run as above; the generating stages
then go batch by batch: batch j (samples ``j·B … j·B + B − 1``, a sub-query
with ``first_sample``/``total_samples`` and those samples' seeds) through
every generating stage, over every query still running (each generating
stage is loaded at its first batch and stays loaded, with the others, until
every query has stopped), to ``OUT/<id>/batches/<stage>.<j>.npz`` (atomic, so a
killed run resumes at the first missing batch), then the rule is checked on
the detection indicators so far. A stopped query's batches are merged into
the usual ``OUT/<id>/<stage>.npz`` over its first ``n`` samples (the last
stage's file also holds ``stop_n``, ``stop_lo``, ``stop_hi``, ...) and its
manifest entry gets ``stop`` (``n``, ``reached``, ``lo``, ``hi``,
``width``, ``p_hat``, ``generated``, ``eps``, ``delta``, ``batch``); the
batch files are then removed. A backend's per-query outputs that could be
mistaken for per-sample ones (an ``[H W]`` array when H equals the batch
size) are named in its optional ``shared_outputs``.

Several machines: :mod:`perception.distributed` runs shards as Ray actor
calls, each through :func:`run_shard` on its own directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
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
      first_sample: index of this query's first sample (0). The runner sets it, with ``total_samples``,
        on the sub-queries it hands to backends when it generates a query batch by batch (``stop``):
        such a sub-query stands for samples ``first_sample .. first_sample + num_samples - 1`` of a
        query of ``total_samples`` samples, with their seeds.
      total_samples: the whole query's N when this is such a batch (None: ``num_samples``).
    """

    id: str
    object: str
    room: str
    num_samples: int = 16
    extra: dict = dataclasses.field(default_factory=dict)
    first_sample: int = 0
    total_samples: int | None = None

    def __post_init__(self):
        if not self.id or not all(c.isalnum() or c in "-_." for c in self.id) or self.id in (".", ".."):
            fail("query.id", "a non-empty name of letters, digits, '-', '_', '.'", repr(self.id))
        if int(self.num_samples) < 1:
            fail(f"query[{self.id}].num_samples", ">= 1", self.num_samples)
        if int(self.first_sample) < 0:
            fail(f"query[{self.id}].first_sample", ">= 0", self.first_sample)
        if self.total_samples is not None and int(self.total_samples) < self.first_sample + self.num_samples:
            fail(f"query[{self.id}].total_samples", f">= first_sample + num_samples "
                 f"({self.first_sample + self.num_samples})", self.total_samples)

    @property
    def whole(self) -> int:
        """The whole query's number of samples (``total_samples``, else ``num_samples``)."""
        return self.num_samples if self.total_samples is None else int(self.total_samples)

    def seeds(self, base: int = 41, step: int = 4) -> list[int]:
        """Seeds of the samples: ``base + step·k`` for k = ``first_sample`` … (paper: 41 + 4k)."""
        return [base + step * (self.first_sample + k) for k in range(self.num_samples)]

    @classmethod
    def from_dict(cls, d: dict) -> "Query":
        known = {f.name for f in dataclasses.fields(cls)} - {"first_sample", "total_samples"}  # the runner's own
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

    fields = dataclasses.asdict(query)
    for k in ("first_sample", "total_samples"):  # batch bookkeeping; left out at their defaults so
        if fields[k] == (0 if k == "first_sample" else None):  # shards made before they existed still match
            del fields[k]
    fp = {"query": hash_json(fields)}
    fp.update({f"file:{k}": v for k, v in (files or {}).items()})
    return fp


def run_shard(queries: Sequence[Query], out: str | Path, stages: Sequence[Backend], *, settings: dict | None = None,
              progress: bool = True, input_digests: dict[str, dict[str, str]] | None = None,
              stop: "StopRule | None" = None) -> dict:
    """Locks ``out`` (see the module docstring) and runs :func:`_run_shard`."""
    from mdjax.runlock import RunLock

    with RunLock(out, field="--out (shard directory)"):
        return _run_shard(queries, Path(out), stages, settings=settings, progress=progress,
                          input_digests=input_digests, stop=stop)


def _run_shard(queries: Sequence[Query], out: Path, stages: Sequence[Backend], *, settings: dict | None = None,
               progress: bool = True, input_digests: dict[str, dict[str, str]] | None = None,
               stop: "StopRule | None" = None) -> dict:
    """Runs every stage over every query, resuming from what ``out`` already holds.

    Args:
      queries: the shard's queries (ids unique).
      out: shard directory (created).
      stages: backends in execution order (names unique).
      settings: JSON-serialisable shard settings (seeds, resolution, ...), hashed with the stage configs.
      progress: show a tqdm bar per stage.
      input_digests: per query id, ``{name: sha256}`` of its input files (see :func:`query_fingerprint`).
      stop: a :class:`StopRule`: the generating stages go batch by batch and each query stops at the N the
        rule gives (recorded as the entry's ``stop`` and in the last stage's file). Part of the settings
        (hashed): a shard made with another rule, or without one, is refused.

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
    once, sampled = list(stages), []
    if stop is not None:
        if not isinstance(stop, StopRule):
            fail("stop", "a StopRule", type(stop).__name__)
        once = [s for s in stages if s.name in stop.once]
        sampled = [s for s in stages if s.name not in stop.once]
        if not sampled:
            fail("stop", "at least one generating stage (not in stop.once)", names)
        if once and names.index(sampled[0].name) < max(names.index(s.name) for s in once):
            fail("stop.once", "stages that all come before the generating stages", names)
        settings["stop"] = stop.config()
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

    if stop is None:
        for stage in stages:
            _stage_pass(stage, stages, queries, manifest, out, progress)
    else:
        for stage in once:
            _stage_pass(stage, stages, queries, manifest, out, progress)
        _run_sampled(queries, out, stages, once, sampled, manifest, stop, progress)
    for q in queries:
        entry = manifest["queries"][q.id]
        if entry["status"] != "rejected":
            entry["status"] = "complete"
    write_json(mpath, manifest)
    return manifest


def _stage_pass(stage, stages, queries, manifest, out: Path, progress: bool) -> None:
    """One stage over every query that needs it: loaded once, run, released (even on a crash)."""
    mpath = out / MANIFEST
    todo = []
    for q in queries:
        entry = manifest["queries"][q.id]
        if entry["status"] == "rejected" or _stage_path(out, q.id, stage.name).exists():
            continue
        todo.append(q)
    if not todo:
        return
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
            _record(entry, stage, result)
            write_json(mpath, manifest)
    finally:
        stage.release()


def _record(entry: dict, stage, result: dict) -> None:
    """The gate decision, the prompt and the status of one query after one stage."""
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


# -- sequential stopping (issue 9 §4) ---------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StopRule:
    """Stop generating a query's samples once the anytime-valid CS of its detection indicator is narrow.

    The indicator of sample k is ``1[E_o(w_k) ≠ ∅]`` — the queried label (``query.object``) on a valid
    point of the sample's lifted cloud, :func:`mdjax.estimators.detection_indicators` (the definition
    behind ``p_det``) on the last stage's ``points``. The interval is
    :func:`mdjax.bounds.betting_cs` (``delta``) over the indicators in sample order and the stop is
    :func:`mdjax.bounds.stopping_time` (first N with ``hi − lo ≤ width``). Samples are generated in
    batches of ``batch`` (every generating stage over batch j, then the rule is checked); the rule is
    evaluated at every N inside the batch, and the query keeps exactly its first ``n_stop`` samples.
    Because the sequence covers at every N simultaneously (Ville's inequality), the interval at this
    data-dependent N keeps its ``1 − delta`` coverage, whatever the batch size (the batch only
    decides how many extra samples are generated and then dropped: at most ``batch − 1``).

    Attributes:
      width: ε, the full width at which a query stops (> 0).
      delta: miss probability of the confidence sequence (0 < delta < 1).
      batch: samples generated between two checks of the rule (>= 1).
      once: stages run once per query, before the samples (the gate); every other stage generates.
    """

    width: float
    delta: float = 0.05
    batch: int = 1
    once: tuple[str, ...] = ("gate",)

    def __post_init__(self):
        w, d, b = self.width, self.delta, self.batch
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w <= 1:
            fail("stop.width (--stop-width)", "a width in (0, 1]", w)
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0 < d < 1:
            fail("stop.delta (--stop-delta)", "a miss probability in (0, 1)", d)
        if isinstance(b, bool) or not isinstance(b, int) or b < 1:
            fail("stop.batch (--stop-batch)", "an integer >= 1", b)

    def config(self) -> dict:
        return {"width": float(self.width), "delta": float(self.delta), "batch": int(self.batch),
                "once": list(self.once), "indicator": "mdjax.estimators.detection_indicators(points, object)",
                "cs": "mdjax.bounds.betting_cs", "rule": "mdjax.bounds.stopping_time"}


def _batch_path(out: Path, qid: str, stage: str, j: int) -> Path:
    return out / qid / "batches" / f"{stage}.{j:05d}.npz"


def _indicators(points: np.ndarray, label: str) -> np.ndarray:
    """Detection indicator per sample, padded to a power-of-two M (pad rows detect nothing) so the jitted
    kernel compiles for few shapes."""
    from mdjax.estimators import detection_indicators

    pts = np.asarray(points, np.float32)
    m = 1 << max(3, int(pts.shape[1] - 1).bit_length())
    if m > pts.shape[1]:
        pad = np.zeros((pts.shape[0], m - pts.shape[1], 4), np.float32)
        pad[..., 3] = -1.0
        pts = np.concatenate([pts, pad], axis=1)
    return np.asarray(detection_indicators(pts, label), bool)


def _run_sampled(queries, out: Path, stages, once, sampled, manifest, stop: StopRule, progress: bool) -> None:
    """The generating stages, batch by batch, with the stop rule checked after every batch. Each generating
    stage is loaded at its first batch and kept loaded until every query has stopped (all of them resident
    at once: reloading a model for every batch would cost more than the samples saved), then released."""
    mpath, b = out / MANIFEST, stop.batch
    ind: dict[str, np.ndarray] = {}
    active = []
    for q in queries:
        entry = manifest["queries"][q.id]
        if entry["status"] == "rejected":
            continue
        if "stop" in entry and all(_stage_path(out, q.id, s.name).exists() for s in sampled):
            shutil.rmtree(out / q.id / "batches", ignore_errors=True)  # finished (merged) on an earlier run
            continue
        active.append(q)
        ind[q.id] = np.zeros(0, bool)
    loaded: list = []  # generating stages stay loaded from their first batch to the end of this phase
    j = 0
    try:
        while active:
            todo = [q for q in active if j * b < q.num_samples]
            for stage in sampled:
                need = [q for q in todo if not _batch_path(out, q.id, stage.name, j).exists()]
                if not need:
                    continue
                if not any(stage is s for s in loaded):
                    t0 = time.perf_counter()
                    stage.load()
                    loaded.append(stage)
                    manifest.setdefault("load_s", {})[stage.name] = round(time.perf_counter() - t0, 6)
                for q in _bar(need, f"{stage.name} batch {j}", progress):
                    entry = manifest["queries"][q.id]
                    inputs = {}
                    for prev in once:
                        p = _stage_path(out, q.id, prev.name)
                        if p.exists():
                            inputs.update({f"{prev.name}.{k}": v for k, v in _load(p).items()})
                    for prev in sampled[: sampled.index(stage)]:
                        inputs.update({f"{prev.name}.{k}": v
                                       for k, v in _load(_batch_path(out, q.id, prev.name, j)).items()})
                    sub = dataclasses.replace(q, num_samples=min(b, q.num_samples - j * b), first_sample=j * b,
                                              total_samples=q.num_samples)
                    t = time.perf_counter()
                    result = stage.run(sub, inputs)
                    entry["timings_s"][stage.name] = round(entry["timings_s"].get(stage.name, 0.0)
                                                           + time.perf_counter() - t, 6)
                    _save(_batch_path(out, q.id, stage.name, j), result, stage.name)
                    _record(entry, stage, result)
                    write_json(mpath, manifest)
            active = _check_rule(todo, out, sampled, manifest, ind, stop, j)
            j += 1
    finally:
        for stage in loaded:
            stage.release()


def _check_rule(todo, out: Path, sampled, manifest, ind: dict, stop: "StopRule", j: int) -> list:
    """After batch j: the rule on every query's indicators so far; finishes the stopped ones (merged outputs,
    manifest ``stop``) and returns those still running."""
    from mdjax import bounds

    mpath, last, b = out / MANIFEST, sampled[-1], stop.batch
    still = []
    for q in todo:
        entry = manifest["queries"][q.id]
        with np.load(_batch_path(out, q.id, last.name, j), allow_pickle=False) as z:
            if "points" not in z.files:
                fail(f"stage {last.name} output (--stop-width)", "a 'points' array f32[N M 4] (the lifted "
                     "samples the stop rule reads)", f"keys {sorted(z.files)}")
            pts = z["points"]
        nb = min(b, q.num_samples - j * b)
        if pts.ndim != 3 or pts.shape[0] != nb or pts.shape[2] != 4:
            fail(f"stage {last.name} output points (--stop-width)", f"f32[{nb} M 4] for batch {j}",
                 f"shape {pts.shape}")
        ind[q.id] = np.concatenate([ind[q.id], _indicators(pts, q.object)])
        lo, hi = bounds.betting_cs(ind[q.id].astype(np.float64), stop.delta)
        n, lo_n, hi_n = bounds.stopping_time(lo, hi, stop.width)
        if n == 0 and len(ind[q.id]) < q.num_samples:
            still.append(q)
            continue
        reached = n > 0
        n = n if reached else q.num_samples
        entry["stop"] = {"n": int(n), "reached": bool(reached), "lo": float(lo_n), "hi": float(hi_n),
                         "width": float(hi_n - lo_n), "p_hat": float(ind[q.id][:n].mean()),
                         "generated": int(len(ind[q.id])), "eps": float(stop.width),
                         "delta": float(stop.delta), "batch": b}
        _finish(out, q, sampled, j + 1, entry["stop"])
        write_json(mpath, manifest)
        shutil.rmtree(out / q.id / "batches", ignore_errors=True)
    return still


def _finish(out: Path, q, sampled, num_batches: int, rec: dict) -> None:
    """Each generating stage's batches merged into ``OUT/<id>/<stage>.npz`` over the first ``rec['n']``
    samples; the last stage's file also holds the stop (``stop_n``, ``stop_lo``, ``stop_hi``, ...)."""
    n, b = rec["n"], rec["batch"]
    sizes = [min(b, q.num_samples - j * b) for j in range(num_batches)]
    for stage in sampled:
        parts = [_load(_batch_path(out, q.id, stage.name, j)) for j in range(num_batches)]
        merged, per = _merge(parts, sizes, stage.name, q.id, shared=tuple(getattr(stage, "shared_outputs", ())))
        merged = {k: (v[:n] if k in per else v) for k, v in merged.items()}
        if stage is sampled[-1]:
            merged.update(stop_n=np.int64(n), stop_reached=np.bool_(rec["reached"]), stop_lo=np.float64(rec["lo"]),
                          stop_hi=np.float64(rec["hi"]), stop_eps=np.float64(rec["eps"]),
                          stop_delta=np.float64(rec["delta"]), stop_generated=np.int64(rec["generated"]))
        _save(_stage_path(out, q.id, stage.name), merged, stage.name)


def _merge(parts: list[dict], sizes: list[int], stage: str, qid: str, shared=()) -> tuple[dict, set]:
    """Batches of one stage -> ``(one output, its per-sample keys)``. An array whose leading axis is its
    batch's sample count in every batch is per-sample (concatenated; ``points`` padded with pad rows
    ``(0, 0, 0, -1)`` to the largest M) unless the backend names it in ``shared_outputs`` (per-query
    arrays such as an ``[H W]`` reference depth, whose H could equal the batch size); any other array
    must be the same in every batch (kept once)."""
    out, per = {}, set()
    for k in parts[0]:
        if any(k not in p for p in parts):
            fail(f"query[{qid}] stage {stage} batches", "the same keys in every batch", f"{k!r} missing in one")
        arrs = [np.asarray(p[k]) for p in parts]
        if k not in shared and all(a.ndim >= 1 and a.shape[0] == nb for a, nb in zip(arrs, sizes)):
            if k == "points" and arrs[0].ndim == 3 and len({a.shape[1] for a in arrs}) > 1:
                m = max(a.shape[1] for a in arrs)
                padded = []
                for a in arrs:
                    pad = np.zeros((a.shape[0], m - a.shape[1], a.shape[2]), a.dtype)
                    pad[..., 3] = -1
                    padded.append(np.concatenate([a, pad], axis=1))
                arrs = padded
            if len({a.shape[1:] for a in arrs}) > 1:
                fail(f"query[{qid}] stage {stage} output {k!r}", "per-sample arrays of one shape across batches",
                     [a.shape for a in arrs])
            out[k] = np.concatenate(arrs)
            per.add(k)
        else:
            if not all(a.shape == arrs[0].shape and np.array_equal(a, arrs[0]) for a in arrs[1:]):
                fail(f"query[{qid}] stage {stage} output {k!r}", "per-sample (leading axis = the batch's samples) "
                     "or the same in every batch", "an array that differs between batches")
            out[k] = arrs[0]
    return out, per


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
