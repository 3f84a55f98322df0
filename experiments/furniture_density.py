"""Furniture density of ``synthdoor-3`` against the real ProcTHOR house (issue 10 §1): a comparison,
not a calibration (the generator is frozen; :mod:`mdjax.synthdoor.density` says how each number is
computed). Prints the Markdown table; ``--json`` writes everything.

    .venv/bin/python experiments/furniture_density.py --contexts 100 --json runs/furniture_density.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mdjax.io import write_json
from mdjax.synthdoor.density import compare, markdown

PROCTHOR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "procthor_house" / "procthor_train_1_compact.json"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--contexts", type=int, default=100, help="benchmark contexts (synthdoor-3 room schedule)")
    ap.add_argument("--seed", type=int, default=0, help="benchmark seed")
    ap.add_argument("--procthor", type=Path, default=PROCTHOR, help="ProcTHOR house JSON")
    ap.add_argument("--json", type=Path, default=None, help="write the comparison here")
    a = ap.parse_args()
    if a.contexts < 1:
        ap.error(f"--contexts: expected >= 1, got {a.contexts}")
    if not a.procthor.is_file():
        ap.error(f"--procthor: no such file {a.procthor}")
    cmp = compare(a.procthor, num_contexts=a.contexts, seed=a.seed)
    print(markdown(cmp), end="")
    if a.json:
        write_json(a.json, cmp)


if __name__ == "__main__":
    main()
