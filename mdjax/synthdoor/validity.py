"""Metric validity on SynthDoor: do the metrics get worse as the prior gets worse, and does the Lemma hold?

Because the generator is known, the true distribution of every scored event
given what the doorway shows can be estimated, and a sampler's distance to it
measured. This module sweeps ``misspecified(λ)`` (:mod:`.misspecified`) over
λ ∈ :data:`.misspecified.LAMBDAS` and reports, per λ, box-level versions of
the generative metrics with intervals over tasks, the event-level total-
variation distance to the generator, and the Lemma check.

**Worlds as boxes.** Events are computed on object boxes, not point clouds:
a world is the *observed* instances (connected components of the context's
visible cloud, :func:`.continuation.visible_instances`; the same for every
method and for the reference) plus the *hypothesised* instances in the
hidden part (a sampler's layout, or a generator draw). Per task (query class
o, GT box A_t):

* ``det``: some instance of class o exists (p_det);
* ``hit@τ``: some instance of class o has AABB gap ≤ τ to A_t (the per-sample
  event of mOPR/bOPR, τ = 1.0 m by default);
* the hidden presence vector (which of the ten classes have a hidden
  instance), for a TV that does not depend on one event.

**How the generator is conditioned on the visible part.** The reference
distribution is the generator's own law given (a) the context's room type
and shell (extent, door, camera) and (b) the observation's discrete summary:
the set of classes that have an instance partly in the crop. Draws are
rejection samples: :func:`.layout.sample_layout` on the context's shell and
room type with the generator's prior, accepted when the classes with an
instance partly in the crop (:func:`.generator.visibility_split` on the
context's camera and crop) are exactly the observed ones; an accepted draw
contributes its instances that are *not* in the crop (the observed part is
the context's). This conditions on more than a robot sees (the true room
type and extent), so a sampler that must infer them shows a gap even when its
prior is right; that gap is part of what the TV term measures.

**The Lemma check.** For an event E with true probability p (reference, M
draws) and a sampler's estimate p̂ from N worlds, the paper's Lemma says
``|p̂ − p| ≤ ε_N + TV`` with probability ≥ 1 − δ, ε_N = sqrt(log(2/δ) / (2N))
(Hoeffding). TV is estimated per task and event as ``|p_s − p|`` with p_s
from an independent batch of B sampler draws (a lower bound on the world-
level TV, and the term the Lemma needs for that event); the reference and
p_s carry their own Monte-Carlo error, ε_M and ε_B, added to the bound.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mdjax import bounds, validate
from mdjax.synthdoor import layout as L
from mdjax.synthdoor.misspecified import LAMBDAS, check_lambda, misspecified_sample
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB

TAUS = (0.5, 1.0)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Sizes of the study (defaults sized for 2 CPU cores and ~10 contexts).

    Attributes:
      num_worlds: N, worlds per task for the estimate p̂ (the sampler's batch).
      tv_draws: B, independent sampler draws per task for p_s (the TV estimate).
      reference_draws: M, accepted generator draws per context for p.
      max_attempts: generator draws tried per context for the M accepted ones.
      lambdas: the λ grid.
      delta: δ of the Hoeffding terms.
      tau: the hit tolerance of the Lemma check (m).
      seed: study seed.
      bootstrap: bootstrap resamples over tasks for the metric intervals.
      continuation: also score the ``continuation`` sampler (a row keyed ``continuation``).
    """

    num_worlds: int = 32
    tv_draws: int = 64
    reference_draws: int = 128
    max_attempts: int = 20_000
    lambdas: tuple = LAMBDAS
    delta: float = 0.05
    tau: float = 1.0
    seed: int = 0
    bootstrap: int = 1000
    continuation: bool = False

    def __post_init__(self):
        for f in ("num_worlds", "tv_draws", "reference_draws", "max_attempts", "bootstrap"):
            validate.as_ints([getattr(self, f)], field=f, minimum=1)
        for lam in self.lambdas:
            check_lambda(lam)
        validate.as_delta(self.delta)
        validate.as_positive(self.tau, field="tau")


