"""The gate study (paper appendix "VLM Gate and Threshold Selection").

  .venv/bin/python experiments/gate_study.py --bench OUT/bench --out OUT/results/gate

Writes decisions.jsonl, summary.json, the breakpoint / by-room / by-object tables
(md, csv, tex) and the heat-map, sweep and reliability figures
(:func:`mdjax.synthdoor.gate.gate_study`), and prints the breakpoint table and
the calibration numbers.
"""

from __future__ import annotations

import argparse

from mdjax.report import table
from mdjax.synthdoor.gate import (
    CV_FOLDS,
    ECE_BINS,
    GAMMA,
    GAMMAS,
    SWEEP_HEADER,
    gate_study,
    sweep_rows,
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", required=True, help="SynthDoor benchmark directory")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--gamma", type=float, default=GAMMA, help="operating threshold (default %(default)s)")
    ap.add_argument("--gammas", type=float, nargs="+", default=list(GAMMAS), help="sweep thresholds")
    ap.add_argument("--calibration-fraction", type=float, default=0.5,
                    help="fraction of contexts in the calibration split (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="split seed")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    s = gate_study(a.bench, a.out, gamma=a.gamma, gammas=a.gammas, calibration_fraction=a.calibration_fraction,
                   seed=a.seed, progress=not a.no_progress)
    print(table(SWEEP_HEADER, sweep_rows(s["breakpoints"])))
    c, ev = s["calibration"], s["calibration"]["evaluation"]
    print(table(["evaluation split", "before", "after"],
                [[f"ECE ({ECE_BINS} equal-width bins)", ev["ece_before"], ev["ece_after"]],
                 ["log-loss", ev["log_loss_before"], ev["log_loss_after"]]]))
    print(f"temperature {c['temperature']:.3f}, l2 {c['l2']:g} ({CV_FOLDS}-fold CV in the calibration split), "
          f"{ev['queries']} evaluation queries; runtime {s['runtime_s']['total']:.1f} s; files in {a.out}")
    return s


if __name__ == "__main__":
    main()
