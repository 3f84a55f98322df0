"""Gate stage of a reproduce run: the gate study (:func:`mdjax.synthdoor.gate.gate_study`) into
``results/gate``, and the gate group of each task read back from its ``decisions.jsonl``."""

from __future__ import annotations

import json
from pathlib import Path

from mdjax.reproduce.config import ReproduceConfig


def stage_gate(out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict | None:
    """Runs the gate study unless ``cfg.gate`` is off; returns its summary (None when not run)."""
    if not cfg.gate:
        return None
    try:
        from mdjax.synthdoor.gate import gate_study
    except ImportError:
        return None
    return gate_study(out / "bench", out / "results" / "gate", seed=cfg.seed, progress=progress)


def gate_groups(out: Path) -> dict:
    f = out / "results" / "gate" / "decisions.jsonl"
    groups = {}
    if f.is_file():
        for line in f.read_text().splitlines():
            if line.strip():
                d = json.loads(line)
                for tid in d.get("task_ids", []):
                    groups[tid] = d.get("group")
    return groups
