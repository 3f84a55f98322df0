"""Reproduce's worker processes never outlive the run (mdjax.reproduce.workers): a killed parent's workers
end themselves, and a stopping parent terminates its workers instead of waiting for their sources."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (an exited child nobody has reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _wait_gone(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.2)
    return not _alive(pid)


PARENT = r"""
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from mdjax.reproduce.workers import _exit_with_parent

if __name__ == "__main__":
    pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), initializer=_exit_with_parent)
    pid = pool.submit(os.getpid).result()
    pool.submit(time.sleep, 120)
    print(pid, flush=True)
    time.sleep(120)
"""


def test_workers_end_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    pid = None
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        time.sleep(0.5)
        assert _alive(pid), "the worker ended while its parent was alive"
        parent.send_signal(signal.SIGKILL)    # no cleanup at all in the parent
        parent.wait(timeout=10)
        assert _wait_gone(pid, 20), f"worker {pid} outlived its killed parent"
    finally:
        parent.kill()
        if pid is not None and _alive(pid):   # a failed run leaves no orphan behind
            os.kill(pid, signal.SIGKILL)


def test_stop_workers_terminates_running_sources():
    from mdjax.reproduce.workers import _stop_workers

    pool = ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn"))
    pids = {pool.submit(os.getpid).result() for _ in range(4)}
    futures = [pool.submit(time.sleep, 120) for _ in range(3)]
    time.sleep(0.5)
    t0 = time.monotonic()
    _stop_workers(pool)
    assert all(_wait_gone(p, 20) for p in pids), "a worker kept running its source"
    assert time.monotonic() - t0 < 20
    assert futures[-1].cancelled() or futures[-1].done()
    pool.shutdown(wait=True)   # what the `with` block does next: returns at once
