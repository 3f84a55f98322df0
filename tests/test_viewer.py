"""``mdjax view --save`` (rerun recording read back) and ``mdjax export --ply`` (read back by trimesh)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import planner_worlds as pw
from mdjax.cli import app
from mdjax.io import load_worlds, save_worlds

rr = pytest.importorskip("rerun", reason="mdjax view needs rerun-sdk (the viz extra)")
from mdjax import viewer  # noqa: E402

runner = CliRunner()
TARGET = 7  # shelf


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    gt = pw.room(70, num_points=2000, num_boxes=3)
    box = gt[gt[:, 3] == TARGET][:, :3]
    task = {"task_id": "t0", "room": "bedroom", "object": "shelf", "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
            "search_volume": {"polygon": [[0.2, 0.2], [4.8, 0.2], [4.8, 4.8], [0.2, 4.8]], "z": [0.0, 2.0]},
            "start": [0.6, 0.6, 0.3]}
    (d / "tasks.jsonl").write_text(json.dumps(task) + "\n")
    worlds = pw.worlds(5, 4, num_points=2000, num_boxes=3)
    visible = gt[gt[:, 0] > 3.5]  # observed: the far side of the room (the start stays free)
    save_worlds(d / "worlds.npz", worlds[None], task_ids=["t0"], visible=visible)
    save_worlds(d / "gt.npz", gt[None, None], task_ids=["t0"])
    res = runner.invoke(app, ["eval", "plan", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"),
                              "--gt", str(d / "gt.npz"), "--out", str(d / "plan.json"), "--num-nodes", "40",
                              "--neighbours", "6", "--resamples", "30", "--no-progress"])
    assert res.exit_code == 0, res.output
    return d


@pytest.mark.slow
def test_view_recording_holds_every_entity_with_its_count(run, tmp_path):
    d = run
    rrd = tmp_path / "t0.rrd"
    res = runner.invoke(app, ["view", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"), "--gt",
                              str(d / "gt.npz"), "--plan", str(d / "plan.json"), "--samples", "3", "--save", str(rrd)])
    assert res.exit_code == 0, res.output
    got = viewer.read_recording(rrd)
    raw = np.load(d / "worlds.npz")
    pts, vis = raw["points"][0], raw["visible"]
    gt = np.load(d / "gt.npz")["points"][0, 0]
    plan = json.loads((d / "plan.json").read_text())
    row = plan["tasks"][0]
    assert got["world/visible"] == int((vis[:, 3] >= 0).sum())
    assert got["world/gt/points"] == int((gt[:, 3] >= 0).sum())
    assert got["world/gt/boxes"] == 1 and got["world/search_volume"] == 4
    # three sampled worlds on the timeline: their valid points and their target points
    assert got["world/sample/points"] == int((pts[:3, :, 3] >= 0).sum())
    assert got["world/sample/target"] == int((np.round(pts[:3, :, 3]) == TARGET).sum())
    assert got["world/sample/instances"] >= sum(int((np.round(pts[k, :, 3]) == TARGET).any()) for k in range(3))
    from rerun.chunk import RrdReader

    rows = sum(c.num_rows for c in RrdReader(str(rrd)).stream() if c.entity_path == "/world/sample/points")
    assert rows == 3
    # the rebuilt roadmap is the report's roadmap
    assert got["plan/roadmap/nodes"] == row["roadmap"]["num_nodes"]
    assert got["plan/roadmap/edges"] == row["roadmap"]["num_edges"]
    for m, mr in row["methods"].items():
        n = len(mr["poses"] or [])
        assert got.get(f"plan/path/{m}", 0) == (n if n >= 2 else 0)
        # a first collision is marked exactly when the GT replay collided
        if n >= 2:
            assert (f"plan/replay/{m}/first_collision" in got) == (mr["metrics"]["p_coll"] > 0)
    res = runner.invoke(app, ["view", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"),
                              "--task", "nope", "--save", str(tmp_path / "x.rrd")])
    assert res.exit_code == 2 and "nope" in res.output


def test_instance_boxes_two_blobs():
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0, 0.3, (50, 3)), np.full(50, TARGET)]
    b = np.c_[rng.uniform(2, 2.4, (50, 3)), np.full(50, TARGET)]
    other = np.c_[rng.uniform(0, 3, (20, 3)), np.zeros(20)]
    boxes = viewer.instance_boxes(np.r_[a, b, other], TARGET)
    boxes = boxes[np.argsort(boxes[:, 0])]
    expect = [np.r_[c[:, :3].min(0), c[:, :3].max(0)] for c in (a, b)]
    np.testing.assert_allclose(boxes, expect)


def test_export_ply_reads_back(run, tmp_path):
    trimesh = pytest.importorskip("trimesh", reason="the PLY check reads with trimesh (bench extra)")
    d = run
    out = tmp_path / "w.ply"
    res = runner.invoke(app, ["export", "--worlds", str(d / "worlds.npz"), "--ply", str(out), "--sample", "2"])
    assert res.exit_code == 0, res.output
    w, _, _ = load_worlds(d / "worlds.npz", fuse_visible=True)
    p = np.asarray(w.points[0, 2])
    p = p[p[:, 3] >= 0]
    cloud = trimesh.load(out)
    np.testing.assert_allclose(np.asarray(cloud.vertices), p[:, :3], atol=1e-4)
    np.testing.assert_array_equal(np.asarray(cloud.colors)[:, :3], viewer.colours_of(p[:, 3]))
    res = runner.invoke(app, ["export", "--worlds", str(d / "worlds.npz"), "--ply", str(out), "--sample", "9"])
    assert res.exit_code == 2 and "--sample" in res.output


@pytest.mark.slow
def test_view_png_and_cap_draw_and_log_the_same_capped_scene(run, tmp_path):
    d = run
    rrd, png = tmp_path / "t0.rrd", tmp_path / "t0.png"
    res = runner.invoke(app, ["view", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"),
                              "--plan", str(d / "plan.json"), "--samples", "2", "--max-points", "300",
                              "--save", str(rrd), "--png", str(png)])
    assert res.exit_code == 0, res.output
    got = viewer.read_recording(rrd)
    raw = np.load(d / "worlds.npz")
    pts, vis = raw["points"][0], raw["visible"]
    assert got["world/visible"] == min(int((vis[:, 3] >= 0).sum()), 300)
    assert got["world/sample/points"] == sum(min(int((pts[k, :, 3] >= 0).sum()), 300) for k in range(2))
    assert got["world/sample/target"] == int((np.round(pts[:2, :, 3]) == TARGET).sum())   # targets never thinned
    from PIL import Image

    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 500
    # --png alone: no recording, no window; the printed counts are the scene's
    res = runner.invoke(app, ["view", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"),
                              "--samples", "2", "--max-points", "300", "--png", str(tmp_path / "only.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "only.png").is_file() and f"world/visible: {got['world/visible']}" in res.output
