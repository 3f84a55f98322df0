"""Finite-sample bounds and confidence intervals for empirical priors (SPEC §3).

Host-side (numpy / scipy). Every function accepts Python scalars or numpy
arrays (broadcast together) and validates eagerly, raising ``ValueError``
naming the field.

Conventions stated once:

* All intervals are **two-sided** with total miss probability ``delta``.
* A *finite class* of ``num_hypotheses = |T|`` estimates (e.g. |T| candidate
  trajectories scored on the same worlds) is covered simultaneously by the
  union bound: each estimate gets ``delta / |T|`` (Bonferroni). For Hoeffding
  this is the paper's ``P(∃π: |p̂_π − p_π| ≥ ε) ≤ 2|T| exp(−2Nε²)``, i.e.
  ``ε = sqrt(log(2|T|/δ) / (2N))``.
* Model mismatch (paper appendix B, eq. "empirical_posterior_bound"): the
  worlds are drawn from the model law Q, the quantity of interest is under
  the true law P, and ``|P(A) − Q(A)| ≤ TV(P, Q)``. The TV term cannot be
  estimated from the samples, so it is a user-supplied number that widens
  the Monte-Carlo interval additively; :class:`Estimate` reports it
  separately (``mc_lo``/``mc_hi`` are the Monte-Carlo-only interval).
* Every interval is clipped to ``[0, 1]`` (the quantities are probabilities
  or means of ``[0, 1]`` variables).

Methods (``method=``):

* ``"hoeffding"``: ``p̂ ± sqrt(log(2/δ')/(2N))``; valid for any i.i.d.
  ``[0, 1]`` variables; conservative.
* ``"wilson"``: Wilson score interval with ``z = Φ⁻¹(1 − δ'/2)``;
  Bernoulli only; *approximate* (coverage close to, not guaranteed above,
  ``1 − δ``; it can dip below nominal for small N or p near 0/1).
* ``"clopper_pearson"``: exact binomial interval from beta quantiles,
  ``[B(δ'/2; k, n−k+1), B(1−δ'/2; k+1, n−k)]``; Bernoulli only;
  coverage ≥ ``1 − δ`` for every p.
* ``"bernstein"``: empirical Bernstein (Maurer & Pontil 2009, Thm 4, made
  two-sided by a union over both tails):
  ``ε = sqrt(2 V log(4/δ') / N) + 7 log(4/δ') / (3 (N − 1))`` with ``V`` the
  *unbiased* sample variance (``ddof = 1``; for k successes in n Bernoulli
  trials ``V = k (n − k) / (n (n − 1))``). Needs ``N ≥ 2``. Valid for i.i.d.
  ``[0, 1]`` variables; tighter than Hoeffding when V is small.

Here ``δ' = δ / num_hypotheses``.

Beyond fixed-N intervals:

* :func:`betting_cs` — an anytime-valid confidence sequence for the mean of
  i.i.d. ``[0, 1]`` variables (Waudby-Smith & Ramdas 2023, JRSS-B, Thm 3,
  hedged capital with the predictable plug-in bets of their eq. (26)): the
  intervals after every sample hold *simultaneously* with probability
  ``≥ 1 − δ``, so "stop when the width ≤ ε" (:func:`stopping_time`) is a
  valid rule. A fixed-N interval re-checked after every sample is not.
* :func:`cluster_bootstrap` — a between-task interval: percentile bootstrap
  of a statistic of per-task values, resampling clusters (e.g. contexts) with
  replacement, vectorised over resamples.
* :func:`family` — the record of a family of intervals reported together
  (name, size, how simultaneous coverage is obtained).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy import special, stats

from mdjax import validate

METHODS = ("hoeffding", "wilson", "clopper_pearson", "bernstein")
BINARY_METHODS = ("wilson", "clopper_pearson")


# -- validation -------------------------------------------------------------
_fail = validate.fail


def _as_float_array(x, field: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        _fail(field, "a number or numeric array", x)
    if arr.size == 0:
        _fail(field, "a non-empty number or array", x)
    if not np.isfinite(arr).all():
        _fail(field, "finite values", x)
    return arr


def _check_delta(delta, field: str = "delta") -> np.ndarray:
    d = _as_float_array(delta, field)
    if not ((d > 0) & (d < 1)).all():
        _fail(field, "a number in (0, 1)", delta)
    return d


def _check_n(n, field: str = "n", minimum: int = 1) -> np.ndarray:
    arr = _as_float_array(n, field)
    if not (arr == np.round(arr)).all():
        _fail(field, "an integer sample count", n)
    if not (arr >= minimum).all():
        _fail(field, f"a sample count >= {minimum}", n)
    return arr


def _check_hypotheses(num_hypotheses, field: str = "num_hypotheses") -> np.ndarray:
    return _check_n(num_hypotheses, field=field, minimum=1)


def _check_eps(eps, field: str = "eps") -> np.ndarray:
    e = _as_float_array(eps, field)
    if not (e > 0).all():
        _fail(field, "a positive number", eps)
    return e


def _check_tv(tv, field: str = "tv") -> float:
    try:
        t = float(tv)
    except (TypeError, ValueError):
        _fail(field, "a number in [0, 1]", tv)
    if not (math.isfinite(t) and 0.0 <= t <= 1.0):
        _fail(field, "a number in [0, 1] (a total-variation distance)", tv)
    return t


def _check_method(method) -> str:
    if method not in METHODS:
        _fail("method", f"one of {METHODS}", repr(method))
    return method


def _scalar_or_array(x: np.ndarray):
    return float(x) if np.ndim(x) == 0 else x


# -- Hoeffding --------------------------------------------------------------
def hoeffding_eps(n, delta, *, num_hypotheses=1):
    """Two-sided Hoeffding half-width for a mean of N i.i.d. ``[0, 1]`` variables.

    ``P(|p̂ − p| ≥ ε) ≤ 2|T| exp(−2Nε²) = δ``  ⇒  ``ε = sqrt(log(2|T|/δ) / (2N))``.

    Args:
      n: int or i[...] number of samples N ≥ 1.
      delta: float or f[...] total miss probability in (0, 1).
      num_hypotheses: |T| ≥ 1, the size of the finite class (union bound).

    Returns:
      float or f64[...] ε (broadcast of the inputs).
    """
    n = _check_n(n)
    d = _check_delta(delta)
    h = _check_hypotheses(num_hypotheses)
    return _scalar_or_array(np.sqrt(np.log(2.0 * h / d) / (2.0 * n)))


def hoeffding_n(eps, delta, *, num_hypotheses=1):
    """Smallest integer N with ``hoeffding_eps(N, δ, |T|) ≤ ε``.

    ``N = ⌈log(2|T|/δ) / (2ε²)⌉`` (then corrected by ±1 for floating-point
    rounding so that the defining inequality holds exactly as computed by
    :func:`hoeffding_eps`).

    Args:
      eps: float or f[...] target half-width > 0.
      delta: float or f[...] in (0, 1).
      num_hypotheses: |T| ≥ 1.

    Returns:
      int or i64[...] N.
    """
    e = _check_eps(eps)
    d = _check_delta(delta)
    h = _check_hypotheses(num_hypotheses)
    c = np.log(2.0 * h / d) / 2.0
    n = np.maximum(np.ceil(c / (e * e)), 1.0)

    def eps_of(m):
        return np.sqrt(c / m)

    # Floating-point guard: make N the exact minimiser of the inequality.
    n = np.where(eps_of(n) > e, n + 1, n)
    n = np.where((n > 1) & (eps_of(np.maximum(n - 1, 1)) <= e), n - 1, n)
    n = n.astype(np.int64)
    return int(n) if n.ndim == 0 else n


def hoeffding_interval(mean, n, delta, *, num_hypotheses=1):
    """``[p̂ − ε, p̂ + ε] ∩ [0, 1]`` with ε from :func:`hoeffding_eps`.

    Args:
      mean: float or f[...] sample mean p̂ in [0, 1].
      n, delta, num_hypotheses: as in :func:`hoeffding_eps`.

    Returns:
      ``(lo, hi)`` floats or arrays.
    """
    m = _check_unit(mean, "mean")
    e = np.asarray(hoeffding_eps(n, delta, num_hypotheses=num_hypotheses))
    return _scalar_or_array(np.clip(m - e, 0, 1)), _scalar_or_array(np.clip(m + e, 0, 1))


def _check_unit(x, field: str) -> np.ndarray:
    arr = _as_float_array(x, field)
    if not ((arr >= 0) & (arr <= 1)).all():
        _fail(field, "values in [0, 1]", x)
    return arr


def _check_counts(k, n):
    n = _check_n(n)
    k = _as_float_array(k, "successes")
    if not (k == np.round(k)).all() or not ((k >= 0) & (k <= n)).all():
        _fail("successes", "integer counts in [0, n]", k)
    return k, n


# -- Wilson -----------------------------------------------------------------
def wilson_interval(successes, n, delta, *, num_hypotheses=1):
    """Wilson score interval (two-sided, approximate).

    With ``p̂ = k/n`` and ``z = Φ⁻¹(1 − δ'/2)``::

        centre = (p̂ + z²/(2n)) / (1 + z²/n)
        half   = z / (1 + z²/n) · sqrt(p̂(1 − p̂)/n + z²/(4n²))

    Args:
      successes: int or i[...] k in [0, n].
      n: int or i[...] trials ≥ 1.
      delta: float in (0, 1); num_hypotheses: |T| ≥ 1 (δ' = δ/|T|).

    Returns:
      ``(lo, hi)`` clipped to [0, 1].
    """
    k, n = _check_counts(successes, n)
    d = _check_delta(delta) / _check_hypotheses(num_hypotheses)
    z = special.ndtri(1.0 - d / 2.0)
    p = k / n
    z2n = z * z / n
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z / (1.0 + z2n) * np.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n))
    lo = np.where(k == 0, 0.0, np.clip(centre - half, 0, 1))
    hi = np.where(k == n, 1.0, np.clip(centre + half, 0, 1))
    return _scalar_or_array(lo), _scalar_or_array(hi)


# -- Clopper–Pearson --------------------------------------------------------
def clopper_pearson_interval(successes, n, delta, *, num_hypotheses=1):
    """Exact (Clopper–Pearson) binomial interval, two-sided.

    ``lo = Beta⁻¹(δ'/2; k, n − k + 1)`` (0 when k = 0),
    ``hi = Beta⁻¹(1 − δ'/2; k + 1, n − k)`` (1 when k = n). Closed forms:
    k = 0 gives ``hi = 1 − (δ'/2)^{1/n}``; k = n gives ``lo = (δ'/2)^{1/n}``.

    Args:
      successes, n, delta, num_hypotheses: as in :func:`wilson_interval`.

    Returns:
      ``(lo, hi)``.
    """
    k, n = _check_counts(successes, n)
    d = _check_delta(delta) / _check_hypotheses(num_hypotheses)
    a = d / 2.0
    with np.errstate(all="ignore"):
        lo = stats.beta.ppf(a, np.maximum(k, 1), n - k + 1)
        hi = stats.beta.ppf(1.0 - a, k + 1, np.maximum(n - k, 1))
    lo = np.where(k == 0, 0.0, lo)
    hi = np.where(k == n, 1.0, hi)
    return _scalar_or_array(lo), _scalar_or_array(hi)


# -- empirical Bernstein ----------------------------------------------------
def bernstein_eps(variance, n, delta, *, num_hypotheses=1):
    """Two-sided empirical-Bernstein half-width (Maurer & Pontil 2009, Thm 4).

    ``ε = sqrt(2 V log(4/δ') / N) + 7 log(4/δ') / (3 (N − 1))``, V the unbiased
    sample variance of N ≥ 2 i.i.d. ``[0, 1]`` variables, ``δ' = δ/|T|``
    (the theorem's one-sided ``log(2/δ)`` becomes ``log(4/δ)`` for both tails).

    Args:
      variance: float or f[...] sample variance (ddof = 1), in [0, 1/4·N/(N−1)].
      n: int or i[...] N ≥ 2.
      delta: float in (0, 1); num_hypotheses: |T| ≥ 1.

    Returns:
      float or f64[...] ε.
    """
    v = _as_float_array(variance, "variance")
    if not (v >= 0).all():
        _fail("variance", "a non-negative sample variance", variance)
    n = _check_n(n, minimum=2)
    d = _check_delta(delta) / _check_hypotheses(num_hypotheses)
    log_term = np.log(4.0 / d)
    return _scalar_or_array(np.sqrt(2.0 * v * log_term / n) + 7.0 * log_term / (3.0 * (n - 1.0)))


def bernstein_interval(mean, variance, n, delta, *, num_hypotheses=1):
    """``[mean − ε, mean + ε] ∩ [0, 1]`` with ε from :func:`bernstein_eps`."""
    m = _check_unit(mean, "mean")
    e = np.asarray(bernstein_eps(variance, n, delta, num_hypotheses=num_hypotheses))
    return _scalar_or_array(np.clip(m - e, 0, 1)), _scalar_or_array(np.clip(m + e, 0, 1))


# -- the estimate record ----------------------------------------------------
from mdjax.formats import finite_or_none as _json_number  # noqa: E402  (JSON number or None for NaN/inf)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A point estimate with its two-sided interval.

    Attributes:
      value: the estimate p̂ (mean of the per-world indicators / values);
        NaN when undefined.
      lo: lower end, ``max(0, mc_lo − tv)``.
      hi: upper end, ``min(1, mc_hi + tv)``.
      n: number of samples N.
      method: one of :data:`METHODS`.
      delta: total miss probability of the (simultaneous) interval.
      num_hypotheses: |T| of the union bound (1: a single estimate).
      tv: the user-supplied model-mismatch term TV(P, Q) (appendix B) added
        to both sides; 0 means "Monte-Carlo error only".
      mc_lo: lower end of the Monte-Carlo-only interval (before the TV term).
      mc_hi: upper end of the Monte-Carlo-only interval.
    """

    value: float
    lo: float
    hi: float
    n: int
    method: str
    delta: float
    num_hypotheses: int = 1
    tv: float = 0.0
    mc_lo: float = math.nan
    mc_hi: float = math.nan

    @property
    def half_width(self) -> float:
        """``(hi − lo) / 2`` (after clipping and the TV term)."""
        return 0.5 * (self.hi - self.lo)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict; NaN / inf (undefined) become ``None``."""
        return {
            "value": _json_number(self.value), "lo": _json_number(self.lo), "hi": _json_number(self.hi),
            "n": int(self.n), "method": self.method, "delta": float(self.delta),
            "num_hypotheses": int(self.num_hypotheses), "tv": float(self.tv),
            "mc_lo": _json_number(self.mc_lo), "mc_hi": _json_number(self.mc_hi),
        }


def _mc_interval(method, mean, var, k, n, delta, h):
    if method == "hoeffding":
        return hoeffding_interval(mean, n, delta, num_hypotheses=h)
    if method == "wilson":
        return wilson_interval(k, n, delta, num_hypotheses=h)
    if method == "clopper_pearson":
        return clopper_pearson_interval(k, n, delta, num_hypotheses=h)
    return bernstein_interval(mean, var, n, delta, num_hypotheses=h)


def interval(x, n=None, *, method: str = "hoeffding", delta: float = 0.05, num_hypotheses: int = 1,
             tv: float = 0.0):
    """An :class:`Estimate` from success counts or from a sample of values.

    Two call forms:

    * ``interval(k, n)``: ``k`` successes out of ``n`` Bernoulli trials. ``k``
      and ``n`` may be ints (one :class:`Estimate`) or 1-D integer arrays of
      the same length (a list of Estimates, one per entry; ``n`` may be a
      scalar shared by all).
    * ``interval(values)``: ``values: f[N]`` one sample of i.i.d. ``[0, 1]``
      variables (n taken as N). Wilson and Clopper–Pearson require the values
      to be 0/1; Hoeffding and Bernstein accept any values in [0, 1].

    Args:
      x: success count(s), or the sample (when ``n`` is None).
      n: trials (count form only).
      method: ``"hoeffding"`` | ``"wilson"`` | ``"clopper_pearson"`` | ``"bernstein"``.
      delta: total miss probability in (0, 1).
      num_hypotheses: |T| for a simultaneous interval over a finite class.
      tv: user-supplied TV(P, Q) in [0, 1]; widens both ends additively.

    Returns:
      :class:`Estimate`, or ``list[Estimate]`` for 1-D count arrays.
    """
    method = _check_method(method)
    delta_f = float(_check_delta(delta))
    h = int(_check_hypotheses(num_hypotheses))
    tv = _check_tv(tv)

    if n is None:
        vals = _as_float_array(x, "values")
        if vals.ndim != 1:
            _fail("values", "a 1-D sample of values in [0, 1]", f"shape {vals.shape}")
        vals = _check_unit(vals, "values")
        binary = bool(np.all((vals == 0) | (vals == 1)))
        if method in BINARY_METHODS and not binary:
            _fail("values", f"0/1 values for method={method!r} (use 'hoeffding' or 'bernstein')",
                  "non-binary values")
        n_i = vals.shape[0]
        mean = float(vals.mean())
        var = float(vals.var(ddof=1)) if n_i >= 2 else 0.0
        k = float(vals.sum()) if binary else None
        return _make(method, mean, var, k, n_i, delta_f, h, tv)

    k_arr, n_arr = _check_counts(x, n)
    if k_arr.ndim > 1 or n_arr.ndim > 1:
        _fail("successes", "a count or a 1-D array of counts", f"shape {k_arr.shape}")
    k_b, n_b = np.broadcast_arrays(k_arr, n_arr)
    out = []
    for kk, nn in zip(np.atleast_1d(k_b), np.atleast_1d(n_b)):
        nn_i = int(nn)
        mean = float(kk) / nn_i
        var = kk * (nn_i - kk) / (nn_i * (nn_i - 1.0)) if nn_i >= 2 else 0.0
        out.append(_make(method, mean, float(var), float(kk), nn_i, delta_f, h, tv))
    return out[0] if k_b.ndim == 0 else out


def _make(method, mean, var, k, n, delta, h, tv) -> Estimate:
    if method == "bernstein" and n < 2:
        _fail("n", "at least 2 samples for method='bernstein'", n)
    lo, hi = _mc_interval(method, mean, var, k, n, delta, h)
    lo, hi = float(lo), float(hi)
    return Estimate(value=float(mean), lo=max(0.0, lo - tv), hi=min(1.0, hi + tv), n=int(n), method=method,
                    delta=delta, num_hypotheses=h, tv=tv, mc_lo=lo, mc_hi=hi)


# -- anytime-valid confidence sequences ------------------------------------
def _cs_chunk(x, log_inv_delta, log2_delta, m, c, theta):
    """Lower/upper CS ends for x: f64[B N] on the grid m: f64[G] (no running intersection)."""
    b, n = x.shape
    t = np.arange(1, n + 1, dtype=np.float64)
    csum = np.cumsum(x, axis=1)
    mu = (0.5 + csum) / (t + 1.0)                                  # μ̂_t
    mu_prev = np.concatenate([np.full((b, 1), 0.5), mu[:, :-1]], axis=1)   # μ̂_{t-1}
    sq = np.cumsum((x - mu) ** 2, axis=1)
    var = (0.25 + sq) / (t + 1.0)                                  # σ̂²_t
    var_prev = np.concatenate([np.full((b, 1), 0.25), var[:, :-1]], axis=1)
    del mu_prev
    lam = np.sqrt(2.0 * log2_delta / (var_prev * t * np.log1p(t)))  # λ_t, predictable: [B N]
    lam_p = np.minimum(lam[..., None], c / m)                      # [B N G]
    lam_m = np.minimum(lam[..., None], c / (1.0 - m))
    dev = x[..., None] - m                                          # [B N G]
    log_kp = np.cumsum(np.log1p(lam_p * dev), axis=1)
    log_km = np.cumsum(np.log1p(-lam_m * dev), axis=1)
    log_k = np.maximum(np.log(theta) + log_kp, np.log(1.0 - theta) + log_km)
    accept = log_k < log_inv_delta                                  # [B N G]
    anyacc = accept.any(axis=2)
    g = m.shape[0]
    lo_i = np.argmax(accept, axis=2)
    hi_i = g - 1 - np.argmax(accept[..., ::-1], axis=2)
    step = 1.0 / g
    lo = np.where(anyacc, np.clip(m[lo_i] - step, 0.0, 1.0), 0.0)
    hi = np.where(anyacc, np.clip(m[hi_i] + step, 0.0, 1.0), 1.0)
    return lo, hi


def betting_cs(x, delta: float = 0.05, *, grid: int = 1000, c: float = 0.5, theta: float = 0.5,
               running_intersection: bool = True):
    """Anytime-valid confidence sequence for the mean of i.i.d. ``[0, 1]`` variables (hedged capital).

    Waudby-Smith & Ramdas (2023), Thm 3. For a candidate mean m the two
    capital processes are ``K⁺_t(m) = Π_{i≤t} (1 + λ⁺_i(m)(x_i − m))`` and
    ``K⁻_t(m) = Π_{i≤t} (1 − λ⁻_i(m)(x_i − m))`` with predictable bets
    ``λ_i = sqrt(2 log(2/δ) / (σ̂²_{i−1} i log(1 + i)))``,
    ``λ⁺_i(m) = min(λ_i, c/m)``, ``λ⁻_i(m) = min(λ_i, c/(1 − m))`` and
    ``μ̂_t = (1/2 + Σ_{i≤t} x_i)/(t + 1)``,
    ``σ̂²_t = (1/4 + Σ_{i≤t} (x_i − μ̂_i)²)/(t + 1)``; the hedged capital
    ``K^±_t = max(θ K⁺_t, (1 − θ) K⁻_t)`` is a non-negative martingale under
    m = μ, so by Ville's inequality ``C_t = {m : K^±_t(m) < 1/δ}`` covers μ at
    every t simultaneously with probability ``≥ 1 − δ``.

    The set is evaluated on ``grid`` midpoints ``(j + ½)/grid`` of (0, 1) and
    reported as the hull of the accepted points widened by one grid step on
    each side (a superset of the exact set, so still valid); ``[0, 1]`` if no
    grid point is accepted. With ``running_intersection`` the intervals are
    intersected over time (still valid, and nested).

    Args:
      x: f[N] or f[B N] observations in [0, 1], in sample order (B independent streams).
      delta: total miss probability over all t (per stream).
      grid: number of candidate means.
      c: bet truncation in (0, 1) (WSR use 1/2 or 3/4).
      theta: hedging weight in (0, 1).
      running_intersection: intersect the intervals over t.

    Returns:
      ``(lo, hi)`` f64 arrays shaped like ``x``: the interval after 1..N samples.
    """
    arr = _check_unit(x, "x")
    if arr.ndim not in (1, 2):
        _fail("x", "a 1-D stream or a 2-D [B, N] batch of streams in [0, 1]", f"shape {arr.shape}")
    d = float(_check_delta(delta))
    g = int(_check_n(grid, "grid", minimum=2))
    for name, v in (("c", c), ("theta", theta)):
        if not (isinstance(v, (int, float)) and 0 < v < 1):
            _fail(name, "a number in (0, 1)", v)
    x2 = np.atleast_2d(arr)
    m = (np.arange(g, dtype=np.float64) + 0.5) / g
    rows = max(1, int(4e6 // max(1, x2.shape[1] * g)))
    los, his = [], []
    for i in range(0, x2.shape[0], rows):
        lo, hi = _cs_chunk(x2[i:i + rows], math.log(1.0 / d), math.log(2.0 / d), m, float(c), float(theta))
        los.append(lo)
        his.append(hi)
    lo, hi = np.concatenate(los), np.concatenate(his)
    if running_intersection:
        lo, hi = np.maximum.accumulate(lo, axis=1), np.minimum.accumulate(hi, axis=1)
        hi = np.maximum(hi, lo)
    return (lo[0], hi[0]) if arr.ndim == 1 else (lo, hi)


def stopping_time(lo, hi, eps):
    """The rule "stop at the first N with ``hi − lo ≤ eps``" applied to a confidence sequence.

    Args:
      lo, hi: f[N] or f[B N] from :func:`betting_cs`.
      eps: target full width (> 0).

    Returns:
      ``(n_stop, lo_stop, hi_stop)``: i64[B] (or int) the 1-based stopping N,
      0 when the width never reached ``eps`` within the stream (then the
      interval is the last one), and the interval at the stop.
    """
    e = float(_check_eps(eps))
    lo2, hi2 = np.atleast_2d(np.asarray(lo, np.float64)), np.atleast_2d(np.asarray(hi, np.float64))
    if lo2.shape != hi2.shape:
        _fail("hi", f"the shape of lo {lo2.shape}", hi2.shape)
    ok = (hi2 - lo2) <= e
    hit = ok.any(axis=1)
    idx = np.where(hit, np.argmax(ok, axis=1), lo2.shape[1] - 1)
    r = np.arange(lo2.shape[0])
    n_stop = np.where(hit, idx + 1, 0).astype(np.int64)
    out = n_stop, lo2[r, idx], hi2[r, idx]
    if np.ndim(lo) == 1:
        return int(out[0][0]), float(out[1][0]), float(out[2][0])
    return out


# -- between-task intervals ---------------------------------------------------
def cluster_ids(labels) -> tuple[np.ndarray, int]:
    """``(i64[T] cluster index per task, number of clusters)`` from per-task cluster labels."""
    _, inv = np.unique(np.asarray([str(v) for v in labels]), return_inverse=True)
    return inv.astype(np.int64), int(inv.max()) + 1 if len(inv) else 0


#: Below this many clusters a bootstrap interval carries a note (it tends to under-cover).
FEW_CLUSTERS = 10


def cluster_bootstrap(values=None, clusters=None, *, statistic=None, num_tasks: int | None = None,
                      delta: float = 0.05, num_resamples: int = 2000, seed: int = 0) -> dict:
    """Percentile bootstrap interval over tasks, resampling clusters with replacement.

    Each resample draws C clusters with replacement out of the C clusters
    (counts ``~ Multinomial(C, 1/C)``); a task's weight is its cluster's
    count. The default statistic is the weighted mean of the finite per-task
    values (NaN values — undefined tasks — are left out, as in the point
    estimate). A custom ``statistic(w)`` maps weights ``f64[B T]`` to
    ``f[B]`` (vectorised over resamples) and must give the point estimate at
    ``w = 1``. With every task its own cluster this is the ordinary
    (i.i.d.) bootstrap over tasks.

    Args:
      values: f[T] or f[T ...] per-task values (default statistic), or None with ``statistic``.
      clusters: length-T cluster labels (None: each task its own cluster).
      statistic: optional callable ``w f64[B T] -> f[B ...]``.
      num_tasks: T when ``values`` is None.
      delta: two-sided miss probability.
      num_resamples: B.
      seed: numpy seed.

    Returns:
      JSON-ready dict ``{"value", "lo", "hi", "covers": "tasks", "method",
      "num_clusters", "num_tasks", "num_resamples", "delta"}`` (lists for
      array statistics; None where undefined).
    """
    d = float(_check_delta(delta))
    b = int(_check_n(num_resamples, "num_resamples", minimum=10))
    if values is not None:
        v = np.asarray(values, np.float64)
        t = v.shape[0] if v.ndim else 0
    else:
        if statistic is None:
            _fail("values", "per-task values or a statistic", None)
        t = int(_check_n(num_tasks, "num_tasks"))
    if t < 1:
        _fail("values", "at least one task", t)
    if clusters is None:
        cid, nc = np.arange(t), t
    else:
        if len(clusters) != t:
            _fail("clusters", f"one label per task ({t})", len(clusters))
        cid, nc = cluster_ids(clusters)
    if statistic is None:
        flat = v.reshape(t, -1)
        ok = np.isfinite(flat)
        x0 = np.where(ok, flat, 0.0)

        def statistic(w):
            num = w @ x0
            den = w @ ok.astype(np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                out = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
            return out.reshape((w.shape[0],) + v.shape[1:])
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(nc, np.full(nc, 1.0 / nc), size=b).astype(np.float64)   # [B C]
    w = counts[:, cid]                                                               # [B T]
    point = np.asarray(statistic(np.ones((1, t))), np.float64)[0]
    reps = np.asarray(statistic(w), np.float64)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo = np.nanquantile(reps, d / 2.0, axis=0)
            hi = np.nanquantile(reps, 1.0 - d / 2.0, axis=0)
    lo = np.where(np.isfinite(point), lo, np.nan)
    hi = np.where(np.isfinite(point), hi, np.nan)

    def js(a):
        a = np.asarray(a)
        return _json_number(a) if a.ndim == 0 else [js(x) for x in a]

    out = {"value": js(point), "lo": js(lo), "hi": js(hi), "covers": "tasks",
           "method": "cluster_bootstrap_percentile" if clusters is not None else "bootstrap_percentile",
           "num_clusters": int(nc), "num_tasks": int(t), "num_resamples": b, "delta": d}
    if nc < FEW_CLUSTERS:
        out["note"] = (f"only {nc} clusters: a percentile bootstrap with fewer than {FEW_CLUSTERS} clusters "
                       "tends to under-cover")
    return out


def family(name: str, size: int, *, delta: float, method: str = "bonferroni") -> dict:
    """The record of a family of intervals reported together.

    ``method="bonferroni"``: each member uses ``delta / size`` (the union
    bound, ``num_hypotheses = size``), so all members hold simultaneously with
    probability ``≥ 1 − delta``; ``"none"``: each member holds with ``1 − delta``
    on its own (no statement about all at once).
    """
    if method not in ("bonferroni", "none"):
        _fail("family", "'bonferroni' or 'none'", repr(method))
    size = int(_check_n(size, "size"))
    return {"family": name, "size": size, "method": method, "delta": float(_check_delta(delta)),
            "covers": "family_wise" if method == "bonferroni" else "each_member",
            "per_member_delta": float(delta) / size if method == "bonferroni" else float(delta)}


__all__ = [
    "betting_cs", "stopping_time", "cluster_bootstrap", "cluster_ids", "family",
    "METHODS", "Estimate", "interval", "hoeffding_eps", "hoeffding_n", "hoeffding_interval",
    "wilson_interval", "clopper_pearson_interval", "bernstein_eps", "bernstein_interval",
]
