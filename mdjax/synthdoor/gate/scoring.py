"""The gate score s(c, o) = Σ_r p(r | c) π(o | r), the policy at γ (default :data:`GAMMA` = 0.40,
the one place of both), the query groups, the breakpoint sweep and the per-room / per-object accounting
(the definitions: :mod:`mdjax.synthdoor.gate`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from mdjax import validate

from mdjax.synthdoor.prior import prior_matrix, room_posterior
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES


GAMMA = 0.40
GAMMAS = (0.0, 0.2, 0.3, 0.4, 0.5, 0.6)
GROUPS = ("gt_pass", "gt_fallback", "plausible_gen", "unlikely_gen", "skipped_absent")
POSTERIOR_FLOOR = 1e-12


class RoomPosteriorFn(Protocol):
    """A room-posterior backend: context record -> f[5] over ``ROOMS`` (non-negative, positive sum).

    The record is the context's ``contexts.jsonl`` entry plus ``visible_points``
    f32[V 4] (the visible observed cloud) and ``bench_dir`` (str; images are
    ``bench_dir/record["images"]``, the crop ``record["crop"]``). An optional
    ``name`` attribute is recorded in the summary.
    """

    def __call__(self, record: dict) -> np.ndarray: ...


def visible_posterior(record: dict) -> np.ndarray:
    """The default backend: the room posterior of the classes seen in the visible cloud.

    Args:
      record: context record with ``visible_points`` f32[V 4].

    Returns:
      f64[5] p(r | c) over ``ROOMS``.
    """
    from mdjax.synthdoor.sampler import seen_classes

    return room_posterior(seen_classes(np.asarray(record["visible_points"])))


def _read_jsonl(path: Path) -> list[dict]:
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def load_gate_inputs(bench_dir) -> tuple[list[dict], dict]:
    """Reads what the gate needs from a SynthDoor directory (no GT clouds).

    Returns:
      ``(queries, contexts)``: the ``queries.jsonl`` rows and a dict context id ->
      ``contexts.jsonl`` record with ``visible_points`` f32[V 4] and ``bench_dir``.
    """
    d = Path(bench_dir)
    if not d.is_dir():
        raise ValueError(f"bench: expected a SynthDoor benchmark directory, {d} does not exist")
    for f in ("queries.jsonl", "contexts.jsonl"):
        if not (d / f).is_file():
            raise ValueError(f"bench: expected a SynthDoor directory with {f}, missing in {d}")
    queries = _read_jsonl(d / "queries.jsonl")
    if not queries:
        raise ValueError(f"bench: {d / 'queries.jsonl'} has no queries")
    need = ("query_id", "context", "room", "object", "gt_present", "plausibility", "task_ids")
    for q in queries:
        miss = [k for k in need if k not in q]
        if miss:
            raise ValueError(f"bench: query {q.get('query_id')!r} lacks field(s) {miss} in queries.jsonl")
        if q["room"] not in ROOMS or q["object"] not in DEFAULT_CLASSES:
            raise ValueError(f"bench: query {q['query_id']!r} has unknown room/object {q['room']!r}/{q['object']!r}")
    contexts = {}
    for rec in _read_jsonl(d / "contexts.jsonl"):
        vis = d / rec["visible"]
        if not vis.is_file():
            raise ValueError(f"bench: visible cloud {rec['visible']} of context {rec['context']} missing in {d}")
        rec = dict(rec, visible_points=np.load(vis).astype(np.float32), bench_dir=str(d))
        contexts[rec["context"]] = rec
    missing = sorted({q["context"] for q in queries} - set(contexts))
    if missing:
        raise ValueError(f"bench: contexts {missing[:5]} of queries.jsonl are missing from contexts.jsonl")
    return queries, contexts


def context_posteriors(contexts: dict, ids: Sequence[str], posterior_fn: Callable | None = None, *,
                       progress: bool = False) -> np.ndarray:
    """Room posterior per context.

    Args:
      contexts: context id -> record (:func:`load_gate_inputs`).
      ids: the context ids, in output order.
      posterior_fn: :class:`RoomPosteriorFn`; default :func:`visible_posterior`.

    Returns:
      f64[C 5] rows summing to 1.
    """
    fn = posterior_fn or visible_posterior
    it = ids
    if progress:
        from tqdm import tqdm

        it = tqdm(ids, desc="gate room posterior", unit="ctx")
    out = []
    for cid in it:
        p = np.asarray(fn(contexts[cid]), np.float64)
        if p.shape != (len(ROOMS),) or not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
            raise ValueError(f"posterior_fn: expected f[5] non-negative with positive sum for context {cid}, "
                             f"got {p!r}")
        out.append(p / p.sum())
    return np.array(out, np.float64).reshape(-1, len(ROOMS))


def gate_scores(posterior, objects, *, prior=None) -> np.ndarray:
    """s = Σ_r p(r | c) π(o | r) per query.

    Args:
      posterior: f[N 5] room posterior of each query's context.
      objects: int[N] object index (``DEFAULT_CLASSES`` order).
      prior: f[10 5] π(o | r); default :func:`.prior.prior_matrix`.

    Returns:
      f64[N] scores in [0, 1].
    """
    p = np.asarray(posterior, np.float64)
    o = np.asarray(objects)
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    if p.ndim != 2 or p.shape[1] != len(ROOMS):
        raise ValueError(f"posterior: expected f[N 5], got shape {p.shape}")
    if o.shape != (len(p),) or not np.issubdtype(o.dtype, np.integer) or np.any((o < 0) | (o >= len(DEFAULT_CLASSES))):
        raise ValueError(f"objects: expected int[{len(p)}] in [0, 10), got {o!r}")
    if pi.shape != (len(DEFAULT_CLASSES), len(ROOMS)) or not np.all((pi >= 0) & (pi <= 1)):
        raise ValueError(f"prior: expected f[10 5] in [0, 1], got shape {pi.shape}")
    return np.einsum("nr,nr->n", p, pi[o])


def _check_gamma(gamma, field: str = "gamma") -> float:
    return validate.as_unit(gamma, field=field)


def gate_groups(scores, gt_present, plausible, gamma: float = GAMMA) -> np.ndarray:
    """The group of every query at threshold γ (module docstring).

    Args:
      scores: f[N] gate scores; gt_present: bool[N]; plausible: bool[N] π(o | r*) > 0.
      gamma: threshold in [0, 1]; a query passes iff ``score ≥ gamma``.

    Returns:
      str[N] entries of :data:`GROUPS`.
    """
    g = _check_gamma(gamma)
    s, y, pl = np.asarray(scores, np.float64), np.asarray(gt_present, bool), np.asarray(plausible, bool)
    if not (s.shape == y.shape == pl.shape) or s.ndim != 1:
        raise ValueError(f"scores/gt_present/plausible: expected equal shapes [N], got {s.shape}, {y.shape}, {pl.shape}")
    ok = s >= g
    return np.select([y & ok, y & ~ok, ~y & ok & pl, ~y & ok & ~pl], list(GROUPS[:4]), GROUPS[4]).astype(object)


def breakpoint_row(groups) -> dict:
    """Counts of one γ (module docstring: breakpoint table).

    Returns:
      {active, skipped_absent, gt_fallback, plausible_gen, unlikely_gen, gt_pass, queries} (ints).
    """
    g = np.asarray(groups, object)
    n = {k: int(np.sum(g == k)) for k in GROUPS}
    return {"active": n["gt_pass"] + n["gt_fallback"] + n["plausible_gen"] + n["unlikely_gen"],
            "skipped_absent": n["skipped_absent"], "gt_fallback": n["gt_fallback"],
            "plausible_gen": n["plausible_gen"], "unlikely_gen": n["unlikely_gen"], "gt_pass": n["gt_pass"],
            "queries": len(g)}


def gamma_sweep(scores, gt_present, plausible, gammas: Sequence[float] = GAMMAS) -> list[dict]:
    """Breakpoint rows ``{gamma, **breakpoint_row}`` for every γ of ``gammas``."""
    gs = [_check_gamma(g, "gammas") for g in gammas]
    if not gs:
        raise ValueError("gammas: expected at least one threshold")
    return [{"gamma": g, **breakpoint_row(gate_groups(scores, gt_present, plausible, g))} for g in gs]


def gate_accounting(scores, groups, keys, names: Sequence[str]) -> list[dict]:
    """Gate accounting per key (room or object) plus a total (module docstring).

    Args:
      scores: f[N]; groups: str[N] (:func:`gate_groups`); keys: str[N] room or object per query.
      names: the keys to report, in order.

    Returns:
      one dict per name and a final ``"total"``: key, queries, gt, pass, tp, fn, gen_absent, unlikely,
      mean_score, gt_recall, plausibility_precision (ratios None when undefined).
    """
    s, g, k = np.asarray(scores, np.float64), np.asarray(groups, object), np.asarray(keys, object)
    rows = []
    for name, m in [(n, k == n) for n in names] + [("total", np.ones(len(k), bool))]:
        gg = g[m]
        tp, fn = int(np.sum(gg == "gt_pass")), int(np.sum(gg == "gt_fallback"))
        pla, unl = int(np.sum(gg == "plausible_gen")), int(np.sum(gg == "unlikely_gen"))
        npass = tp + pla + unl
        rows.append({"key": name, "queries": int(m.sum()), "gt": tp + fn, "pass": npass, "tp": tp, "fn": fn,
                     "gen_absent": pla + unl, "unlikely": unl,
                     "mean_score": float(s[m].mean()) if m.any() else None,
                     "gt_recall": tp / (tp + fn) if tp + fn else None,
                     "plausibility_precision": (npass - unl) / npass if npass else None})
    return rows


__all__ = ["GAMMA", "GAMMAS", "GROUPS", "POSTERIOR_FLOOR", "RoomPosteriorFn", "breakpoint_row",
           "context_posteriors", "gamma_sweep", "gate_accounting", "gate_groups", "gate_scores",
           "load_gate_inputs", "visible_posterior"]
