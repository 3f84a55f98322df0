"""The metric-validity λ sweep on a SynthDoor benchmark (mdjax.synthdoor.validity).

    .venv/bin/python experiments/lambda_study.py --bench OUT/bench --out OUT/lambda \
        --num-worlds 16 --tv-draws 32 --reference-draws 64

Generates the benchmark first when ``--bench`` holds none (``--contexts``, ``--seed``).
Writes ``lambda_study.json``, ``lambda_study.md`` and ``lambda_lemma.png`` under ``--out``.

``mdjax reproduce`` runs the λ sweep's *metrics* itself (sources ``misspecified_025`` ... ``misspecified_100``;
``tables/lambda_sweep``, ``figures/lambda_sweep.png`` and the λ check of ``summary.json``). The TV estimates
and the Lemma check stay here: they need generator reference draws by rejection sampling (M accepted per
context) and B extra sampler draws per task and λ, conditioned and not; on 10 contexts at
``--num-worlds 16 --tv-draws 32 --reference-draws 64`` this took 20 min on the shared 2 cores, twice the
whole quick reproduce budget.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mdjax.synthdoor import generator as G
from mdjax.synthdoor import validity as VA
from mdjax.synthdoor.sampler import load_benchmark


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--contexts", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-worlds", type=int, default=16)
    ap.add_argument("--tv-draws", type=int, default=32)
    ap.add_argument("--reference-draws", type=int, default=64)
    ap.add_argument("--continuation", action="store_true", help="also score the continuation sampler")
    ap.add_argument("--lambdas", default="0,0.25,0.5,0.75,1")
    ap.add_argument("--max-tasks", type=int, default=0, help="first tasks only (0: all)")
    a = ap.parse_args()
    bench = Path(a.bench)
    if not (bench / "tasks.jsonl").is_file():
        G.write_benchmark(bench, contexts=a.contexts, seed=a.seed, progress=False)
    tasks, ctx = load_benchmark(bench)
    if a.max_tasks:
        tasks = tasks[: a.max_tasks]
    cfg = VA.StudyConfig(num_worlds=a.num_worlds, tv_draws=a.tv_draws, reference_draws=a.reference_draws,
                         continuation=a.continuation, lambdas=tuple(float(x) for x in a.lambdas.split(",")))
    t0 = time.perf_counter()
    res = VA.lambda_study(tasks, ctx, cfg)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    res["tasks"] = len(tasks)
    files = VA.write_study(res, a.out)
    print(json.dumps({"files": files, "seconds": res["seconds"], "tasks": len(tasks), "valid": res["valid"]}))


if __name__ == "__main__":
    main()
