"""Calibration of the gate score on a split of contexts (optax, grouped cross-validation of the
penalty), calibrated scores, reliability bins, expected calibration error and log-loss
(the model: :mod:`mdjax.synthdoor.gate`)."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import numpy as np

from mdjax.synthdoor.prior import prior_matrix
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES
from mdjax.synthdoor.gate.scoring import POSTERIOR_FLOOR, gate_scores


SPLIT_NAMES = ("calibration", "evaluation")
ECE_BINS = 10
LOGLOSS_EPS = 1e-6
TABLE_EPS = 0.01
L2_GRID = (0.01, 0.1, 1.0, 10.0)
CV_FOLDS = 5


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


__all__ = ["CV_FOLDS", "Calibration", "ECE_BINS", "L2_GRID", "LOGLOSS_EPS", "SPLIT_NAMES", "TABLE_EPS",
           "calibrate", "calibrated_scores", "expected_calibration_error", "log_loss", "reliability_bins",
           "split_contexts"]
