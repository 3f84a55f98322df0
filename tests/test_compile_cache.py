"""The command line's persistent compilation cache: on by default, named or off on request."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mdjax import compile_cache
from mdjax.cli import app
from mdjax.example import write_example

ROOT = Path(__file__).resolve().parents[1]


def _args(data, out):
    return ["eval", "gen", "--tasks", str(data / "tasks.jsonl"), "--worlds", str(data / "worlds.npz"), "--out",
            str(out), "--no-progress", "--chamfer", "none"]


def test_off_and_unwritable(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home-cache"))
    assert compile_cache.configure("off") is None
    assert not (tmp_path / "home-cache").exists()  # 'off': nothing made in the default place
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="--compile-cache"):
        compile_cache.configure(str(blocker / "sub"))
    data = tmp_path / "data"
    write_example(data, num_tasks=1, num_worlds=2, seed=2)
    r = CliRunner().invoke(app, ["--compile-cache", str(blocker / "sub"), *_args(data, tmp_path / "a.json")])
    assert r.exit_code == 2 and "--compile-cache" in r.output
    assert not (tmp_path / "a.json").exists()


def test_a_named_cache_fills_and_a_second_process_gives_the_same_report(tmp_path):
    data = tmp_path / "data"
    write_example(data, num_tasks=2, num_worlds=3, seed=2)
    cache = tmp_path / "cache"
    base = [sys.executable, "-m", "mdjax.cli"]
    first = subprocess.run(base + ["--compile-cache", str(cache), *_args(data, tmp_path / "a.json")],
                           capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert first.returncode == 0, first.stderr
    entries = {p.name for p in cache.rglob("*") if p.is_file()}
    assert entries, "no compiled kernel was stored"
    env = {**os.environ, compile_cache.ENV: str(cache)}  # the same cache named by the environment
    second = subprocess.run(base + _args(data, tmp_path / "b.json"), capture_output=True, text=True, cwd=ROOT,
                            timeout=600, env=env)
    assert second.returncode == 0, second.stderr
    assert entries <= {p.name for p in cache.rglob("*") if p.is_file()}  # the same programs, read back
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for r in (a, b):
        r.pop("provenance", None)
    assert a == b


def test_reproduce_uses_the_command_line_cache(tmp_path):
    """``mdjax reproduce`` stores its kernels in the command line's default cache (``$XDG_CACHE_HOME/mdjax/jax``),
    so a run in another OUT loads them, not in a cache of its own run directory."""
    cache, out = tmp_path / "xdg" / "mdjax" / "jax", tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != compile_cache.ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    r = subprocess.run([sys.executable, "-m", "mdjax.cli", "reproduce", "--out", str(out), "--contexts", "1",
                        "--samples", "2", "--methods", "room_prior", "--no-plan", "--no-gate", "--no-progress",
                        "--workers", "1"], capture_output=True, text=True, cwd=ROOT, timeout=900, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert any(p.is_file() for p in cache.rglob("*")), "no compiled kernel was stored in the named cache"
    assert not (out / "state" / "jax_cache").exists()
