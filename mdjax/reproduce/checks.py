"""The checks of ``summary.json``: each names what it tests, the numbers, and whether it holds
(reported, never raised). Method keys are source names (``room_prior``, ``gt_oracle``, ...)."""

from __future__ import annotations

from mdjax.reproduce.config import PLAN_SOURCE


def checks(gen: dict, plan: dict, paired: dict) -> list[dict]:
    """The benchmark's sanity checks: the GT oracle is the ceiling, no generation the floor, the
    uniform baseline far below the room prior, planning with all N room-prior worlds better than the
    uniform and one-sample priors."""
    out = []

    def add(name, ok, detail):
        out.append({"check": name, "holds": None if ok is None else bool(ok), "detail": detail})

    o = gen.get("gt_oracle")
    if o:
        ok = (abs(o["mOPR@1m"] - 1) < 1e-9 and abs(o["bOPR@1m"] - 1) < 1e-9 and o["chamfer"] is not None
              and abs(o["chamfer"]) < 1e-6 and o["energy"] is not None and abs(o["energy"]) < 1e-6)
        add("GT oracle scores the ceiling (OPR 1, Chamfer 0, energy 0)", ok,
            {k: o[k] for k in ("mOPR@1m", "bOPR@1m", "chamfer", "energy")})
    g = gen.get("no_generation")
    if g:
        add("no generation scores 0", g["p_det"] == 0 and g["bOPR@1m"] == 0 and g["mOPR@1m"] == 0,
            {k: g[k] for k in ("p_det", "mOPR@1m", "bOPR@1m")})
    u, rp = gen.get("uniform"), gen.get("room_prior")
    if u and rp:
        # "far below": at most half of the room-prior sampler's bOPR@1m at K = N
        add("uniform random stays far below the room-prior sampler on bOPR@1m (uniform <= 0.5 x room_prior at K = N)",
            u["bOPR@1m"] <= 0.5 * rp["bOPR@1m"],
            {"uniform_bOPR@1m": u["bOPR@1m"], "room_prior_bOPR@1m": rp["bOPR@1m"],
             "uniform_bOPR@1m_K1": u["bOPR@1m_K1"], "room_prior_bOPR@1m_K1": rp["bOPR@1m_K1"]})
    a = plan.get(PLAN_SOURCE)
    if a:
        for b in ("uniform", "one_sample"):
            if b not in plan:
                continue
            bt = paired.get(f"{PLAN_SOURCE}_vs_{b}", {})
            ok = (a["p_tgt"] is not None and plan[b]["p_tgt"] is not None
                  and a["p_coll"] is not None and plan[b]["p_coll"] is not None
                  and a["p_tgt"] > plan[b]["p_tgt"] and a["p_coll"] < plan[b]["p_coll"])
            add(f"planning with all N worlds beats {b} on p_tgt and p_coll", ok,
                {PLAN_SOURCE: {k: a[k] for k in ("p_tgt", "p_coll")},
                 b: {k: plan[b][k] for k in ("p_tgt", "p_coll")}, "bootstrap_95": bt})
    return out
