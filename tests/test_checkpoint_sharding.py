"""Resuming a killed sweep from orbax checkpoints; task-axis sharding over 4 host devices."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mdjax.example import write_example

ROOT = Path(__file__).resolve().parents[1]


def _cmd(data, out, ckpt=None):
    cmd = [sys.executable, "-m", "mdjax.cli", "eval", "gen", "--tasks", str(data / "tasks.jsonl"),
           "--worlds", str(data / "worlds.npz"), "--K", "1,2,4", "--out", str(out), "--task-batch", "1",
           "--chamfer", "none", "--no-progress"]
    return cmd + (["--checkpoint", str(ckpt)] if ckpt else [])


@pytest.mark.slow
def test_killed_run_resumes_without_losing_or_repeating_work(tmp_path):
    data = tmp_path / "data"
    write_example(data, num_tasks=24, num_worlds=4, seed=3, density=20.0)
    ckpt = tmp_path / "ckpt"
    proc = subprocess.Popen(_cmd(data, tmp_path / "a.json", ckpt), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    steps = ckpt / "steps"
    deadline = time.time() + 300
    killed = False
    while time.time() < deadline and proc.poll() is None:
        done = [p for p in steps.glob("*") if p.name.isdigit()] if steps.exists() else []
        if done:
            proc.send_signal(signal.SIGKILL)
            killed = True
            break
        time.sleep(0.02)
    proc.wait()
    assert killed, "the run finished before it could be killed"
    assert not (tmp_path / "a.json").exists()  # nothing half-written
    resumed = subprocess.run(_cmd(data, tmp_path / "a.json", ckpt), cwd=ROOT, capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming from checkpoint" in resumed.stderr
    fresh = subprocess.run(_cmd(data, tmp_path / "b.json"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert fresh.returncode == 0, fresh.stderr
    a, b = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "b.json").read_text())
    done_before = int(resumed.stderr.split("resuming from checkpoint")[1].split(":")[1].split()[0])
    assert a["run"]["chunks_computed"] == 24 - done_before  # no chunk computed twice
    assert 1 <= done_before < 24
    assert a["tasks"] == b["tasks"] and a["aggregate"] == b["aggregate"]
    # a directory from a run with other settings is refused
    other = subprocess.run(_cmd(data, tmp_path / "c.json", ckpt)[:-2] + ["--K", "1,2", "--checkpoint", str(ckpt)],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert other.returncode == 2 and "checkpoint_dir" in other.stderr


SHARD_SCRIPT = textwrap.dedent("""
    import os, json
    import jax, numpy as np
    from jax.sharding import Mesh
    from mdjax import Worlds
    from mdjax.example import make_example
    from mdjax.generative import GenConfig, evaluate_gen
    assert jax.device_count() == 4, jax.devices()
    tasks, points, ids = make_example(num_tasks=5, num_worlds=4, seed=2, density=20.0)
    cfg = GenConfig(ks=(1, 2, 4), task_batch=2, chamfer="exact")
    one = evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=cfg, progress=False)
    mesh = Mesh(np.array(jax.devices()), ("tasks",))
    many = evaluate_gen(tasks, Worlds.from_numpy(points), task_ids=ids, config=cfg, progress=False, mesh=mesh)
    one.pop("run"); many.pop("run")
    print(json.dumps({"same": one == many}))
""")


@pytest.mark.slow
def test_sharded_task_axis_gives_identical_results(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"same": True}
