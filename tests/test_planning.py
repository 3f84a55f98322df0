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
HIDDEN = [[3.0, -1.0], [6.0, -1.0], [6.0, 5.0], [3.0, 5.0]]  # overlaps the search polygon in x >= 3
CFG = P.PlanConfig(num_nodes=160, k=10, seed=1)


def _task_obj(gt, task_id="t0", start=(0.6, 0.6, 0.3), hidden=HIDDEN):
    box = gt[gt[:, 3] == TARGET][:, :3]
    obj = {"task_id": task_id, "room": "bedroom", "object": "shelf",
           "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
           "search_volume": {"polygon": POLY, "z": [0.0, 2.0]}, "start": list(start)}
    if hidden is not None:
        obj["hidden_polygon"] = hidden
    return obj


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
    assert r["num_worlds"] == 6 and r["roadmap"]["num_nodes"] == 160 and r["roadmap"]["mode"] == "shared"
    for m, d in r["methods"].items():
        assert {"occupancy_cspace", "edge_checks", "search"} <= set(d["runtime_s"])
        p = d["p_plan_in_sample"]
        assert p["optimistic"] is True and "lo" not in p  # no interval on a selected maximum
        assert p["value"] == pytest.approx(d["count"] / d["num_worlds"])
        assert d["path_found"] == d["found"] == (d["count"] > 0)
        met = d["metrics"]
        assert met["category"] in ("MC", "MS", "RC", "RS")
        assert 0.0 <= met["c_f"] <= met["chi_gt"] + 1e-6 <= 1.0 + 1e-6
        if d["found"]:
            assert d["path"][0] == 0 and np.allclose(d["poses"][0], task.start, atol=1e-4)
            assert d["no_path_reason"] is None
        else:
            assert d["path"] == [] and len(d["poses"]) == 1 and d["no_path_reason"]
    assert r["methods"]["ours"]["p_plan_in_sample"]["value"] <= r["p_det"] + 1e-9
    assert "roadmap_build" in r["runtime_s"]
    h = r["methods"]["ours"]["p_plan_heldout"]
    assert h is not None and h["n_heldout"] == 3 and h["n_plan"] == 3 and 0.0 <= h["value"] <= 1.0
    for name in ("hoeffding", "clopper_pearson"):
        iv = h[name]
        assert iv["covers"] == "mc_worlds" and iv["n"] == 3 and iv["lo"] <= h["value"] <= iv["hi"]
    assert r["methods"]["gt_oracle"]["p_plan_heldout"] is None  # N = 1
    json.dumps(r, allow_nan=False)


def test_uniform_target_is_drawn_in_the_hidden_region(small):
    """SPEC §5: the Uniform prior's target lies in hidden_polygon ∩ search polygon, uniformly."""
    _, _, task, r = small
    assert r["uniform_region"] == "hidden_polygon"
    x, y = r["uniform_target_xy"]
    assert 3.0 <= x <= 4.7 and 0.3 <= y <= 3.7
    vol = task.search_volume
    xy = np.array([P.uniform_world(vol, TARGET, None, robot=CFG.robot, seed=s, hidden=task.hidden_polygon)[4, :2]
                   for s in range(400)])
    assert (xy[:, 0] >= 3.0 - 1e-6).all() and (xy[:, 0] <= 4.7 + 1e-6).all()
    assert (xy[:, 1] >= 0.3 - 1e-6).all() and (xy[:, 1] <= 3.7 + 1e-6).all()
    # uniform on the rectangle [3, 4.7] x [0.3, 3.7]: mean and variance of x (closed form), 5 standard errors
    sd = 1.7 / np.sqrt(12)
    assert abs(xy[:, 0].mean() - 3.85) < 5 * sd / np.sqrt(400)
    assert abs(xy[:, 0].std() - sd) < 0.1
    # without a hidden polygon: the whole search polygon (recorded), so draws reach x < 3
    free = np.array([P.uniform_world(vol, TARGET, None, robot=CFG.robot, seed=s)[4, :2] for s in range(200)])
    assert (free[:, 0] < 3.0).mean() > 0.4
    region, name = P.uniform_region(vol, None)
    assert name == "search_volume"
    with pytest.raises(ValueError, match="hidden_polygon"):
        P.uniform_region(vol, np.array([[10.0, 10.0], [11.0, 10.0], [11.0, 11.0]]))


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
    assert not ours["found"] and ours["p_plan_in_sample"]["value"] == 0.0 and ours["path"] == []
    assert not ours["path_found"] and ours["p_plan_heldout"]["value"] == 0.0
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
    bad = gt[:10].copy()
    bad[3, 0] = np.nan  # the visible cloud is fused into the Uniform prior's world: checked by name
    with pytest.raises(ValueError, match="visible"):
        P.plan_task(task, w, gt, visible=bad, config=CFG)
    with pytest.raises(ValueError, match="holdout"):
        P.PlanConfig(holdout=1.0)
    with pytest.raises(ValueError, match="search"):
        P.PlanConfig(search="astar")
    with pytest.raises(ValueError, match="roadmap"):
        P.PlanConfig(roadmap="each")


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
    summ = data["summary"]
    assert data["config"]["roadmap"] == "shared" and data["config"]["holdout"] == 0.5
    assert pair["bootstrap"]["p_tgt"]["covers"] == "tasks"
    assert summ["task_intervals"]["ours"]["p_tgt"]["covers"] == "tasks"
    assert summ["p_plan_heldout"]["ours"]["all_tasks_simultaneous"]["covers"] == "family_wise"
    assert summ["paired_family"]["size"] == 2 * len(P.PAIRED_METRICS) - sum(
        pair_["bootstrap"][f]["num_tasks"] == 0 for pair_ in summ["paired"].values() for f in P.PAIRED_METRICS)
    for t in data["tasks"]:
        assert t["methods"]["ours"]["p_plan_heldout"]["hoeffding"]["covers"] == "mc_worlds"
    assert "OPTIMISTIC" in res.output and "family-wise" in res.output and "WITH A PATH" in res.output
    # bad input: a GT file without the task, no GT at all
    save_worlds(tmp_path / "gt1.npz", np.stack(gts)[:1, None], task_ids=["zz"])
    bad = CliRunner().invoke(app, args[:6] + ["--gt", str(tmp_path / "gt1.npz"), "--out", str(out)] + args[10:])
    assert bad.exit_code == 2 and "t0" in bad.output
    bad = CliRunner().invoke(app, args[:6] + ["--out", str(out)] + args[10:])
    assert bad.exit_code == 2 and "no GT world" in bad.output


