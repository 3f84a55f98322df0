"""The README's example data runs through every command: eval gen, eval plan, collide, baseline."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mdjax.cli import app
from mdjax.tasks import read_tasks

runner = CliRunner()


def _ok(args):
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output + (repr(r.exception) if r.exception else "")
    return r


@pytest.mark.slow
def test_example_runs_through_every_command(tmp_path):
    d = tmp_path / "ex"
    info = json.loads(_ok(["example", str(d), "--tasks", "2", "--worlds", "4"]).output.strip().splitlines()[-1])
    assert info["num_tasks"] == 2
    tasks, worlds = str(d / "tasks.jsonl"), str(d / "worlds.npz")
    task_list = read_tasks(tasks)

    _ok(["eval", "gen", "--tasks", tasks, "--worlds", worlds, "--K", "1,2,4", "--chamfer", "grid",
         "--chamfer-voxel", "0.2", "--out", str(tmp_path / "gen.json"), "--no-progress"])
    gen = json.loads((tmp_path / "gen.json").read_text())
    assert set(gen["tasks"]) == {t.task_id for t in task_list}
    assert gen["aggregate"]["coverage"]["num_tasks"] == 2  # every task has a search volume

    _ok(["eval", "plan", "--tasks", tasks, "--worlds", worlds, "--out", str(tmp_path / "plan.json"),
         "--num-nodes", "200", "--k", "10", "--resamples", "100", "--no-progress"])
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert [t["task_id"] for t in plan["tasks"]] == [t.task_id for t in task_list]
    assert plan["config"]["k"] == 10 and plan["config"]["num_nodes"] == 200
    # the start is inside the polygon and free in the GT world: the oracle finds a path for some task
    assert any(t["methods"]["gt_oracle"]["found"] for t in plan["tasks"])

    starts = np.stack([t.start for t in task_list])
    np.save(tmp_path / "poses.npy", starts[:1])
    _ok(["collide", "--worlds", worlds, "--task", task_list[0].task_id, "--configs", str(tmp_path / "poses.npy"),
         "--out", str(tmp_path / "coll.npy")])
    verdict = np.load(tmp_path / "coll.npy")
    assert verdict.shape == (1, 4) and verdict.dtype == bool

    _ok(["baseline", "centroid_box", "--tasks", tasks, "--out", str(tmp_path / "base.npz"), "--samples", "4"])
    _ok(["eval", "gen", "--tasks", tasks, "--worlds", str(tmp_path / "base.npz"), "--K", "1", "--chamfer", "none",
         "--out", str(tmp_path / "base.json"), "--no-progress"])
    assert json.loads((tmp_path / "base.json").read_text())["aggregate"]["num_tasks"] == 2
