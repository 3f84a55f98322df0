"""Every speed figure of the README in one run, back to back: the issue-11 keys with their targets.

Runs each benchmark of ``experiments/`` as its own process with ``--json`` (its figures, side by side
with its reference in that process), in this order, then writes ``OUT/bench_all.json`` and prints one
markdown table of the keys against their targets (fixed here before any run, from issue 11):

1. ``bench_metrics.py --chamfer-samples 0``: ``speedup_vs_numpy``, ``speedup_vs_numpy_from_d``;
2. ``chamfer_timing.py --samples 4 --m 20000 --p 20000``: ``chamfer_ratio_vs_ckdtree`` (``exact``, ``grid``);
3. ``bench_planner.py --no-scaling``: ``task_seconds``, ``speedup_per_check_vs_fcl``;
4. ``bench_eval_gen.py --subprocess``: ``eval_gen_subprocess_seconds`` (a fresh ``mdjax eval gen``);
5. ``bench_perception.py --threads 1`` (``OMP_NUM_THREADS=1``): ``lift_ms_per_sample``;
6. with ``--quick``: ``mdjax reproduce --quick --out OUT/quick-cold --no-progress`` on empty caches (a new
   ``MDJAX_COMPILE_CACHE`` and ``NUMBA_CACHE_DIR`` under OUT), then ``--out OUT/quick-warm`` on those
   caches: ``reproduce_seconds`` cold and warm (wall seconds of the command);
7. with ``--full``: ``mdjax reproduce --out OUT/full --no-progress`` on the user's caches (~45 min here).

Each step's wall time, exit status and the load average before it are recorded: the machine is shared,
so compare ratios within one run, not absolute seconds across runs. A failed step is reported and the
others still run (exit status 1 at the end).

    python experiments/bench_all.py --out runs/bench [--quick] [--full] [--only metrics,planner]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "experiments"

#: ``key: (target, direction)``; ``>=``: at least, ``<=``: at most (issue 11's table).
TARGETS = {
    "speedup_vs_numpy": (3.0, ">="),
    "speedup_vs_numpy_from_d": (50.0, ">="),
    "chamfer_ratio_vs_ckdtree.exact": (1.0, ">="),
    "chamfer_ratio_vs_ckdtree.grid": (None, None),
    "task_seconds": (0.3, "<="),
    "speedup_per_check_vs_fcl": (1000.0, ">="),
    "eval_gen_subprocess_seconds": (30.0, "<="),
    "lift_ms_per_sample": (25.0, "<="),
    "reproduce_seconds.quick_cold": (120.0, "<="),
    "reproduce_seconds.quick_warm": (120.0, "<="),
    "reproduce_seconds.full": (900.0, "<="),
}


def _steps(out: Path, args) -> list[tuple[str, list[str], dict, dict]]:
    """``(name, argv, extra env, {key: path in its JSON})`` per step, in run order."""
    py = sys.executable
    mdjax = [str(Path(py).with_name("mdjax"))]   # the console script beside this interpreter
    steps = [
        ("metrics", [py, str(EXP / "bench_metrics.py"), "--chamfer-samples", "0", "--json", str(out / "metrics.json")],
         {}, {"speedup_vs_numpy": "speedup_vs_numpy", "speedup_vs_numpy_from_d": "speedup_vs_numpy_from_d"}),
        ("chamfer", [py, str(EXP / "chamfer_timing.py"), "--samples", "4", "--m", "20000", "--p", "20000",
                     "--json", str(out / "chamfer.json")],
         {}, {"chamfer_ratio_vs_ckdtree.exact": "chamfer_ratio_vs_ckdtree.exact",
              "chamfer_ratio_vs_ckdtree.grid": "chamfer_ratio_vs_ckdtree.grid"}),
        ("planner", [py, str(EXP / "bench_planner.py"), "--no-scaling", "--json", str(out / "planner.json")],
         {}, {"task_seconds": "task_seconds", "speedup_per_check_vs_fcl": "speedup_per_check_vs_fcl"}),
        ("eval_gen", [py, str(EXP / "bench_eval_gen.py"), "--subprocess", "--json", str(out / "eval_gen.json")],
         {}, {"eval_gen_subprocess_seconds": "eval_gen_subprocess_seconds"}),
        ("perception", [py, str(EXP / "bench_perception.py"), "--threads", "1", "--json", str(out / "perception.json")],
         {"OMP_NUM_THREADS": "1"}, {"lift_ms_per_sample": "lift_ms_per_sample"}),
    ]
    if args.quick:
        cold = {"MDJAX_COMPILE_CACHE": str(out / "cache" / "jax"), "NUMBA_CACHE_DIR": str(out / "cache" / "numba")}
        steps.append(("quick_cold", mdjax + ["reproduce", "--quick", "--out", str(out / "quick-cold"), "--no-progress"],
                      cold, {}))
        steps.append(("quick_warm", mdjax + ["reproduce", "--quick", "--out", str(out / "quick-warm"), "--no-progress"],
                      cold, {}))
    if args.full:
        steps.append(("full", mdjax + ["reproduce", "--out", str(out / "full"), "--no-progress"], {}, {}))
    return steps


def _get(d: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def verdict(key: str, value) -> str:
    target, op = TARGETS.get(key, (None, None))
    if value is None:
        return "not measured"
    if target is None:
        return "–"
    ok = value >= target if op == ">=" else value <= target
    return "met" if ok else "**not met**"


def table(figures: dict) -> str:
    rows = ["| key | value | target | verdict |", "|---|---|---|---|"]
    for key, (target, op) in TARGETS.items():
        v = figures.get(key)
        tv = "–" if target is None else f"{op} {target:g}"
        rows.append(f"| `{key}` | {'–' if v is None else f'{v:.4g}'} | {tv} | {verdict(key, v)} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="a new directory for every step's JSON and log")
    ap.add_argument("--quick", action="store_true", help="also time `mdjax reproduce --quick`, cold then warm")
    ap.add_argument("--full", action="store_true", help="also time the full `mdjax reproduce` (~45 min here)")
    ap.add_argument("--only", default=None, help="comma list of step names (metrics, chamfer, planner, eval_gen, "
                                                 "perception, quick_cold, quick_warm, full)")
    args = ap.parse_args(argv)
    out = args.out.resolve()   # the steps run in the repository root
    if out.exists() and any(out.iterdir()):
        ap.error(f"--out: {out} exists and is not empty (each run gets a new directory)")
    out.mkdir(parents=True, exist_ok=True)
    steps = _steps(out, args)
    if args.only:
        want = {s.strip() for s in args.only.split(",") if s.strip()}
        unknown = want - {s[0] for s in steps}
        if unknown:
            ap.error(f"--only: unknown or not enabled steps {sorted(unknown)} (add --quick / --full for those)")
        steps = [s for s in steps if s[0] in want]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    record = {"commit": commit, "dirty": dirty, "started": time.strftime("%Y-%m-%d %H:%M:%S"), "steps": {},
              "figures": {}, "targets": {k: {"target": t, "direction": o} for k, (t, o) in TARGETS.items()}}
    failed = False
    for name, argv_, env_extra, keys in steps:
        load = os.getloadavg()
        print(f"== {name}: {' '.join(argv_)}", flush=True)
        t0 = time.perf_counter()
        with open(out / f"{name}.log", "w") as log:
            rc = subprocess.run(argv_, cwd=ROOT, env={**os.environ, **env_extra}, stdout=log,
                                stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - t0
        record["steps"][name] = {"argv": argv_, "env": env_extra, "rc": rc, "wall_s": round(wall, 2),
                                 "load_before": [round(x, 2) for x in load]}
        print(f"   rc {rc}, {wall:.1f} s (load before {load[0]:.2f})", flush=True)
        if rc != 0:
            failed = True
            continue
        if name.startswith("quick") or name == "full":
            record["figures"][f"reproduce_seconds.{name}"] = round(wall, 1)
            continue
        fig = json.loads((out / f"{name}.json").read_text())
        for key, path in keys.items():
            record["figures"][key] = _get(fig, path)
    from mdjax.io import write_json

    write_json(out / "bench_all.json", record)
    print(f"\ncommit {commit}{' (dirty tree)' if dirty else ''}; {out / 'bench_all.json'}\n")
    print(table(record["figures"]))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