def test_heldout_worlds_never_reach_the_planner(small):
    """The held-out path depends only on the planning part: replacing the held-out
    worlds leaves it unchanged, and it equals an independent plan on that part."""
    w, gt, task, r = small
    h = r["methods"]["ours"]["p_plan_heldout"]
    plan_idx, hold_idx = P.holdout_split(6, CFG.holdout, CFG.seed)
    assert h["heldout_worlds"] == hold_idx.tolist()
    other = np.array(w, copy=True)
    other[hold_idx] = pw.worlds(11, len(hold_idx), num_points=3000, num_boxes=4)
    r2 = P.plan_task(task, other, gt, config=CFG, methods=("ours", "gt_oracle"))
    h2 = r2["methods"]["ours"]["p_plan_heldout"]
    assert h2["path"] == h["path"] and h2["planning_part_in_sample"] == h["planning_part_in_sample"]
    # independent: roadmap + search on the planning worlds only
    cs_p = C.build_cspace(w[plan_idx], task.search_volume, label=TARGET)
    rm_p = C.build_roadmap(cs_p, task.start, num_nodes=CFG.num_nodes, k=CFG.k, seed=CFG.seed)
    res = P.search_roadmap(rm_p, ~C.collides(np.asarray(task.start)[None], cs_p)[0], config=CFG)
    assert res.nodes.tolist() == h["path"]
    if res.found:
        # held-out success: the path's edge and goal bits re-scored on the held-out worlds
        cs_h = C.build_cspace(w[hold_idx], task.search_volume, label=TARGET, require_floor=False)
        rm_h = C.recheck_roadmap(rm_p, cs_h)
        init = ks.pack_bits_np(~C.collides(np.asarray(task.start)[None], cs_h)[0])
        bits = ks.path_bits(res.edges, int(res.nodes[-1]), np.asarray(rm_h.edge_free), np.asarray(rm_h.goal), init)
        assert h["count"] == int(ks.unpack_bits_np(bits, num_worlds=len(hold_idx)).sum())
        np.testing.assert_array_equal(P.path_success(rm_p, res.nodes, cs_h),
                                      ks.unpack_bits_np(bits, num_worlds=len(hold_idx)))


def test_per_prior_roadmaps(small):
    """roadmap="per_prior": each prior's path lives on a roadmap sampled in its own C_F."""
    w, gt, task, _ = small
    cfg = P.PlanConfig(num_nodes=160, k=10, seed=1, roadmap="per_prior", holdout=0.0)
    r = P.plan_task(task, w, gt, config=cfg, methods=("uniform", "gt_oracle"))  # Ours is not needed here
    assert r["roadmap"]["mode"] == "per_prior" and set(r["methods"]) == {"uniform", "gt_oracle"}
    cs_gt = C.build_cspace(gt[None], task.search_volume, label=TARGET, require_floor=False)
    rm_gt = C.build_roadmap(cs_gt, task.start, num_nodes=160, k=10, seed=1)
    res = P.search_roadmap(rm_gt, ~C.collides(np.asarray(task.start)[None], cs_gt)[0], config=cfg)
    assert r["methods"]["gt_oracle"]["path"] == res.nodes.tolist()
    # the uniform prior sees no floor (no visible cloud here): no C_F, no roadmap, a stated reason
    u = r["methods"]["uniform"]
    assert not u["path_found"] and "C_F" in u["no_path_reason"]
    with pytest.raises(ValueError, match="at least one"):
        P.summarize([])
    s = P.summarize([r], num_resamples=20)
    assert s["paired"] == {} and s["means"]["uniform"]["path_found"] == 0.0
