"""Every results figure of the paper from ``OUT/results/`` and ``OUT/bench/`` (:mod:`mdjax.reproduce.figures`).

  .venv/bin/python experiments/paper_figures.py --results OUT/results --bench OUT/bench --out OUT/figures
"""

import sys

from mdjax.reproduce.figures import main

if __name__ == "__main__":
    sys.exit(main())
