"""experiments/bench_all.py: verdicts against the fixed targets, the dotted JSON lookup, and a refused --out."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench_all():
    spec = importlib.util.spec_from_file_location("bench_all", ROOT / "experiments" / "bench_all.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_all"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_verdicts_follow_each_targets_direction(bench_all):
    v = bench_all.verdict
    assert v("speedup_vs_numpy", 3.0) == "met" and v("speedup_vs_numpy", 2.99) == "**not met**"
    assert v("task_seconds", 0.3) == "met" and v("task_seconds", 0.31) == "**not met**"
    assert v("lift_ms_per_sample", None) == "not measured"
    assert v("chamfer_ratio_vs_ckdtree.grid", 4.0) == "–"   # reported, no target


def test_dotted_lookup_and_table(bench_all):
    fig = {"chamfer_ratio_vs_ckdtree": {"exact": 1.5, "grid": 4.8}}
    assert bench_all._get(fig, "chamfer_ratio_vs_ckdtree.exact") == 1.5
    assert bench_all._get(fig, "chamfer_ratio_vs_ckdtree.dense") is None
    assert bench_all._get({"a": 1.0}, "a.b") is None
    text = bench_all.table({"chamfer_ratio_vs_ckdtree.exact": 1.5, "task_seconds": 0.5})
    assert "| `chamfer_ratio_vs_ckdtree.exact` | 1.5 | >= 1 | met |" in text
    assert "| `task_seconds` | 0.5 | <= 0.3 | **not met** |" in text
    assert "| `speedup_vs_numpy` | – | >= 3 | not measured |" in text


def test_a_used_out_directory_and_unknown_steps_are_refused(bench_all, tmp_path, capsys):
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(SystemExit):
        bench_all.main(["--out", str(tmp_path)])
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_all.main(["--out", str(tmp_path / "new"), "--only", "full"])
    assert "--only" in capsys.readouterr().err
