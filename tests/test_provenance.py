"""Provenance of JSON outputs: versions, settings and input digests (mdjax.provenance)."""

from __future__ import annotations

import hashlib
import json
from importlib.metadata import version

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from mdjax import provenance as prov
from mdjax.cli import app
from mdjax.example import write_example


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_eval_gen_json_records_versions_settings_and_input_digests(tmp_path):
    write_example(tmp_path / "ex", num_tasks=1, num_worlds=3, density=15.0)
    tasks, worlds = tmp_path / "ex" / "tasks.jsonl", tmp_path / "ex" / "worlds.npz"
    out = tmp_path / "r.json"
    args = ["eval", "gen", "--tasks", str(tasks), "--worlds", str(worlds), "--K", "1,2", "--tau", "0.5",
            "--out", str(out), "--no-progress", "--chamfer", "none"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    p = json.loads(out.read_text())["provenance"]
    assert p["mdjax"] == version("mdjax") and p["jax"] == jax.__version__ and p["numpy"] == np.__version__
    assert p["command"].endswith("eval gen")
    s = p["settings"]
    assert s["chamfer"] == "none" and s["tasks"] == str(tasks) and s["progress"] is False
    assert "0.5" in json.dumps(s) and "1,2" in json.dumps(s)  # the budgets and tolerances as given
    assert p["inputs"]["tasks"]["sha256"] == _sha(tasks)
    assert p["inputs"]["worlds"]["sha256"] == _sha(worlds)
    assert p["inputs"]["worlds"]["bytes"] == worlds.stat().st_size
    gt_keys = [k for k in p["inputs"] if k.startswith("gt_points[")]
    assert len(gt_keys) == 1
    expect = hashlib.sha256("".join(f"{k}={p['inputs'][k]['sha256']}\n" for k in sorted(p["inputs"])).encode())
    assert p["inputs_digest"] == expect.hexdigest()
    # other worlds, other digest; same worlds, same digest
    write_example(tmp_path / "ex2", num_tasks=1, num_worlds=3, density=15.0, seed=5)
    res = CliRunner().invoke(app, args[:5] + [str(tmp_path / "ex2" / "worlds.npz")] + args[6:])
    assert res.exit_code == 0, res.output
    p2 = json.loads(out.read_text())["provenance"]
    assert p2["inputs"]["worlds"]["sha256"] != p["inputs"]["worlds"]["sha256"]
    assert p2["inputs"]["tasks"]["sha256"] == p["inputs"]["tasks"]["sha256"]
    assert p2["inputs_digest"] != p["inputs_digest"]


def test_record_outside_a_command_and_folder_digests(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "a.txt").write_text("a")
    (tmp_path / "d" / "b.txt").write_text("b")
    r = prov.record(command="api", settings={"voxel": 0.1, "path": tmp_path}, inputs={"d": tmp_path / "d", "x": None})
    assert r["command"] == "api" and r["settings"] == {"voxel": 0.1, "path": str(tmp_path)}
    expect = hashlib.sha256(("a.txt\0" + hashlib.sha256(b"a").hexdigest() + "\n"
                             + "b.txt\0" + hashlib.sha256(b"b").hexdigest() + "\n").encode()).hexdigest()
    assert list(r["inputs"]) == ["d"] and r["inputs"]["d"]["sha256"] == expect and r["inputs"]["d"]["bytes"] == 2
    with pytest.raises(ValueError, match="'gone'"):
        prov.record(inputs={"gone": tmp_path / "nope"})
    with pytest.raises(TypeError, match="dict"):
        prov.stamp([1, 2])
    assert prov.stamp({"a": 1}, command="api")["a"] == 1
