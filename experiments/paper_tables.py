"""Every results table of the paper from ``OUT/results/`` (:mod:`mdjax.reproduce.tables`).

  .venv/bin/python experiments/paper_tables.py --results OUT/results --out OUT/tables
"""

import sys

from mdjax.reproduce.tables import main

if __name__ == "__main__":
    sys.exit(main())
