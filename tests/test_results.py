"""``mdjax results collect``: the tidy table against the JSON reports it reads."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

import planner_worlds as pw
from mdjax.cli import app
from mdjax.example import write_example
from mdjax.io import save_worlds

runner = CliRunner()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder shaped like reproduce's: results/gen/<method>.json and results/plan.json (real commands)."""
    d = tmp_path_factory.mktemp("run")
    write_example(d / "ex", num_tasks=2, num_worlds=4, density=15.0)
    res = runner.invoke(app, ["eval", "gen", "--tasks", str(d / "ex" / "tasks.jsonl"), "--worlds",
                              str(d / "ex" / "worlds.npz"), "--K", "1,2,4", "--tau", "0.5,1", "--out",
                              str(d / "results" / "gen" / "room_prior.json"), "--no-progress", "--chamfer", "none"])
    assert res.exit_code == 0, res.output
    gt = pw.room(70, num_points=2000, num_boxes=3)
    box = gt[gt[:, 3] == 7][:, :3]
    task = {"task_id": "t0", "room": "bedroom", "object": "shelf", "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
            "search_volume": {"polygon": [[0.2, 0.2], [4.8, 0.2], [4.8, 4.8], [0.2, 4.8]], "z": [0.0, 2.0]},
            "start": [0.6, 0.6, 0.3]}
    (d / "tasks.jsonl").write_text(json.dumps(task) + "\n")
    save_worlds(d / "worlds.npz", pw.worlds(5, 4, num_points=2000, num_boxes=3)[None], task_ids=["t0"])
    save_worlds(d / "gt.npz", gt[None, None], task_ids=["t0"])
    res = runner.invoke(app, ["eval", "plan", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"),
                              "--gt", str(d / "gt.npz"), "--out", str(d / "results" / "plan.json"), "--num-nodes",
                              "40", "--neighbours", "6", "--resamples", "30", "--no-progress",
                              "--ompl-log", str(d / "plan.log")])
    assert res.exit_code == 0, res.output
    (d / "results" / "summary.json").write_text(json.dumps({"not": "a report"}))  # ignored
    return d


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _f(x):
    return None if x in ("", None) else float(x)


