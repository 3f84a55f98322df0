"""Shared test helpers: seeded worlds, the shared real-data directory, tolerances."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# pytest-xdist already runs one test process per core: one JAX host device each (mdjax.devices), and
# the same for the command-line processes the tests start; tests/test_devices.py asks for two.
os.environ.setdefault("MDJAX_CPU_DEVICES", "1")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

#: float32 tolerances (absolute, metres) for distances computed two ways.
F32_ATOL = 1e-5
F32_RTOL = 1e-5

try:  # hypothesis profiles: CI explores a bit less per property than local runs
    from hypothesis import HealthCheck, settings

    settings.register_profile("default", max_examples=25, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile("default")
except ImportError:  # pragma: no cover
    pass


def shared_data(*parts: str) -> Path:
    """Path under ../shared/data; skips the test with a reason when missing."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not found: {path} (see ../shared/data/README.md)")
    return path


def random_world(rng: np.random.Generator, m: int, *, n_valid: int | None = None, labels=(0, 11),
                 extent: float = 5.0) -> np.ndarray:
    """A ``[m 4]`` world: ``n_valid`` random points with labels drawn from ``labels``, rest padding."""
    n_valid = m if n_valid is None else n_valid
    w = np.zeros((m, 4), np.float32)
    w[:, 3] = -1
    w[:n_valid, :3] = rng.uniform(0, extent, (n_valid, 3))
    w[:n_valid, 3] = rng.choice(labels, n_valid)
    return w


def blob(rng: np.random.Generator, centre, size, count: int, label: int) -> np.ndarray:
    """``[count 4]`` points uniform in a box of half-size ``size`` about ``centre``."""
    c, s = np.asarray(centre, np.float32), np.asarray(size, np.float32)
    xyz = rng.uniform(c - s, c + s, (count, 3)).astype(np.float32)
    return np.concatenate([xyz, np.full((count, 1), label, np.float32)], axis=1)


#: memory maps of an xdist worker above which compiled executables are dropped after a test module.
MAX_WORKER_MAPS = 30000


@pytest.fixture(autouse=True, scope="module")
def _bounded_memory_maps():
    """A long-lived xdist worker accumulates XLA:CPU executables (each with its own code mappings) over
    hundreds of tests, and the kernel's limit is 65 530 maps per process: a session-11 rehearsal lost a
    worker in test_readme (cause not confirmed). After a module, past :data:`MAX_WORKER_MAPS` maps, the
    executables are dropped by ``mdjax.reproduce.generation.drop_compiled`` (results unchanged)."""
    yield
    try:
        with open("/proc/self/maps") as f:
            maps = sum(1 for _ in f)
    except OSError:
        return
    if maps > MAX_WORKER_MAPS:
        from mdjax.reproduce.generation import drop_compiled

        drop_compiled(force=True)
