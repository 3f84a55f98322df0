"""``eval plan --ray``: one Ray task per planning task on a local Ray instance (2 CPUs), against the run
without Ray on the same inputs — every task's result and the summary must be equal (timings aside)."""

from __future__ import annotations

import json

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="eval plan --ray needs ray (the 'ray' extra)")

import planner_worlds as pw  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from mdjax.cli import app  # noqa: E402
from mdjax.io import save_worlds  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def timeless(x):
    """The report without wall-clock fields (``runtime_s``) and the provenance stamp."""
    if isinstance(x, dict):
        return {k: timeless(v) for k, v in x.items() if k not in ("runtime_s", "provenance")}
    if isinstance(x, list):
        return [timeless(v) for v in x]
    return x


def test_eval_plan_on_ray_equals_the_run_without_ray(tmp_path, local_ray):
    gt = pw.room(70, num_points=2000, num_boxes=3)
    box = gt[gt[:, 3] == 7][:, :3]
    tasks = []
    for t in range(2):
        tasks.append({"task_id": f"t{t}", "room": "bedroom", "object": "shelf", "context": f"c{t}",
                      "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
                      "search_volume": {"polygon": [[0.2, 0.2], [4.8, 0.2], [4.8, 4.8], [0.2, 4.8]], "z": [0.0, 2.0]},
                      "start": [0.6 + 0.2 * t, 0.6, 0.3]})
    (tmp_path / "tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))
    save_worlds(tmp_path / "worlds.npz", np.stack([pw.worlds(5, 4, num_points=2000, num_boxes=3)] * 2),
                task_ids=["t0", "t1"])
    save_worlds(tmp_path / "gt.npz", np.stack([gt[None]] * 2), task_ids=["t0", "t1"])
    args = ["eval", "plan", "--tasks", str(tmp_path / "tasks.jsonl"), "--worlds", str(tmp_path / "worlds.npz"),
            "--gt", str(tmp_path / "gt.npz"), "--num-nodes", "60", "--neighbours", "6", "--resamples", "50",
            "--no-progress"]
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "local.json")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "ray.json"), "--ray", "auto"])
    assert r.exit_code == 0, r.output
    local = json.loads((tmp_path / "local.json").read_text())
    on_ray = json.loads((tmp_path / "ray.json").read_text())
    assert [t["task_id"] for t in on_ray["tasks"]] == ["t0", "t1"]
    assert timeless(on_ray) == timeless(local)
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "x.json"), "--ray", " "])
    assert r.exit_code == 2 and "--ray" in r.output


def test_eval_gen_on_ray_equals_the_run_without_ray(tmp_path, local_ray):
    """evaluate_gen(ray="auto"): one Ray task per chunk of task_batch tasks, the summary made here; the
    report equals the in-process one (every value, the intervals and bootstraps included)."""
    import mdjax
    from mdjax.example import make_example

    tasks, points, ids = make_example(num_tasks=5, num_worlds=8, seed=3)
    cfg = mdjax.GenConfig(ks=(1, 2, 8), taus=(0.5, 1.0), task_batch=2)
    local = mdjax.evaluate_gen(tasks, mdjax.Worlds.from_numpy(points), task_ids=ids, config=cfg, progress=False)
    on_ray = mdjax.evaluate_gen(tasks, mdjax.Worlds.from_numpy(points), task_ids=ids, config=cfg,
                                progress=False, ray="auto")
    assert on_ray["run"]["chunks_computed"] == 3 == local["run"]["chunks_computed"]
    assert json.dumps(timeless(on_ray), sort_keys=True, default=str) == \
        json.dumps(timeless(local), sort_keys=True, default=str)
    with pytest.raises(ValueError, match="checkpoint_dir"):
        mdjax.evaluate_gen(tasks, points, task_ids=ids, config=cfg, ray="auto", checkpoint_dir=tmp_path / "ck")
