"""Planning orchestration and ``mdjax eval plan`` on tiny synthetic rooms."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import planner_worlds as pw
from mdjax_kernels import search as ks
from mdjax import collide as C
from mdjax import planning as P
from mdjax.cli import app
from mdjax.io import save_worlds
from mdjax.tasks import parse_task

TARGET = 7  # shelf
POLY = [[0.3, 0.3], [4.7, 0.3], [4.7, 3.7], [0.3, 3.7]]
CFG = P.PlanConfig(num_nodes=160, k=10, seed=1)


def _task_obj(gt, task_id="t0", start=(0.6, 0.6, 0.3)):
    box = gt[gt[:, 3] == TARGET][:, :3]
    return {"task_id": task_id, "room": "bedroom", "object": "shelf",
            "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
            "search_volume": {"polygon": POLY, "z": [0.0, 2.0]}, "start": list(start)}


@pytest.fixture(scope="module")
def small():
    w = pw.worlds(3, 6, num_points=3000, num_boxes=4)
    gt = pw.room(999, num_points=3000, num_boxes=4)
    task = parse_task(_task_obj(gt))
    result = P.plan_task(task, w, gt, config=CFG)
    return w, gt, task, result


def test_plan_task_structure_and_bounds(small):
    w, gt, task, r = small
    assert set(r["methods"]) == set(P.METHODS)
    assert r["num_worlds"] == 6 and r["roadmap"]["num_nodes"] == 160
    for m, d in r["methods"].items():
        assert set(d["runtime_s"]) == {"occupancy_cspace", "edge_checks", "search"}
        p = d["p_plan"]
        assert 0.0 <= p["lo"] <= p["value"] <= p["hi"] <= 1.0
        assert p["value"] == pytest.approx(d["count"] / d["num_worlds"])
        assert d["found"] == (d["count"] > 0)
        met = d["metrics"]
        assert met["category"] in ("MC", "MS", "RC", "RS")
        assert 0.0 <= met["c_f"] <= met["chi_gt"] + 1e-6 <= 1.0 + 1e-6
        if d["found"]:
            assert d["path"][0] == 0 and np.allclose(d["poses"][0], task.start, atol=1e-4)
        else:
            assert d["path"] == [] and len(d["poses"]) == 1
    assert r["methods"]["ours"]["p_plan"]["value"] <= r["p_det"] + 1e-9
    assert "roadmap_build" in r["runtime_s"]
    h = r["methods"]["ours"]["p_plan_holdout"]
    assert h is not None and h["n"] == 3 and 0.0 <= h["value"] <= 1.0
    assert r["methods"]["gt_oracle"]["p_plan_holdout"] is None  # N = 1
    json.dumps(r, allow_nan=False)


def test_success_bits_equal_brute_force_pose_check(small):
    """Ours' success set equals a per-world check of every pose of the path."""
    w, gt, task, r = small
    cs = C.build_cspace(w, task.search_volume, label=TARGET)
    rm = C.build_roadmap(cs, task.start, num_nodes=CFG.num_nodes, k=CFG.k, seed=CFG.seed)
    start_free = ~C.collides(np.asarray(task.start)[None], cs)[0]
    res = P.search_roadmap(rm, start_free, config=CFG)
    assert res.nodes.tolist() == r["methods"]["ours"]["path"]
    success = ks.unpack_bits_np(res.bits, num_worlds=6)
    if res.found:
        hit = C.collides(C.path_poses(rm, res.nodes), cs)  # bool[P N]
        brute = ~hit.any(0) & start_free & rm.goal_mask()[res.nodes[-1]]
        np.testing.assert_array_equal(success, brute)
        # the exact solver is at least as good
        try:  # bounded: 160 nodes can already be too many labels
            ex = P.search_roadmap(rm, start_free, config=P.PlanConfig(search="exact", num_nodes=160, k=10,
                                                                      max_labels=20_000))
            assert ex.count >= res.count
        except ks.LabelBudgetExceeded:
            pass
    else:
        assert not success.any()


def test_unreachable_target_gives_no_path():
    """No world holds the queried class: a defined no-path result, never a crash."""
    w = pw.worlds(4, 6, num_points=3000, num_boxes=4, target_label=5)
    gt = pw.room(50, num_points=3000, num_boxes=4)
    obj = _task_obj(gt)
    task = parse_task(obj)
    r = P.plan_task(task, w, gt, config=CFG, methods=("ours", "gt_oracle"))
    ours = r["methods"]["ours"]
    assert r["p_det"] == 0.0
    assert not ours["found"] and ours["p_plan"]["value"] == 0.0 and ours["path"] == []
    assert ours["metrics"]["p_coll"] in (0.0, 1.0) and ours["metrics"]["length"] == 0.0


def test_bad_input_errors():
    gt = pw.room(50, num_points=2500, num_boxes=3)
    w = pw.worlds(4, 2, num_points=2500, num_boxes=3)
    task = parse_task(_task_obj(gt))
    with pytest.raises(ValueError, match="N"):
        P.plan_task(task, np.zeros((0, 10, 4), np.float32), gt, config=CFG)
    with pytest.raises(ValueError, match="start"):
        P.plan_task(parse_task(_task_obj(gt, start=(9.0, 9.0, 0.0))), w, gt, config=CFG)
    with pytest.raises(ValueError, match="search_volume"):
        P.plan_task(parse_task({k: v for k, v in _task_obj(gt).items() if k != "search_volume"}), w, gt)
    with pytest.raises(ValueError, match="holdout"):
        P.PlanConfig(holdout=1.0)
    with pytest.raises(ValueError, match="search"):
        P.PlanConfig(search="astar")


def test_eval_plan_cli_end_to_end(tmp_path):
    w = pw.worlds(5, 6, num_points=3000, num_boxes=4)
    gts = [pw.room(70 + i, num_points=3000, num_boxes=4) for i in range(2)]
    tasks = [_task_obj(g, task_id=f"t{i}") for i, g in enumerate(gts)]
    (tmp_path / "tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))
    save_worlds(tmp_path / "worlds.npz", np.stack([w, w]), task_ids=["t0", "t1"])
    save_worlds(tmp_path / "gt.npz", np.stack(gts)[:, None], task_ids=["t0", "t1"])
    out = tmp_path / "plan.json"
    args = ["eval", "plan", "--tasks", str(tmp_path / "tasks.jsonl"), "--worlds", str(tmp_path / "worlds.npz"),
            "--gt", str(tmp_path / "gt.npz"), "--out", str(out), "--num-nodes", "160", "--k", "10", "--seed", "1",
            "--resamples", "200", "--no-progress"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert [t["task_id"] for t in data["tasks"]] == ["t0", "t1"]
    assert set(data["summary"]["paired"]) == {"ours_vs_uniform", "ours_vs_one_sample"}
    pair = data["summary"]["paired"]["ours_vs_uniform"]
    assert np.asarray(pair["transitions"]["table"]).sum() == 2
    assert pair["counts"]["num_tasks"] == 2
    assert set(pair["bootstrap"]) == set(P.PAIRED_METRICS)
    # bad input: a GT file without the task, no GT at all
    save_worlds(tmp_path / "gt1.npz", np.stack(gts)[:1, None], task_ids=["zz"])
    bad = CliRunner().invoke(app, args[:6] + ["--gt", str(tmp_path / "gt1.npz"), "--out", str(out)] + args[10:])
    assert bad.exit_code == 2 and "t0" in bad.output
    bad = CliRunner().invoke(app, args[:6] + ["--out", str(out)] + args[10:])
    assert bad.exit_code == 2 and "no GT world" in bad.output
