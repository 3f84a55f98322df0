"""Calibrates ``mdjax.synthdoor.prior.PRESENCE_CORRECTION`` for ``synthdoor-3`` (run once, then frozen).

For each room type, generates contexts on calibration seeds (never the benchmark's seed 0) and
measures GT-present queries per context after placement and the > 50 %-inside-the-crop rule;
the correction is MatterDoor's rate over the measured rate under the current table.
Prints one JSON line: per room the target, the measured rate and the new correction.

    .venv/bin/python experiments/synthdoor3_calibrate.py --contexts 60
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mdjax.synthdoor import generator as G
from mdjax.synthdoor import prior as P
from mdjax.tasks import ROOMS


def measure(room: str, n: int, seed: int, cfg) -> dict:
    gtq, tasks, dropped = [], [], []
    for i in range(n):
        c = G.generate_context(i, seed=seed, room=room, config=cfg)
        ts = G.context_tasks(c)
        qs = G.context_queries(c, ts)
        gtq.append(sum(q["gt_present"] for q in qs))
        tasks.append(len(ts))
        dropped.append(sum(q["visible_instances"] for q in qs))
    return {"gt_queries": float(np.mean(gtq)), "tasks": float(np.mean(tasks)), "dropped": float(np.mean(dropped))}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--contexts", type=int, default=60, help="contexts per room type")
    ap.add_argument("--seed", type=int, default=910_000, help="calibration seed (not a benchmark seed)")
    ap.add_argument("--width", type=int, default=96)
    a = ap.parse_args()
    cfg = G.GeneratorConfig(width=a.width, height=int(a.width * 0.8))
    out = {}
    for r in ROOMS:
        m = measure(r, a.contexts, a.seed + ROOMS.index(r), cfg)
        n_ctx, n_q, n_inst = P.MATTERDOOR_ROOMS[r]
        target = n_q / n_ctx
        m.update(target=target, target_instances=n_inst / n_ctx, correction_now=P.PRESENCE_CORRECTION[r],
                 correction_new=round(P.PRESENCE_CORRECTION[r] * target / max(m["gt_queries"], 1e-9), 3))
        out[r] = m
    print(json.dumps(out))


if __name__ == "__main__":
    main()
