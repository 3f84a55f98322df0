"""The command line's persistent compilation cache: on by default, named or off on request."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mdjax import compile_cache
from mdjax.example import write_example

ROOT = Path(__file__).resolve().parents[1]


def _gen(data, out, *extra, env=None):
    cmd = [sys.executable, "-m", "mdjax.cli", *extra, "eval", "gen", "--tasks", str(data / "tasks.jsonl"),
           "--worlds", str(data / "worlds.npz"), "--out", str(out), "--no-progress", "--chamfer", "none"]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600, env=env)


def test_off_and_unwritable(tmp_path):
    assert compile_cache.configure("off") is None
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="--compile-cache"):
        compile_cache.configure(str(blocker / "sub"))


def test_a_named_cache_fills_and_a_second_run_gives_the_same_report(tmp_path):
    data = tmp_path / "data"
    write_example(data, num_tasks=2, num_worlds=3, seed=2)
    cache = tmp_path / "cache"
    first = _gen(data, tmp_path / "a.json", "--compile-cache", str(cache))
    assert first.returncode == 0, first.stderr
    entries = [p for p in cache.rglob("*") if p.is_file()]
    assert entries, "no compiled kernel was stored"
    env = {**os.environ, compile_cache.ENV: str(cache)}
    second = _gen(data, tmp_path / "b.json", env=env)
    assert second.returncode == 0, second.stderr
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for r in (a, b):
        r.pop("provenance", None)
    assert a == b
    off = tmp_path / "off-cache"
    third = _gen(data, tmp_path / "c.json", "--compile-cache", "off", env={**os.environ, "XDG_CACHE_HOME": str(off)})
    assert third.returncode == 0, third.stderr
    assert not off.exists()  # 'off': nothing written to the default place either


def test_bad_cache_dir_is_a_usage_error(tmp_path):
    data = tmp_path / "data"
    write_example(data, num_tasks=1, num_worlds=2, seed=2)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _gen(data, tmp_path / "a.json", "--compile-cache", str(blocker / "sub"))
    assert r.returncode == 2 and "--compile-cache" in r.stderr
    assert not (tmp_path / "a.json").exists()
