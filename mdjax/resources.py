"""Memory guards: what a computation will need, checked against what the machine has, before it runs.

:func:`available_memory` is the smallest of ``MemAvailable`` (``/proc/meminfo``),
the cgroup limit less its usage (containers), and ``MDJAX_MEMORY_LIMIT``
(bytes; an explicit cap, e.g. to share a machine). Each estimate below is
the peak working memory of one jitted call, calibrated on XLA:CPU with a
safety margin (measured: ``eval gen`` on one task of N = 16 × M = 262 144
points, 67 MB of input, peaks at ~0.8 GB above the process baseline, i.e.
~12 bytes of working memory per input byte; the estimate uses 16).
:func:`require` turns an estimate above the budget into a one-line error
naming the field, the estimate and the limit.
"""

from __future__ import annotations

import os
from pathlib import Path

from mdjax import validate

#: Fraction of the available memory a single call may plan to use.
BUDGET_FRACTION = 0.8
#: Working bytes per input byte of an ``eval gen`` chunk (see the module docstring).
GEN_FACTOR = 16


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_available() -> int | None:
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit == "max":
            return None
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        return max(int(limit) - used, 0)
    except (OSError, ValueError):
        return None


def available_memory() -> int:
    """Bytes this process may still allocate (see the module docstring)."""
    values = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    env = os.environ.get("MDJAX_MEMORY_LIMIT")
    if env:
        try:
            values.append(int(float(env)))
        except ValueError:
            validate.fail("MDJAX_MEMORY_LIMIT", "a number of bytes", env)
    if not values:
        return 1 << 62
    return min(values)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity set where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def budget() -> int:
    """Bytes one call may plan to use: :data:`BUDGET_FRACTION` of :func:`available_memory`."""
    return int(available_memory() * BUDGET_FRACTION)


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def require(need: float, *, field: str, what: str, hint: str = "") -> None:
    """Refuses (``ValueError`` naming ``field``) when ``need`` bytes exceed :func:`budget`."""
    have = budget()
    if need > have:
        validate.fail(field, f"{what} that fits in memory (at most {fmt_bytes(have)} available)",
                      f"an estimated {fmt_bytes(need)}" + (f"; {hint}" if hint else ""))


def gen_task_bytes(num_worlds: int, num_points: int, gt_points: int = 0) -> int:
    """Peak working bytes of one task of an ``eval gen`` chunk (points and its GT cloud)."""
    return GEN_FACTOR * 16 * (int(num_worlds) * int(num_points) + int(gt_points))


def fit_gen_chunk(requested: int, num_worlds: int, num_points: int, gt_points: int = 0, *, multiple: int = 1,
                  field: str = "task_batch") -> int:
    """The largest chunk (≤ ``requested``, a multiple of ``multiple``) whose estimate fits the budget.

    Raises ``ValueError`` when even ``multiple`` tasks do not fit.
    """
    per = gen_task_bytes(num_worlds, num_points, gt_points)
    fit = budget() // max(per, 1)
    size = min(int(requested), int(fit) // multiple * multiple)
    if size < multiple:
        validate.fail("worlds", f"a chunk of {multiple} task(s) that fits in memory "
                      f"(at most {fmt_bytes(budget())} available)",
                      f"N = {num_worlds} worlds x M = {num_points} points need an estimated "
                      f"{fmt_bytes(per * multiple)}; use fewer or smaller worlds, or free memory")
    return max(size, multiple)


def grid_cells_limit(bytes_per_cell: float) -> int:
    """The most grid cells whose ``bytes_per_cell`` fit the budget."""
    return int(budget() // max(bytes_per_cell, 1e-9))


def ceil_div(a: int, b: int) -> int:
    return -(-int(a) // int(b))

