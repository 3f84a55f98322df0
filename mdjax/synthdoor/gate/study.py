"""The gate study over a SynthDoor benchmark (issue 4 §3; SPEC §4 "Gate study";
paper appendix "VLM Gate and Threshold Selection").

**Score.** For a context ``c`` and a queried object ``o`` the gate score is the
room-conditioned plausibility (paper eq. ``vlm_room_conditioned_gate``)::

    s(c, o) = Σ_r p(r | c) π(o | r)

with π(o | r) the room–object prior table (:func:`.prior.prior_matrix`) and
p(r | c) a room posterior for the context. Without VLM weights the posterior
comes from the visible evidence: the Bayesian room posterior
(:func:`.prior.room_posterior`) of the classes seen in the context's visible
observed cloud (:func:`.sampler.seen_classes`). A VLM backend plugs in through
``posterior_fn`` (:class:`RoomPosteriorFn`): any callable that maps a context
record to f[5] over ``ROOMS``.

**Policy** at threshold γ (default :data:`GAMMA` = 0.40): a GT-absent query is
generated iff ``s ≥ γ``, otherwise skipped; a GT-present query is always kept
(when ``s < γ`` it takes the GT-present fallback path). Every query falls in
exactly one *group* (:data:`GROUPS`):

* ``gt_pass``        — GT present, ``s ≥ γ`` (a gate true positive);
* ``gt_fallback``    — GT present, ``s < γ`` (a gate miss, kept by the fallback);
* ``plausible_gen``  — GT absent, ``s ≥ γ``, room-plausible: π(o | r*) > 0 for
  the context's true room r* (the query's ``plausibility`` field);
* ``unlikely_gen``   — GT absent, ``s ≥ γ``, room-unlikely: π(o | r*) = 0;
* ``skipped_absent`` — GT absent, ``s < γ`` (no generation).

Breakpoint table (paper ``tab:gamma_threshold_breakpoints``), per γ:
*Active* = all GT-present queries + generated GT-absent queries
(= gt_pass + gt_fallback + plausible_gen + unlikely_gen); *Skipped absent* =
skipped_absent; *GT fallback* = gt_fallback; *Plausible gen.* =
plausible_gen; *Unlikely gen.* = unlikely_gen. Active + skipped = queries.

Gate accounting by room / object (paper ``tab:app_room_gate_accuracy_current``,
``tab:app_object_gate_accuracy_current``): *Pass* = queries with ``s ≥ γ``;
*TP* = gt_pass; *FN* = gt_fallback; *Gen. absent* = plausible_gen +
unlikely_gen; *Unlikely* = unlikely_gen; *Mean score* = mean s; *GT recall* =
TP / GT; *Plaus. prec.* = (Pass − Unlikely) / Pass (a passing query is
credited when it is GT present or room-plausible). Undefined ratios (empty
denominators) are ``None``.

**Calibration** (:func:`calibrate`). The paper calls π an offline-calibrated
table; we fit, by full-batch Adam (optax) on the binary cross-entropy of GT
presence over the *calibration split* of contexts only, the model::

    q(c, o) = Σ_r softmax_r(log p(r | c) / T) · sigmoid(θ_or)

with logits θ f[10 5] (initialised at logit(clip(π, ε, 1 − ε)), ε =
:data:`TABLE_EPS`) and a temperature T = exp(t) (initialised at 1), plus a
Gaussian penalty ``l2 · mean((θ − θ₀)²)`` that keeps cells with little
calibration evidence at the prior (a MAP fit). ``l2`` is chosen from
:data:`L2_GRID` by grouped :data:`CV_FOLDS`-fold cross-validation over the
contexts *of the calibration split* (held-out log-loss), then the model is
refit on the whole calibration split. The split is by context, seeded
(:func:`split_contexts`). Reported on the *evaluation split*: the expected
calibration error (:func:`expected_calibration_error`, :data:`ECE_BINS` = 10
equal-width bins over [0, 1]) and the log-loss (:func:`log_loss`,
probabilities clipped to [:data:`LOGLOSS_EPS`, 1 − :data:`LOGLOSS_EPS`]) of
the raw score s (before) and of q (after), and a reliability diagram. The
gate decisions and the breakpoint table use the raw score s (the paper's
table); the calibrated score is reported beside it, and its sweep is
computed on the evaluation split only.

Outputs of :func:`gate_study` (``OUT/gate/`` of ``mdjax reproduce``):
``decisions.jsonl``, ``summary.json``, ``gate_sweep.{md,csv,tex}``,
``gate_sweep_calibrated.*``, ``gate_by_room.*``, ``gate_by_object.*``,
``heatmaps.png``, ``gate_sweep.png``, ``reliability.png`` — all written
atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from mdjax.formats import finite_or_none
from mdjax.io import atomic_path, atomic_write_text, write_json
from mdjax.report import table
from mdjax.synthdoor.prior import prior_matrix, room_posterior
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES

GAMMA = 0.40
GAMMAS = (0.0, 0.2, 0.3, 0.4, 0.5, 0.6)
GROUPS = ("gt_pass", "gt_fallback", "plausible_gen", "unlikely_gen", "skipped_absent")
SPLIT_NAMES = ("calibration", "evaluation")
ECE_BINS = 10
LOGLOSS_EPS = 1e-6
TABLE_EPS = 0.01
POSTERIOR_FLOOR = 1e-12
L2_GRID = (0.01, 0.1, 1.0, 10.0)
CV_FOLDS = 5
SWEEP_HEADER = ["gamma", "Active", "Skipped absent", "GT fallback", "Plausible gen.", "Unlikely gen."]
ACCOUNT_HEADER = ["Queries", "GT", "Pass", "TP", "FN", "Gen. absent", "Unlikely", "Mean score", "GT recall",
                  "Plaus. prec."]
ROOM_NAMES = {"bathroom": "Bathroom", "bedroom": "Bedroom", "kitchen": "Kitchen", "living_room": "Living room",
              "office": "Office"}
ROOM_SHORT = {"bathroom": "Bath", "bedroom": "Bed", "kitchen": "Kit", "living_room": "Living", "office": "Office"}


class RoomPosteriorFn(Protocol):
    """A room-posterior backend: context record -> f[5] over ``ROOMS`` (non-negative, positive sum).

    The record is the context's ``contexts.jsonl`` entry plus ``visible_points``
    f32[V 4] (the visible observed cloud) and ``bench_dir`` (str; images are
    ``bench_dir/record["images"]``, the crop ``record["crop"]``). An optional
    ``name`` attribute is recorded in the summary.
    """

    def __call__(self, record: dict) -> np.ndarray: ...


# -- inputs ------------------------------------------------------------------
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


# -- scores and decisions ------------------------------------------------------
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
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"{field}: expected a number in [0, 1], got {gamma!r}") from None
    if not 0.0 <= g <= 1.0:
        raise ValueError(f"{field}: expected a number in [0, 1], got {gamma!r}")
    return g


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


# -- calibration metrics -------------------------------------------------------
def reliability_bins(prob, outcome, *, bins: int = ECE_BINS) -> dict:
    """Equal-width reliability bins over [0, 1]: bin b holds ``b/B ≤ p < (b+1)/B`` (the last bin closed).

    Args:
      prob: f[N] predicted probabilities in [0, 1]; outcome: bool[N].
      bins: number of bins B >= 1.

    Returns:
      {edges f[B+1], count int[B], mean_prob f[B], frequency f[B]} (NaN in empty bins).
    """
    p, y = np.asarray(prob, np.float64), np.asarray(outcome, np.float64)
    if not isinstance(bins, int) or bins < 1:
        raise ValueError(f"bins: expected an int >= 1, got {bins!r}")
    if p.shape != y.shape or p.ndim != 1 or len(p) == 0:
        raise ValueError(f"prob/outcome: expected equal non-empty shapes [N], got {p.shape}, {y.shape}")
    if not np.all((p >= 0) & (p <= 1)):
        raise ValueError("prob: expected probabilities in [0, 1]")
    idx = np.minimum((p * bins).astype(np.int64), bins - 1)
    count = np.bincount(idx, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(idx, p, bins) / count
        freq = np.bincount(idx, y, bins) / count
    return {"edges": np.linspace(0, 1, bins + 1), "count": count, "mean_prob": mean_p, "frequency": freq}


def expected_calibration_error(prob, outcome, *, bins: int = ECE_BINS) -> float:
    """ECE = Σ_b (n_b / N) · |freq_b − mean_prob_b| over equal-width bins (:func:`reliability_bins`)."""
    r = reliability_bins(prob, outcome, bins=bins)
    m = r["count"] > 0
    return float(np.sum(r["count"][m] / r["count"].sum() * np.abs(r["frequency"][m] - r["mean_prob"][m])))


def log_loss(prob, outcome, *, eps: float = LOGLOSS_EPS) -> float:
    """Mean binary cross-entropy, probabilities clipped to [eps, 1 − eps]."""
    p = np.clip(np.asarray(prob, np.float64), eps, 1 - eps)
    y = np.asarray(outcome, np.float64)
    if p.shape != y.shape or p.ndim != 1 or len(p) == 0:
        raise ValueError(f"prob/outcome: expected equal non-empty shapes [N], got {p.shape}, {y.shape}")
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log1p(-p)))


# -- calibration fit -----------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Calibration:
    """A fitted gate calibration (module docstring).

    Attributes:
      table: f64[10 5] calibrated π(o | r) = sigmoid(θ).
      temperature: T of the room posterior.
      loss_initial: training log-loss at the initial parameters (θ₀, T = 1).
      loss_final: training log-loss (no penalty) at the fitted parameters.
      steps, lr: optimiser settings; l2: the penalty weight used.
      cv_loss: held-out log-loss per candidate ``l2`` (grouped K-fold inside the
        calibration split), empty when ``l2`` was given as one number.
    """

    table: np.ndarray
    temperature: float
    loss_initial: float
    loss_final: float
    steps: int
    lr: float
    l2: float
    cv_loss: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        return {"table": np.round(self.table, 6).tolist(), "temperature": self.temperature,
                "loss_initial": self.loss_initial, "loss_final": self.loss_final, "steps": self.steps,
                "lr": self.lr, "l2": self.l2, "cv_loss": {f"{k:g}": v for k, v in self.cv_loss.items()},
                "rows": list(DEFAULT_CLASSES), "columns": list(ROOMS)}


def _model_prob(params, logp, objects):
    """q[N] = Σ_r softmax(logp / T) σ(θ[o])  (jnp)."""
    import jax
    import jax.numpy as jnp

    w = jax.nn.softmax(logp * jnp.exp(-params["log_t"]), axis=-1)
    return jnp.sum(w * jax.nn.sigmoid(params["logits"][objects]), axis=-1)


def _bce(q, y, w):
    """Weighted mean binary cross-entropy (jnp), q clipped to [LOGLOSS_EPS, 1 − LOGLOSS_EPS]."""
    import jax.numpy as jnp

    q = jnp.clip(q, LOGLOSS_EPS, 1 - LOGLOSS_EPS)
    return -jnp.sum(w * (y * jnp.log(q) + (1 - y) * jnp.log1p(-q))) / jnp.maximum(jnp.sum(w), 1e-12)


def _log_posterior(posterior) -> np.ndarray:
    return np.log(np.maximum(np.asarray(posterior, np.float64), POSTERIOR_FLOOR))


@functools.lru_cache(maxsize=8)
def _fitter(steps: int, lr: float):
    """jit(vmap) of one full-batch Adam fit over (weights f[F N], l2 f[F]): returns params with a leading F."""
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.adam(lr)

    def fit_one(w, l2, logp, objects, y, theta0):
        params = {"logits": theta0, "log_t": jnp.zeros((), jnp.float32)}

        def loss(p):
            return _bce(_model_prob(p, logp, objects), y, w) + l2 * jnp.mean((p["logits"] - theta0) ** 2)

        def step(carry, _):
            p, s = carry
            u, s = opt.update(jax.grad(loss)(p), s, p)
            return (optax.apply_updates(p, u), s), None

        (p, _), _ = jax.lax.scan(step, (params, opt.init(params)), None, length=steps)
        return p

    return jax.jit(jax.vmap(fit_one, in_axes=(0, 0, None, None, None, None)))


def _fold_ids(groups, folds: int) -> np.ndarray:
    """int[N] fold of each sample: the sorted unique groups dealt round-robin (deterministic)."""
    _, inv = np.unique(np.asarray(groups, object).astype(str), return_inverse=True)
    return inv % folds


def calibrate(posterior, objects, gt_present, *, prior=None, steps: int = 1500, lr: float = 0.05,
              l2: float | Sequence[float] = L2_GRID, groups=None, folds: int = 5) -> Calibration:
    """Fits the table logits and the room-posterior temperature (module docstring) by full-batch Adam.

    Deterministic (fixed initialisation, full batch, no randomness). When ``l2`` is a
    sequence, its value is chosen by grouped K-fold cross-validation *inside* the
    given data (folds: the sorted unique ``groups`` dealt round-robin), minimising
    the held-out log-loss; then the model is refit on all the data.

    Args:
      posterior: f[N 5] room posterior of each query's context (calibration split only).
      objects: int[N] object index; gt_present: bool[N].
      prior: f[10 5] initial table; default :func:`.prior.prior_matrix`.
      steps: Adam steps (>= 1); lr: learning rate (> 0).
      l2: penalty weight (>= 0), or candidates for cross-validation.
      groups: [N] group (context id) per query for the folds; default one group per query.
      folds: number of folds (>= 2) for cross-validation.
    """
    import jax
    import jax.numpy as jnp

    o = np.asarray(objects)
    gate_scores(posterior, o, prior=prior)          # validates shapes
    y = np.asarray(gt_present)
    if y.shape != o.shape or len(y) == 0:
        raise ValueError(f"gt_present: expected bool[{len(o)}] (non-empty), got shape {y.shape}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    if not lr > 0:
        raise ValueError(f"lr: expected > 0, got {lr!r}")
    grid = [float(v) for v in np.atleast_1d(np.asarray(l2, np.float64))]
    if not grid or not all(v >= 0 for v in grid):
        raise ValueError(f"l2: expected a number >= 0 or a non-empty sequence of them, got {l2!r}")
    cv = np.ndim(l2) > 0
    if cv and (not isinstance(folds, int) or folds < 2):
        raise ValueError(f"folds: expected an int >= 2, got {folds!r}")
    grp = np.arange(len(o)) if groups is None else np.asarray(groups, object)
    if grp.shape != o.shape:
        raise ValueError(f"groups: expected [{len(o)}] (one per query), got shape {grp.shape}")
    if cv and len(np.unique(grp.astype(str))) < folds:
        raise ValueError(f"groups: cross-validation needs at least folds={folds} groups, got {len(np.unique(grp))}")

    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    t0 = np.clip(pi, TABLE_EPS, 1 - TABLE_EPS)
    theta0 = jnp.asarray(np.log(t0) - np.log1p(-t0), jnp.float32)
    logp = jnp.asarray(_log_posterior(posterior), jnp.float32)
    oj, yj = jnp.asarray(o, jnp.int32), jnp.asarray(y, jnp.float32)
    fit = _fitter(steps, float(lr))
    ones = jnp.ones((1, len(o)), jnp.float32)

    cv_loss = {}
    if cv:
        fold = _fold_ids(grp, folds)
        w = np.stack([(fold != k) for _ in grid for k in range(folds)]).astype(np.float32)   # [G·F N]
        lam = np.repeat(np.asarray(grid, np.float32), folds)
        ps = fit(jnp.asarray(w), jnp.asarray(lam), logp, oj, yj, theta0)
        q = jax.vmap(_model_prob, in_axes=(0, None, None))(ps, logp, oj)                    # [G·F N]
        held = np.asarray(jax.vmap(_bce, in_axes=(0, None, 0))(q, yj, jnp.asarray(1.0 - w)))
        # pooled held-out loss: every sample is held out exactly once per candidate
        n_held = (1.0 - w).sum(1)
        for i, v in enumerate(grid):
            sl = slice(i * folds, (i + 1) * folds)
            cv_loss[v] = float(np.sum(held[sl] * n_held[sl]) / np.sum(n_held[sl]))
        best = min(grid, key=lambda v: (cv_loss[v], -v))            # ties: the stronger penalty
    else:
        best = grid[0]
    p = fit(ones, jnp.asarray([best], jnp.float32), logp, oj, yj, theta0)
    fitted = {k: v[0] for k, v in p.items()}
    init = {"logits": theta0, "log_t": jnp.zeros((), jnp.float32)}
    return Calibration(table=np.asarray(jax.nn.sigmoid(fitted["logits"]), np.float64),
                       temperature=float(jnp.exp(fitted["log_t"])),
                       loss_initial=float(_bce(_model_prob(init, logp, oj), yj, ones[0])),
                       loss_final=float(_bce(_model_prob(fitted, logp, oj), yj, ones[0])),
                       steps=steps, lr=float(lr), l2=best, cv_loss=cv_loss)


def calibrated_scores(posterior, objects, calibration: Calibration) -> np.ndarray:
    """q = Σ_r softmax_r(log p(r | c) / T) · table[o, r] (numpy, float64).

    Args:
      posterior: f[N 5]; objects: int[N]; calibration: a :class:`Calibration`.

    Returns:
      f64[N] calibrated presence probabilities.
    """
    gate_scores(posterior, objects, prior=calibration.table)    # validates
    z = _log_posterior(posterior) / calibration.temperature
    w = np.exp(z - z.max(-1, keepdims=True))
    w /= w.sum(-1, keepdims=True)
    return np.einsum("nr,nr->n", w, calibration.table[np.asarray(objects)])


def split_contexts(context_ids: Sequence[str], fraction: float, seed: int) -> dict:
    """Seeded split of contexts into calibration / evaluation.

    The sorted unique ids are permuted by ``numpy.random.default_rng(seed)``;
    the first ``round(fraction · C)`` (at least 1, at most C − 1) form the
    calibration split.

    Returns:
      dict context id -> ``"calibration"`` | ``"evaluation"``.
    """
    try:
        f = float(fraction)
    except (TypeError, ValueError):
        raise ValueError(f"calibration_fraction: expected a number in (0, 1), got {fraction!r}") from None
    if not 0 < f < 1:
        raise ValueError(f"calibration_fraction: expected a number in (0, 1), got {fraction!r}")
    ids = sorted(set(context_ids))
    if len(ids) < 2:
        raise ValueError(f"bench: the calibration split needs at least 2 contexts, got {len(ids)}")
    n_cal = int(min(max(round(f * len(ids)), 1), len(ids) - 1))
    perm = np.random.default_rng(int(seed)).permutation(len(ids))
    cal = {ids[i] for i in perm[:n_cal]}
    return {c: SPLIT_NAMES[0] if c in cal else SPLIT_NAMES[1] for c in ids}


# -- outputs -----------------------------------------------------------------
def _write_tables(out: Path, stem: str, header, rows) -> None:
    for style, ext in (("markdown", "md"), ("csv", "csv"), ("latex", "tex")):
        atomic_write_text(out / f"{stem}.{ext}", table(header, rows, style=style))


def sweep_rows(sweep) -> list[list]:
    """Table rows (:data:`SWEEP_HEADER`) of breakpoint rows (:func:`gamma_sweep`)."""
    return [[f"{r['gamma']:.2f}", r["active"], r["skipped_absent"], r["gt_fallback"], r["plausible_gen"],
             r["unlikely_gen"]] for r in sweep]


def _account_rows(acc, label):
    return [[label(r["key"]), r["queries"], r["gt"], r["pass"], r["tp"], r["fn"], r["gen_absent"], r["unlikely"],
             r["mean_score"], r["gt_recall"], r["plausibility_precision"]] for r in acc]


def _save_fig(fig, path: Path) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")


def _new_fig(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def heatmap_panels(queries_room, queries_object, gt_present, scores, kept, calibration: Calibration | None,
                   *, prior=None) -> list[tuple[str, np.ndarray]]:
    """The object × room panels (each f64[10 5], NaN where a room has no query).

    A: the prior table π(o | r); B: empirical GT presence frequency per (object, true room);
    C: calibrated table (when given); D: mean gate score s; E: active (kept) rate at γ.
    """
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    r = np.array([ROOMS.index(x) for x in queries_room])
    o = np.array([DEFAULT_CLASSES.index(x) for x in queries_object])

    def cell_mean(v):
        s = np.zeros((len(DEFAULT_CLASSES), len(ROOMS)))
        n = np.zeros_like(s)
        np.add.at(s, (o, r), np.asarray(v, np.float64))
        np.add.at(n, (o, r), 1.0)
        with np.errstate(invalid="ignore"):
            return s / n

    panels = [("A  prior π(o|r)", pi), ("B  GT presence frequency", cell_mean(gt_present))]
    if calibration is not None:
        panels.append((f"C  calibrated π (T={calibration.temperature:.2f})", calibration.table))
    panels += [("D  mean gate score s", cell_mean(scores)), ("E  active rate", cell_mean(kept))]
    return panels


def plot_heatmaps(panels, path: Path, *, gamma: float) -> None:
    """Annotated object × room heat maps on a shared 0–1 scale."""
    fig = _new_fig(2.3 * len(panels) + 0.8, 4.4)
    axes = fig.subplots(1, len(panels), sharey=True)
    im = None
    for ax, (title, m) in zip(np.atleast_1d(axes), panels):
        im = ax.imshow(np.ma.masked_invalid(m), cmap="Blues", vmin=0, vmax=1, aspect="auto")
        if title.startswith("E"):
            title = f"{title}, γ={gamma:.2f}"
        ax.set_title(title, fontsize=8)
        ax.set_xticks(range(len(ROOMS)), [ROOM_SHORT[x] for x in ROOMS], rotation=45, fontsize=7)
        ax.set_yticks(range(len(DEFAULT_CLASSES)), DEFAULT_CLASSES, fontsize=7)
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                v = m[i, j]
                ax.text(j, i, "–" if not np.isfinite(v) else f"{v:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if np.isfinite(v) and v > 0.6 else "black")
    fig.colorbar(im, ax=axes, shrink=0.8, fraction=0.02)
    _save_fig(fig, path)


def plot_sweep(sweep, path: Path, *, gamma: float) -> None:
    """Counts vs γ (paper fig:gamma_threshold_study)."""
    fig = _new_fig(6.0, 3.8)
    ax = fig.subplots()
    g = [r["gamma"] for r in sweep]
    for key, label, color in (("active", "Active (gen. or fallback)", "#2a6f97"),
                              ("skipped_absent", "Skipped GT-absent", "#54606f"),
                              ("plausible_gen", "Plausible absent generated", "#2f855a"),
                              ("gt_fallback", "GT-present fallback", "#d97706"),
                              ("unlikely_gen", "Unlikely absent generated", "#be403e")):
        ax.plot(g, [r[key] for r in sweep], "o-", label=label, color=color, lw=1.2, ms=4)
    ax.axvline(gamma, ls="--", color="0.4", lw=0.8)
    ax.set_xlabel("gate threshold γ")
    ax.set_ylabel("query count")
    ax.set_ylim(0, max(r["queries"] for r in sweep) * 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    _save_fig(fig, path)


def plot_reliability(before: dict, after: dict, ece: tuple[float, float], path: Path) -> None:
    """Reliability diagram (observed frequency vs mean predicted probability per bin) and bin counts."""
    fig = _new_fig(5.0, 5.6)
    ax, axc = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    e = before["edges"]
    ctr = 0.5 * (e[:-1] + e[1:])
    w = e[1] - e[0]
    ax.plot([0, 1], [0, 1], ":", color="0.5", lw=0.8)
    for r, lab, c, off in ((before, f"raw score s (ECE {ece[0]:.3f})", "#be403e", -0.2),
                           (after, f"calibrated (ECE {ece[1]:.3f})", "#2a6f97", 0.2)):
        m = r["count"] > 0
        ax.plot(r["mean_prob"][m], r["frequency"][m], "o-", color=c, label=lab, ms=4)
        axc.bar(ctr + off * w, r["count"], width=0.4 * w, color=c)
    ax.set_ylabel("observed GT-presence frequency")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Gate reliability, evaluation split ({len(ctr)} equal-width bins)", fontsize=9)
    axc.set_xlabel("predicted presence probability")
    axc.set_ylabel("queries")
    _save_fig(fig, path)


_json_float = finite_or_none


def gate_study(bench_dir, out_dir, *, gamma: float = GAMMA, gammas: Sequence[float] = GAMMAS,
               calibration_fraction: float = 0.5, seed: int = 0, posterior_fn: Callable | None = None,
               progress: bool = True, steps: int = 1500, lr: float = 0.05,
               l2: float | Sequence[float] = L2_GRID) -> dict:
    """Runs the gate study on a SynthDoor benchmark and writes its files (module docstring).

    Args:
      bench_dir: SynthDoor directory (``queries.jsonl``, ``contexts.jsonl``, ``visible/``).
      out_dir: output directory (created).
      gamma: operating threshold in [0, 1].
      gammas: sweep thresholds, each in [0, 1].
      calibration_fraction: fraction of contexts in the calibration split, in (0, 1).
      seed: split seed.
      posterior_fn: room-posterior backend (:class:`RoomPosteriorFn`); default :func:`visible_posterior`.
      progress: tqdm progress bar over contexts.
      steps, lr, l2: calibration settings (:func:`calibrate`; ``l2`` a number or candidates for
        cross-validation inside the calibration split).

    Returns:
      the summary (also ``summary.json``).
    """
    g = _check_gamma(gamma)
    gs = [_check_gamma(x, "gammas") for x in gammas]
    if not gs:
        raise ValueError("gammas: expected at least one threshold")
    if posterior_fn is not None and not callable(posterior_fn):
        raise ValueError(f"posterior_fn: expected a callable or None, got {posterior_fn!r}")
    timings = {}
    t = time.perf_counter()
    queries, contexts = load_gate_inputs(bench_dir)
    split = split_contexts([q["context"] for q in queries], calibration_fraction, seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings["load"] = time.perf_counter() - t

    t = time.perf_counter()
    ids = sorted({q["context"] for q in queries})
    post_ctx = context_posteriors(contexts, ids, posterior_fn, progress=progress)
    pos = {c: i for i, c in enumerate(ids)}
    cidx = np.array([pos[q["context"]] for q in queries], np.int64)
    post = post_ctx[cidx]                                                          # [Q 5]
    obj = np.array([DEFAULT_CLASSES.index(q["object"]) for q in queries], np.int64)
    y = np.array([bool(q["gt_present"]) for q in queries])
    plaus = np.array([float(q["plausibility"]) > 0 for q in queries])
    rooms = np.array([q["room"] for q in queries], object)
    objs = np.array([q["object"] for q in queries], object)
    is_cal = np.array([split[q["context"]] == SPLIT_NAMES[0] for q in queries])
    s = gate_scores(post, obj)
    timings["posterior"] = time.perf_counter() - t

    t = time.perf_counter()
    cal = calibrate(post[is_cal], obj[is_cal], y[is_cal], steps=steps, lr=lr, l2=l2,
                    groups=cidx[is_cal], folds=CV_FOLDS)
    sc = calibrated_scores(post, obj, cal)
    timings["calibration"] = time.perf_counter() - t

    t = time.perf_counter()
    groups = gate_groups(s, y, plaus, g)
    kept = groups != "skipped_absent"
    sweep = gamma_sweep(s, y, plaus, gs)
    ev = ~is_cal
    sweep_cal = gamma_sweep(sc[ev], y[ev], plaus[ev], gs)
    by_room = gate_accounting(s, groups, rooms, ROOMS)
    by_obj = gate_accounting(s, groups, objs, DEFAULT_CLASSES)

    def metrics(m):
        return {"queries": int(m.sum()), "gt_present": int(y[m].sum()),
                "ece_before": expected_calibration_error(s[m], y[m]),
                "ece_after": expected_calibration_error(sc[m], y[m]),
                "log_loss_before": log_loss(s[m], y[m]), "log_loss_after": log_loss(sc[m], y[m])}

    calib = {"bins": ECE_BINS, "binning": "equal-width on [0, 1]", "log_loss_eps": LOGLOSS_EPS,
             "evaluation": metrics(ev), "calibration_split_in_sample": metrics(is_cal), **cal.to_json()}
    from mdjax.synthdoor.sampler import seen_classes

    seen = np.array([seen_classes(contexts[q["context"]]["visible_points"])[o] for q, o in zip(queries, obj)])
    op = next((r for r in sweep if abs(r["gamma"] - g) < 1e-12), None) or {"gamma": g, **breakpoint_row(groups)}
    summary = {
        "bench": str(bench_dir), "gamma": g, "gammas": gs, "seed": int(seed),
        "posterior": getattr(posterior_fn, "name", None) or ("visible_evidence" if posterior_fn is None
                                                             else repr(posterior_fn)),
        "counts": {"queries": len(queries), "contexts": len(ids), "gt_present": int(y.sum()),
                   "gt_absent": int((~y).sum()), "room_plausible": int(plaus.sum()),
                   "calibration_contexts": int(sum(v == SPLIT_NAMES[0] for v in split.values())),
                   "evaluation_contexts": int(sum(v == SPLIT_NAMES[1] for v in split.values())),
                   "groups": {k: int(np.sum(groups == k)) for k in GROUPS},
                   "seen_queries": int(seen.sum()), "seen_queries_gt_present": int((seen & y).sum())},
        "operating_point": op, "breakpoints": sweep, "breakpoints_calibrated_evaluation": sweep_cal,
        "by_room": by_room, "by_object": by_obj, "calibration": calib,
        "room_posterior_accuracy": float(np.mean(np.array(ROOMS)[post_ctx.argmax(1)]
                                                 == np.array([contexts[c]["room"] for c in ids]))),
    }

    lines = []
    for q, si, sci, k, gr, cal_q in zip(queries, s, sc, kept, groups, is_cal):
        lines.append(json.dumps({"query_id": q["query_id"], "context": q["context"], "room": q["room"],
                                 "object": q["object"], "gt_present": bool(q["gt_present"]),
                                 "plausibility": float(q["plausibility"]), "score": round(float(si), 6),
                                 "score_calibrated": round(float(sci), 6), "kept": bool(k), "group": str(gr),
                                 "task_ids": list(q["task_ids"]),
                                 "split": SPLIT_NAMES[0] if cal_q else SPLIT_NAMES[1]}) + "\n")
    atomic_write_text(out / "decisions.jsonl", "".join(lines))
    _write_tables(out, "gate_sweep", SWEEP_HEADER, sweep_rows(sweep))
    _write_tables(out, "gate_sweep_calibrated", SWEEP_HEADER, sweep_rows(sweep_cal))
    _write_tables(out, "gate_by_room", ["Room"] + ACCOUNT_HEADER,
                  _account_rows(by_room, lambda k: "Total" if k == "total" else ROOM_NAMES[k]))
    _write_tables(out, "gate_by_object", ["Object"] + ACCOUNT_HEADER,
                  _account_rows(by_obj, lambda k: "Total" if k == "total" else k))
    timings["decisions"] = time.perf_counter() - t

    t = time.perf_counter()
    plot_heatmaps(heatmap_panels(rooms, objs, y, s, kept, cal), out / "heatmaps.png", gamma=g)
    plot_sweep(sweep, out / "gate_sweep.png", gamma=g)
    rb, ra = reliability_bins(s[ev], y[ev]), reliability_bins(sc[ev], y[ev])
    plot_reliability(rb, ra, (calib["evaluation"]["ece_before"], calib["evaluation"]["ece_after"]),
                     out / "reliability.png")
    summary["reliability_evaluation"] = {
        "edges": rb["edges"].tolist(),
        "before": {"count": rb["count"].tolist(), "mean_prob": [_json_float(v) for v in rb["mean_prob"]],
                   "frequency": [_json_float(v) for v in rb["frequency"]]},
        "after": {"count": ra["count"].tolist(), "mean_prob": [_json_float(v) for v in ra["mean_prob"]],
                  "frequency": [_json_float(v) for v in ra["frequency"]]}}
    timings["figures"] = time.perf_counter() - t
    summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
    summary["runtime_s"]["total"] = round(sum(timings.values()), 3)
    summary["files"] = sorted(["decisions.jsonl", "summary.json", "heatmaps.png", "gate_sweep.png", "reliability.png"]
                              + [f"{s_}.{e}" for s_ in ("gate_sweep", "gate_sweep_calibrated", "gate_by_room",
                                                        "gate_by_object") for e in ("md", "csv", "tex")])
    from mdjax.provenance import stamp

    settings = {"gamma": g, "gammas": gs, "calibration_fraction": calibration_fraction, "seed": seed,
                "posterior_fn": "visible_posterior" if posterior_fn is None else getattr(posterior_fn, "__name__",
                                                                                          type(posterior_fn).__name__),
                "steps": steps, "lr": lr, "l2": l2}
    summary = stamp(summary, settings=settings, inputs={f: Path(bench_dir) / f for f in ("queries.jsonl",
                                                                                        "contexts.jsonl")})
    write_json(out / "summary.json", summary)
    return summary