def hoeffding_eps(n: int, delta: float) -> float:
    """ε with ``P(|p̂ − p| ≥ ε) ≤ δ`` for n i.i.d. Bernoulli draws (:func:`mdjax.bounds.hoeffding_eps`)."""
    return float(bounds.hoeffding_eps(n, delta))


def box_gap(a, b) -> np.ndarray:
    """Smallest AABB-to-AABB Euclidean gap (0 when they overlap); broadcasts over leading axes."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.maximum(0.0, np.maximum(a[..., :3] - b[..., 3:], b[..., :3] - a[..., 3:]))
    return np.linalg.norm(d, axis=-1)


def _shell(rec) -> L.Shell:
    s = rec["shell"]
    return L.Shell(s["width"], s["depth"], s["height"], s["thickness"], tuple(s["door"]),
                   None if s.get("notch") is None else tuple(s["notch"]))


def observed_boxes(rec) -> list[tuple[int, np.ndarray]]:
    """``[(label, AABB)]`` of the observed instances (the visible cloud's components)."""
    from mdjax.synthdoor.continuation import visible_instances

    return visible_instances(rec["visible_points"])


def reference_draws(rec, num: int, rng: np.random.Generator, *, max_attempts: int = 20_000) -> dict:
    """Accepted generator draws for a context (module docstring, "How the generator is conditioned").

    Returns:
      ``{"hidden": list (per accepted draw) of [(label, AABB)] hidden instances, "attempts": n,
      "accepted": k, "observed_classes": sorted labels}``.
    """
    from mdjax.synthdoor.generator import visibility_split
    from mdjax.synthdoor.prior import prior_matrix

    shell = _shell(rec)
    K = np.asarray(rec["camera"]["K"], np.float64)
    pose = np.asarray(rec["camera"]["cam_to_world"], np.float64)
    crop = np.asarray(rec["crop"])
    names = set(DEFAULT_CLASSES)
    want = sorted({int(i["label"]) for i in rec["instances"]
                   if i["name"] in names and i["split"] == "partially_in_crop"})
    pi = prior_matrix()
    out, attempts = [], 0
    while len(out) < num and attempts < max_attempts:
        attempts += 1
        inst = L.sample_layout(shell, rec["room"], rng, prior=pi)
        vis = [visibility_split(i.box, K, pose, crop) == "partially_in_crop" for i in inst]
        seen = sorted({int(i.label) for i, v in zip(inst, vis) if v and i.name in names})
        if seen != want:
            continue
        out.append([(int(i.label), i.box) for i, v in zip(inst, vis) if not v])
    return {"hidden": out, "attempts": attempts, "accepted": len(out), "observed_classes": want}


def sampler_draws(rec, target: str, num: int, rng: np.random.Generator, *, lam: float,
                  conditioned: bool) -> list[list[tuple[int, np.ndarray]]]:
    """``num`` hypothesised hidden layouts of ``misspecified(λ)`` as ``[(label, AABB)]`` in world coordinates."""
    from mdjax.synthdoor.prior import room_posterior
    from mdjax.synthdoor.sampler import seen_classes

    from mdjax.synthdoor.misspecified import mixture_table

    table = None if lam == 0.0 else mixture_table(lam)
    post = room_posterior(seen_classes(rec["visible_points"]), prior=table)
    out = []
    for _ in range(num):
        _, inst, shift, _ = misspecified_sample(rec, target, rng, lam=lam, conditioned=conditioned, posterior=post)
        out.append([(int(i.label), i.box + np.array([shift, 0, 0, shift, 0, 0])) for i in inst])
    return out


def continuation_draws(rec, target: str, num: int, rng: np.random.Generator, *,
                       conditioned: bool) -> list[list[tuple[int, np.ndarray]]]:
    """``num`` layouts of the ``continuation`` sampler as ``[(label, AABB)]`` (continued + prior instances).

    ``conditioned=False`` runs it with no target (nothing forced into the hidden part)."""
    from mdjax.synthdoor.continuation import continuation_sample, visible_instances
    from mdjax.synthdoor.prior import room_posterior
    from mdjax.synthdoor.sampler import seen_classes

    post = room_posterior(seen_classes(rec["visible_points"]))
    seen = visible_instances(rec["visible_points"])
    out = []
    for _ in range(num):
        _, inst = continuation_sample(rec, target if conditioned else None, rng, posterior=post, seen=seen)
        out.append([(int(i.label), i.box) for i in inst])
    return out


def task_events(observed, hidden_draws, label: int, gt_box, taus=TAUS) -> dict:
    """Per-draw events of one task: ``det`` bool[D], ``hit@τ`` bool[D], ``presence`` bool[D 10], and the
    target centre of the instance nearest A_t (f64[D 3], NaN when undetected)."""
    obs = [b for lab, b in observed if lab == label]
    d_obs = float(box_gap(np.array(obs), gt_box).min()) if obs else np.inf
    det, dist, pres, centre = [], [], [], []
    for draw in hidden_draws:
        tb = [b for lab, b in draw if lab == label] + obs
        if tb:
            g = box_gap(np.array(tb), gt_box)
            k = int(np.argmin(g))
            dist.append(min(float(g[k]), d_obs))
            centre.append(0.5 * (tb[k][:3] + tb[k][3:]))
        else:
            dist.append(np.inf)
            centre.append(np.full(3, np.nan))
        det.append(bool(tb))
        pres.append([any(lab == c for lab, _ in draw) for c in DEFAULT_VOCAB.object_labels])
    dist = np.array(dist)
    out = {"det": np.array(det, bool), "presence": np.array(pres, bool).reshape(-1, 10),
           "centre": np.array(centre).reshape(-1, 3), "dist": dist}
    for t in taus:
        out[f"hit@{t:g}"] = dist <= t
    return out


def presence_tv(a, b) -> float:
    """Plug-in TV between the empirical distributions of two bool[D 10] presence samples."""
    ka = {tuple(r) for r in a} | {tuple(r) for r in b}
    ca = {k: 0 for k in ka}
    cb = dict(ca)
    for r in a:
        ca[tuple(r)] += 1
    for r in b:
        cb[tuple(r)] += 1
    return 0.5 * float(sum(abs(ca[k] / len(a) - cb[k] / len(b)) for k in ka))


def energy(centres, gt_centre) -> float:
    """Placement energy (V-statistic) over detected samples; NaN when none (SPEC §4)."""
    c = np.asarray(centres, np.float64)
    c = c[np.isfinite(c).all(1)]
    if len(c) == 0:
        return float("nan")
    e1 = np.linalg.norm(c - gt_centre, axis=1).mean()
    e2 = np.linalg.norm(c[:, None] - c[None], axis=-1).sum() / (2 * len(c) ** 2)
    return float(e1 - e2)


def _boot(x, reps: int, rng) -> list:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return [None, None]
    idx = rng.integers(0, len(x), size=(reps, len(x)))
    m = x[idx].mean(1)
    return [float(np.quantile(m, 0.025)), float(np.quantile(m, 0.975))]


def lambda_study(tasks, contexts, config: StudyConfig = StudyConfig(), *, progress: bool = False) -> dict:
    """The λ sweep (module docstring).

    Args:
      tasks: SynthDoor tasks (:func:`mdjax.synthdoor.sampler.load_benchmark`).
      contexts: context id → record with ``visible_points``.
      config: :class:`StudyConfig`.

    Returns:
      JSON-ready ``{"config", "reference": per context acceptance, "per_lambda": {λ: metrics with
      intervals over tasks, TV, Lemma coverage}, "per_task": rows, "valid": metric → verdict}``.
    """
    cfg = config
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 7]))
    by_ctx: dict = {}
    for t in tasks:
        by_ctx.setdefault(t.context, []).append(t)
    ref = {}
    it = list(by_ctx)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="reference draws", unit="ctx")
    for c in it:
        ref[c] = reference_draws(contexts[c], cfg.reference_draws, rng, max_attempts=cfg.max_attempts)
    def draws(rec, t, n, lam, conditioned):
        if lam == "continuation":
            return continuation_draws(rec, t.object, n, rng, conditioned=conditioned)
        return sampler_draws(rec, t.object, n, rng, lam=lam, conditioned=conditioned)

    eps_n = hoeffding_eps(cfg.num_worlds, cfg.delta)
    eps_b = hoeffding_eps(cfg.tv_draws, cfg.delta)
    hit = f"hit@{cfg.tau:g}"
    rows = []
    for lam in tuple(cfg.lambdas) + (("continuation",) if cfg.continuation else ()):
        lam = lam if lam == "continuation" else check_lambda(lam)
        for c, ts in by_ctx.items():
            rec, r = contexts[c], ref[c]
            if r["accepted"] == 0:
                continue
            obs = observed_boxes(rec)
            eps_m = hoeffding_eps(r["accepted"], cfg.delta)
            for t in ts:
                gt = np.asarray(t.gt_boxes[0], np.float64)
                ev_ref = task_events(obs, r["hidden"], t.label, gt)
                # unconditioned draws for det (a target-conditioned sampler always detects)
                unc = draws(rec, t, cfg.num_worlds + cfg.tv_draws, lam, False)
                con = draws(rec, t, cfg.num_worlds + cfg.tv_draws, lam, True)
                ev_u, ev_c = task_events(obs, unc, t.label, gt), task_events(obs, con, t.label, gt)
                n = cfg.num_worlds
                row = {"lam": lam, "task_id": t.task_id, "context": c, "room": t.room, "object": t.object,
                       "reference_accepted": r["accepted"]}
                for name, ev, key in (("det", ev_u, "det"), ("hit", ev_u, hit), ("hit_conditioned", ev_c, hit)):
                    p_true = float(ev_ref[key].mean())
                    p_hat = float(ev[key][:n].mean())
                    p_s = float(ev[key][n:].mean())
                    tv = abs(p_s - p_true)
                    row[name] = {"p_true": p_true, "p_hat": p_hat, "p_s": p_s, "tv_event": tv,
                                 "gap": abs(p_hat - p_true), "bound": eps_n + tv + eps_m + eps_b,
                                 "within": bool(abs(p_hat - p_true) <= eps_n + tv + eps_m + eps_b)}
                row["presence_tv"] = presence_tv(ev_ref["presence"], ev_u["presence"][n:])
                dc = ev_c["dist"][:n]
                row["p_det"] = float(ev_u["det"][:n].mean())
                row["mOPR"] = float((dc <= cfg.tau).mean())
                row["bOPR"] = float((dc <= cfg.tau).any())
                row["energy"] = energy(ev_c["centre"][:n], 0.5 * (gt[:3] + gt[3:]))
                rows.append(row)
    brng = np.random.default_rng(cfg.seed + 1)
    per_lambda = {}
    for lam in tuple(cfg.lambdas) + (("continuation",) if cfg.continuation else ()):
        rs = [r for r in rows if r["lam"] == (lam if lam == "continuation" else float(lam))]
        if not rs:
            continue
        m = {}
        for k in ("p_det", "mOPR", "bOPR", "energy", "presence_tv"):
            v = np.array([r[k] for r in rs], np.float64)
            m[k] = {"mean": float(np.nanmean(v)) if np.isfinite(v).any() else None, "ci95": _boot(v, cfg.bootstrap, brng),
                    "n": int(np.isfinite(v).sum())}
        for ev in ("det", "hit", "hit_conditioned"):
            m[f"tv_{ev}"] = {"mean": float(np.mean([r[ev]["tv_event"] for r in rs])),
                             "ci95": _boot([r[ev]["tv_event"] for r in rs], cfg.bootstrap, brng)}
            m[f"gap_{ev}"] = {"mean": float(np.mean([r[ev]["gap"] for r in rs])),
                              "ci95": _boot([r[ev]["gap"] for r in rs], cfg.bootstrap, brng)}
            m[f"lemma_{ev}"] = {"within": int(sum(r[ev]["within"] for r in rs)), "tasks": len(rs)}
        per_lambda[lam if lam == "continuation" else f"{float(lam):g}"] = m
    # a metric is valid when it gets worse from λ = 0 to λ = 1 beyond the intervals (worse: p_det, OPR
    # down; energy up), and is monotone in the means over the grid
    better_high = {"mOPR": True, "bOPR": True, "energy": False, "p_det_error": False}
    for x in per_lambda:
        per_lambda[x]["p_det_error"] = per_lambda[x]["gap_det"]
    valid = {}
    keys = [f"{float(x):g}" for x in cfg.lambdas if f"{float(x):g}" in per_lambda]
    for k, high_good in better_high.items():
        if len(keys) < 2:
            break
        means = [per_lambda[x][k]["mean"] for x in keys]
        lo, hi = per_lambda[keys[0]][k]["ci95"], per_lambda[keys[-1]][k]["ci95"]
        if None in means or None in lo or None in hi:
            valid[k] = {"valid": None, "why": "undefined at some λ"}
            continue
        sgn = -1 if high_good else 1  # worse = decreasing for higher-is-better metrics
        diffs = np.diff(means) * sgn
        sep = (hi[1] < lo[0]) if high_good else (hi[0] > lo[1])
        valid[k] = {"valid": bool(sep), "monotone_means": bool((diffs >= 0).all()), "means": means,
                    "rule": "worse at λ=1 than at λ=0 with disjoint 95 % task-bootstrap intervals"}
    # p_det itself has no "worse" direction (a wrong prior can raise or lower it): its error
    # |p̂ − p| against the generator is what is judged (p_det_error)
    return {"config": dataclasses.asdict(cfg), "eps": {"N": eps_n, "B": eps_b},
            "reference": {c: {k: v for k, v in r.items() if k != "hidden"} for c, r in ref.items()},
            "per_lambda": per_lambda, "valid": valid, "per_task": rows}


