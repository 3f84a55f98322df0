"""One host device per core (mdjax.devices): the split over devices changes no number."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mdjax import devices
from mdjax.example import write_example
from mdjax.generative import balanced_chunk

ROOT = Path(__file__).resolve().parents[1]


def test_balanced_chunk_is_the_least_padding_among_one_or_one_more_chunk():
    for num in range(1, 60):
        for size in (1, 2, 3, 8, 16):
            for mult in (1, 2, 4):
                if size % mult:
                    continue
                c = balanced_chunk(num, size, mult)
                assert 1 <= c <= size and c % mult == 0
                first = math.ceil(num / size)
                # brute force: every chunk size allowed, with ceil(num / c) in {first, first + 1}
                options = [x for x in range(mult, size + 1, mult) if math.ceil(num / x) in (first, first + 1)]
                waste = {x: math.ceil(num / x) * x - num for x in options}
                assert waste[c] == min(waste.values())


def test_bad_device_count_is_named(monkeypatch):
    monkeypatch.setenv(devices.ENV, "two")
    with pytest.raises(ValueError, match=devices.ENV):
        devices.requested_devices()
    monkeypatch.setenv(devices.ENV, "0")
    with pytest.raises(ValueError, match=devices.ENV):
        devices.requested_devices()


def test_flags_already_naming_a_count_are_left_alone(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    assert devices.configure_host_devices() is None
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"


def test_children_get_one_device():
    code = "import mdjax, jax; print(len(jax.devices()))"
    env = {**os.environ, devices.ENV: "2"}
    env.pop("XLA_FLAGS", None)
    two = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert two.stdout.strip() == "2", two.stderr
    saved = dict(os.environ)
    try:
        os.environ.update(env)
        os.environ["XLA_FLAGS"] = "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=2"
        with devices.one_device_children():
            one = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
            assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"
        assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=2"
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert one.stdout.strip() == "1", one.stderr


_SCRIPT = """
import json, sys
import mdjax, jax
from mdjax import GenConfig, evaluate_gen, load_worlds, read_tasks
data = sys.argv[1]
tasks = read_tasks(data + "/tasks.jsonl")
worlds, ids, _ = load_worlds(data + "/worlds.npz")
out = {"devices": len(jax.devices())}
for name, cfg in (("exact", GenConfig(task_batch=2, ks=(1, 2, 4))),
                  ("grid_class", GenConfig(task_batch=2, ks=(1, 2, 4), chamfer="grid", d_target="class"))):
    rep = evaluate_gen(tasks, worlds, task_ids=ids, config=cfg, progress=False)
    out[name] = rep
print(json.dumps(out, sort_keys=True, default=str))
"""


def _reports(data, n):
    env = {**os.environ, devices.ENV: str(n), "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(data)], env=env, capture_output=True, text=True,
                       cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_two_devices_give_the_one_device_report(tmp_path):
    """Tasks split over two host devices (5 tasks in chunks of 2: a padded last chunk; exact and grid
    Chamfer; d_target class, so both placement calls) against the same runs on one device: the same
    reports, number for number."""
    data = tmp_path / "data"
    write_example(data, num_tasks=5, num_worlds=4, seed=5, density=20.0)
    one, two = _reports(data, 1), _reports(data, 2)
    assert (one.pop("devices"), two.pop("devices")) == (1, 2)
    for name in ("exact", "grid_class"):
        assert one[name].pop("run")["host_devices"] == 1
        assert two[name].pop("run")["host_devices"] == 2
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
