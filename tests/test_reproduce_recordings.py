"""reproduce's 3D recordings: a tiny run through every stage writes one ``.rrd`` per qualitative task; each
is read back with rerun's reader and its entities counted against the run's own files (benchmark tasks and
visible clouds, ``results/qualitative``, ``results/plan.json``), and ``index.html`` links each one."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mdjax import reproduce as RP

rr = pytest.importorskip("rerun", reason="the recordings need rerun-sdk (the viz extra)")
from mdjax import viewer  # noqa: E402
from mdjax.reproduce import recordings as REC  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    cfg = RP.ReproduceConfig(contexts=1, samples=4, uniform_seeds=1, plan_nodes=150, plan_k=10, shard_tasks=8,
                             methods=("room_prior",), qualitative=2, gate=False)
    RP.reproduce(out, cfg, progress=False, log=lambda s: None)
    return out, cfg


@pytest.mark.slow
def test_every_qualitative_task_has_a_recording_that_reads_back(tiny):
    from mdjax.reproduce.figures import pick_plan_tasks
    from mdjax.synthdoor.sampler import load_benchmark
    from rerun.chunk import RrdReader

    out, cfg = tiny
    man = json.loads((out / "recordings" / "recordings.json").read_text())
    qual = sorted(p.stem for p in (out / "results" / "qualitative").glob("*.npz"))
    assert qual                                                # one per context, at most cfg.qualitative
    assert [r["task_id"] for r in man["recordings"]] == qual
    plan = json.loads((out / "results" / "plan.json").read_text())
    rows = {r["task_id"]: r for r in plan["tasks"]}
    picked = set(pick_plan_tasks(plan["tasks"], qual, 4))
    tasks, contexts = load_benchmark(out / "bench")
    by_id = {t.task_id: t for t in tasks}
    cap = man["max_points_per_cloud"]
    index = (out / "index.html").read_text()
    assert "3D recordings" in index
    for r in man["recordings"]:
        f = out / r["file"]
        assert f.is_file() and f.stat().st_size == r["bytes"]
        assert f"href='{r['file']}'" in index and f"rerun {r['file']}" in index
        assert r["in_plan_figure"] == (r["task_id"] in picked)
        got = viewer.read_recording(f)
        assert got == r["counts"]
        task = by_id[r["task_id"]]
        vis = contexts[task.task_id.split("_", 1)[0]]["visible_points"]
        assert got["world/visible"] == min(int((vis[:, 3] >= 0).sum()), cap)
        assert got["world/gt/points"] == min(int((task.gt_points[:, 3] >= 0).sum()), cap)
        assert got["world/gt/boxes"] == len(task.gt_boxes)
        assert got["world/search_volume"] == len(task.search_volume.polygon)
        # N = 4 <= 8: every world of the run is on the timeline, so its target points are the run's own
        k = min(cfg.samples, REC.MAX_WORLDS)
        assert sum(c.num_rows for c in RrdReader(str(f)).stream() if c.entity_path == "/world/sample/points") == k
        with np.load(out / "results" / "qualitative" / f"{task.task_id}.npz") as z:
            assert got.get("world/sample/target", 0) == len(z["target_xy"])
        assert r["worlds_match_run"] is True
        row = rows.get(task.task_id)
        if row is None:
            assert not any(p.startswith("plan/") for p in got)
            continue
        assert got["plan/roadmap/nodes"] == row["roadmap"]["num_nodes"]
        assert got["plan/roadmap/edges"] == row["roadmap"]["num_edges"]
        assert r["roadmap_matches_plan"] is True
        for m, mr in row["methods"].items():
            n = len(mr["poses"] or [])
            assert got.get(f"plan/path/{m}", 0) == (n if n >= 2 else 0)
            if n >= 2:
                assert (f"plan/replay/{m}/first_collision" in got) == (mr["metrics"]["p_coll"] > 0)


@pytest.mark.slow
def test_the_anytime_figure_is_written_and_shown(tiny):
    out, cfg = tiny
    assert (out / "figures" / "anytime_worlds_needed.png").is_file()
    csv_rows = (out / "tables" / "anytime_worlds_needed.csv").read_text().splitlines()
    from mdjax.reproduce import anytime as AT

    assert len(csv_rows) == 1 + len(AT.EPS)                     # one source (room_prior) in this run
    index = (out / "index.html").read_text()
    assert re.search(r"<img src='figures/anytime_worlds_needed.png'>", index)


def test_subsample_caps_every_cloud_and_keeps_targets_whole():
    rng = np.random.default_rng(3)

    def cloud(n, label=0):
        return np.c_[rng.uniform(0, 4, (n, 3)), np.full(n, label)].astype(np.float32)

    worlds = [np.r_[cloud(300), cloud(40, 7)], np.r_[cloud(10), cloud(5, 7)]]
    scene = viewer.Scene(task_id="t", label=7, gt_boxes=np.zeros((1, 6)), polygon=np.zeros((3, 2)),
                         visible=cloud(120), gt_points=cloud(90),
                         samples=tuple(viewer.sample_world(w, 7) for w in worlds))
    small = viewer.subsample(scene, 100, seed=1)
    c = viewer.scene_counts(small)
    assert c["world/visible"] == 100 and c["world/gt/points"] == 90
    assert c["world/sample/points"] == 100 + 15
    assert c["world/sample/target"] == 45                       # never thinned
    assert small.num_points_full == {"world/visible": 120, "world/gt/points": 90, "world/sample/points": 355}
    # a subset of the original rows, order kept, the same draw for the same seed
    v = small.visible
    idx = [int(np.flatnonzero((scene.visible == row).all(1))[0]) for row in v]
    assert idx == sorted(idx)
    np.testing.assert_array_equal(viewer.subsample(scene, 100, seed=1).visible, v)
    assert viewer.subsample(scene, None) is scene
