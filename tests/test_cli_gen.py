"""The ``mdjax eval gen`` / ``mdjax example`` command line."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from mdjax.cli import app
from mdjax.example import write_example

runner = CliRunner()


def test_example_then_eval_gen_writes_the_contract(tmp_path):
    res = runner.invoke(app, ["example", str(tmp_path / "ex"), "--tasks", "2", "--worlds", "4"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "r.json"
    res = runner.invoke(app, ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds",
                              str(tmp_path / "ex" / "worlds.npz"), "--K", "1,2,4", "--tau", "0.5,1",
                              "--out", str(out), "--no-progress", "--chamfer", "grid"])
    assert res.exit_code == 0, res.output
    assert "mOPR@0.5" in res.output and "p_det" in res.output
    r = json.loads(out.read_text())
    assert r["K"] == [1, 2, 4] and r["tau"] == [0.5, 1.0]
    assert len(r["aggregate"]["mOPR"]) == 3 and len(r["aggregate"]["mOPR"][0]) == 2
    assert r["aggregate"]["chamfer_mode"] == "grid" and r["aggregate"]["chamfer_error_bound"] > 0


def test_bad_input_exits_2_with_a_named_field(tmp_path):
    write_example(tmp_path / "ex", num_tasks=1, num_worlds=3, density=15.0)
    base = ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds",
            str(tmp_path / "ex" / "worlds.npz"), "--out", str(tmp_path / "r.json"), "--no-progress"]
    res = runner.invoke(app, base + ["--K", "0,1"])  # budgets above N are clipped (test_cli_vocabulary)
    assert res.exit_code == 2 and "--budgets" in res.output and "positive" in res.output
    res = runner.invoke(app, base + ["--K", "1", "--delta", "2"])
    assert res.exit_code == 2 and "delta" in res.output
    res = runner.invoke(app, base[:4] + [str(tmp_path / "missing.npz")] + base[5:] + ["--K", "1"])
    assert res.exit_code == 2 and "worlds" in res.output
    assert not (tmp_path / "r.json").exists()


def test_baseline_cli_writes_worlds_that_evaluate(tmp_path):
    write_example(tmp_path / "ex", num_tasks=2, num_worlds=3, density=15.0)
    w = tmp_path / "uni.npz"
    res = runner.invoke(app, ["baseline", "uniform_random", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"),
                              "--out", str(w), "--samples", "8"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "r.json"
    res = runner.invoke(app, ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds", str(w),
                              "--K", "1,8", "--out", str(out), "--no-progress", "--chamfer", "none"])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["aggregate"]["p_det"] == 1.0  # every uniform box is the target class
    res = runner.invoke(app, ["baseline", "nope", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--out", str(w)])
    assert res.exit_code == 2


def test_eval_gen_prints_what_each_interval_covers_and_stops(tmp_path):
    write_example(tmp_path / "ex", num_tasks=2, num_worlds=6, density=15.0)
    out = tmp_path / "r.json"
    res = runner.invoke(app, ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds",
                              str(tmp_path / "ex" / "worlds.npz"), "--K", "1,6", "--out", str(out), "--no-progress",
                              "--chamfer", "none", "--stop-width", "0.9", "--d-target", "class",
                              "--resamples", "50"])
    assert res.exit_code == 0, res.output
    assert "95% mc_worlds" in res.output and "95% tasks" in res.output and "stop-width 0.9" in res.output
    r = json.loads(out.read_text())
    assert r["config"]["d_target"] == "class" and r["config"]["stop_width"] == 0.9
    assert r["aggregate"]["intervals"]["p_det"]["tasks"]["covers"] == "tasks"
    for t in r["tasks"].values():
        assert set(t["stopping"]) >= {"p_det"}
    res = runner.invoke(app, ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds",
                              str(tmp_path / "ex" / "worlds.npz"), "--K", "1", "--out", str(out), "--no-progress",
                              "--d-target", "box"])
    assert res.exit_code == 2 and "--d-target" in res.output  # a checked choice: typer names the option


def test_deterministic_baseline_is_one_world_without_mc_interval(tmp_path):
    write_example(tmp_path / "ex", num_tasks=2, num_worlds=3, density=15.0)
    w = tmp_path / "c.npz"
    res = runner.invoke(app, ["baseline", "centroid_box", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"),
                              "--out", str(w)])
    assert res.exit_code == 0 and "points [2, 1," in res.output, res.output      # one hypothesis by default
    out = tmp_path / "r.json"
    base = ["eval", "gen", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"), "--worlds", str(w), "--out", str(out),
            "--no-progress", "--chamfer", "none", "--resamples", "50"]
    res = runner.invoke(app, base + ["--deterministic"])
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["aggregate"]["p_det_interval"]["lo"] is None and r["K"] == [1]
    assert all(t["p_det_interval"]["lo"] is None for t in r["tasks"].values())
    # explicit copies: without --deterministic the report warns that the sample axis holds copies
    res = runner.invoke(app, ["baseline", "centroid_box", "--tasks", str(tmp_path / "ex" / "tasks.jsonl"),
                              "--out", str(w), "--samples", "3"])
    assert res.exit_code == 0 and "points [2, 3," in res.output, res.output
    res = runner.invoke(app, base + ["--K", "1,3"])
    assert res.exit_code == 0, res.output
    assert "identical copies" in " ".join(json.loads(out.read_text())["aggregate"]["warnings"])
    res = runner.invoke(app, base + ["--K", "1,3", "--deterministic"])
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["aggregate"]["p_det_interval"]["lo"] is None and not r["aggregate"]["warnings"]