def write_study(result: dict, out_dir) -> dict:
    """Writes ``lambda_study.json``, ``lambda_study.md`` (table) and ``lambda_lemma.png`` (figure) atomically."""
    from pathlib import Path

    from mdjax.io import atomic_path, atomic_write_text, write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "lambda_study.json", result)
    pl = result["per_lambda"]
    lines = ["| λ | p_det | mOPR@τ | bOPR@τ | energy (m) | presence TV | TV det | gap det | Lemma det | TV hit | "
             "gap hit | Lemma hit |", "|" + "---|" * 12]

    def f(m):
        if m["mean"] is None:
            return "undef."
        ci = m.get("ci95") or [None, None]
        return f"{m['mean']:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci[0] is not None else "")

    for lam, m in pl.items():
        lines.append(f"| {lam} | {f(m['p_det'])} | {f(m['mOPR'])} | {f(m['bOPR'])} | {f(m['energy'])} | "
                     f"{f(m['presence_tv'])} | {f(m['tv_det'])} | {f(m['gap_det'])} | "
                     f"{m['lemma_det']['within']}/{m['lemma_det']['tasks']} | {f(m['tv_hit'])} | {f(m['gap_hit'])} | "
                     f"{m['lemma_hit']['within']}/{m['lemma_hit']['tasks']} |")
    lines.append("")
    lines.append("Valid (worse at λ = 1 than at λ = 0, disjoint 95 % task-bootstrap intervals): " + ", ".join(
        f"{k}: {v['valid']}" for k, v in result["valid"].items()))
    atomic_write_text(out / "lambda_study.md", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    num = [x for x in pl if x != "continuation"]
    lams = [float(x) for x in num]
    eps = result["eps"]["N"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, ev, title in ((axes[0], "det", "p_det (unconditioned)"), (axes[1], "hit", "hit@τ (unconditioned)")):
        gap = [pl[x][f"gap_{ev}"]["mean"] for x in num]
        tv = [pl[x][f"tv_{ev}"]["mean"] for x in num]
        ax.plot(lams, gap, "o-", label="|p̂ − p| (mean over tasks)")
        ax.plot(lams, tv, "s--", label="TV (event)")
        ax.plot(lams, [eps + v for v in tv], "k:", label="ε_N + TV")
        ax.set_xlabel("λ")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / "lambda_lemma.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return {"json": str(out / "lambda_study.json"), "table": str(out / "lambda_study.md"),
            "figure": str(out / "lambda_lemma.png")}