@pytest.mark.slow
def test_collect_csv_matches_the_reports(run_dir, tmp_path):
    out = tmp_path / "results.csv"
    res = runner.invoke(app, ["results", "collect", str(run_dir), "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = _read_csv(out)
    gen = json.loads((run_dir / "results" / "gen" / "room_prior.json").read_text())
    plan = json.loads((run_dir / "results" / "plan.json").read_text())
    assert {r["source"] for r in rows} == {"results/gen/room_prior.json", "results/plan.json"}

    # eval gen, aggregate: one row per K x tau for mOPR, with both interval kinds
    agg = [r for r in rows if r["kind"] == "gen" and r["scope"] == "aggregate" and r["metric"] == "mOPR"]
    assert len(agg) == len(gen["K"]) * len(gen["tau"])
    iv = gen["aggregate"]["intervals"]["mOPR"]
    for r in agg:
        i, j = gen["K"].index(int(r["K"])), gen["tau"].index(float(r["tau"]))
        assert r["method"] == "room_prior"
        assert _f(r["value"]) == pytest.approx(gen["aggregate"]["mOPR"][i][j])
        assert _f(r["mc_lo"]) == pytest.approx(iv["mc_worlds"]["lo"][i][j])
        assert _f(r["mc_hi"]) == pytest.approx(iv["mc_worlds"]["hi"][i][j])
        assert _f(r["tasks_lo"]) == pytest.approx(iv["tasks"]["lo"][i][j])
        assert _f(r["tasks_hi"]) == pytest.approx(iv["tasks"]["hi"][i][j])
    p_det = [r for r in rows if r["kind"] == "gen" and r["scope"] == "aggregate" and r["metric"] == "p_det"]
    assert len(p_det) == 1 and p_det[0]["K"] == "" and p_det[0]["tau"] == ""
    assert _f(p_det[0]["mc_lo"]) == pytest.approx(gen["aggregate"]["p_det_interval"]["lo"])
    # eval gen, per task: bOPR for every task x K x tau, p_det with its per-task interval
    per = [r for r in rows if r["kind"] == "gen" and r["scope"] == "task" and r["metric"] == "bOPR"]
    assert len(per) == len(gen["tasks"]) * len(gen["K"]) * len(gen["tau"])
    for r in per:
        t = gen["tasks"][r["task"]]
        assert r["room"] == t["room"] and r["object"] == t["object"]
        assert _f(r["value"]) == t["bOPR"][gen["K"].index(int(r["K"]))][gen["tau"].index(float(r["tau"]))]
    for r in (r for r in rows if r["kind"] == "gen" and r["scope"] == "task" and r["metric"] == "p_det"):
        t = gen["tasks"][r["task"]]
        assert (_f(r["value"]), _f(r["mc_lo"]), _f(r["mc_hi"])) == pytest.approx(
            (t["p_det"], t["p_det_interval"]["lo"], t["p_det_interval"]["hi"]))
        assert _f(r["fw_lo"]) == pytest.approx(t["p_det_interval_family"]["lo"])
    assert not any(r["metric"] in ("d", "chamfer_per_sample", "num_instances") for r in rows)  # per-sample lists

    # eval plan: aggregate per method with the between-task interval; per task; paired differences
    ti = plan["summary"]["task_intervals"]
    for m in ti:
        [r] = [r for r in rows if r["kind"] == "plan" and r["scope"] == "aggregate" and r["method"] == m
               and r["metric"] == "p_tgt"]
        assert (_f(r["value"]), _f(r["tasks_lo"]), _f(r["tasks_hi"])) == pytest.approx(
            (ti[m]["p_tgt"]["value"], ti[m]["p_tgt"]["lo"], ti[m]["p_tgt"]["hi"]))
    task = plan["tasks"][0]
    for m, mr in task["methods"].items():
        [r] = [r for r in rows if r["kind"] == "plan" and r["scope"] == "task" and r["method"] == m
               and r["metric"] == "chi_gt"]
        assert r["task"] == "t0" and _f(r["value"]) == pytest.approx(mr["metrics"]["chi_gt"])
    pairs = {r["method"] for r in rows if r["kind"] == "plan_paired"}
    assert pairs == set(plan["summary"]["paired"])
    pair = sorted(pairs)[0]
    [r] = [r for r in rows if r["kind"] == "plan_paired" and r["method"] == pair and r["metric"] == "p_coll"]
    b = plan["summary"]["paired"][pair]["bootstrap"]["p_coll"]
    assert (_f(r["value"]), _f(r["fw_lo"])) == pytest.approx((b["mean_delta"], b["bonferroni"]["lo"]))
    # no duplicate keys
    keys = [(r["source"], r["kind"], r["scope"], r["task"], r["method"], r["metric"], r["K"], r["tau"]) for r in rows]
    assert len(keys) == len(set(keys))


@pytest.mark.slow
def test_parquet_equals_csv_and_bad_outputs(run_dir, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet", reason="parquet needs pyarrow (the results extra)")
    res = runner.invoke(app, ["results", "collect", str(run_dir), "--out", str(tmp_path / "r.parquet")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["results", "collect", str(run_dir), "--out", str(tmp_path / "r.csv")])
    assert res.exit_code == 0, res.output
    table = pq.read_table(tmp_path / "r.parquet")
    assert str(table.schema.field("K").type) == "int64" and str(table.schema.field("value").type) == "double"
    rows = _read_csv(tmp_path / "r.csv")
    got = table.to_pylist()
    assert len(got) == len(rows)
    for a, b in zip(got, rows):
        assert a["metric"] == b["metric"] and a["task"] == (b["task"] or None)
        assert a["value"] == pytest.approx(_f(b["value"]), nan_ok=True) if b["value"] else a["value"] is None
    res = runner.invoke(app, ["results", "collect", str(run_dir), "--out", str(tmp_path / "r.xlsx")])
    assert res.exit_code == 2 and ".csv or .parquet" in res.output and not (tmp_path / "r.xlsx").exists()
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["results", "collect", str(tmp_path / "empty"), "--out", str(tmp_path / "e.csv")])
    assert res.exit_code == 2 and "no eval gen" in res.output


@pytest.mark.slow
def test_ompl_benchmark_log_round_trip(run_dir, tmp_path):
    """eval plan --ompl-log through ompl's own benchmark statistics script into its SQLite database."""
    stats = pytest.importorskip("ompl._benchmark_statistics", reason="the ompl package ships the statistics script")
    import sqlite3

    plan = json.loads((run_dir / "results" / "plan.json").read_text())
    db = tmp_path / "plan.db"
    stats.readBenchmarkLog(str(db), [str(run_dir / "plan.log")], False)
    con = sqlite3.connect(db)
    planners = dict(con.execute("SELECT id, name FROM plannerConfigs").fetchall())
    assert sorted(planners.values()) == sorted(plan["tasks"][0]["methods"])
    assert con.execute("SELECT runcount FROM experiments").fetchone()[0] == len(plan["tasks"])
    rows = con.execute("SELECT plannerid, solved, solution_length, p_tgt, p_coll, chi_gt FROM runs ORDER BY id")
    rows = rows.fetchall()
    assert len(rows) == len(planners) * len(plan["tasks"])
    for pid, solved, length, p_tgt, p_coll, chi in rows:
        m = plan["tasks"][0]["methods"][planners[pid]]
        assert bool(solved) == m["path_found"]
        assert (length, p_tgt, p_coll, chi) == pytest.approx(
            (m["planned_length"], m["metrics"]["p_tgt"], m["metrics"]["p_coll"], m["metrics"]["chi_gt"]))
