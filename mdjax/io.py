"""Files: atomic writes, the worlds ``.npz`` contract, JSON results.

Worlds ``.npz`` (issue 2 §6): ``points`` f32[T N M 4] with ``task_ids`` [T]
(strings), or ``points`` f32[N M 4] for one task (``task_ids`` optional, one
entry); optional ``visible`` f32[V 4] (the observed cloud, fused on load when
asked). Every write goes to a temporary file in the target directory and is
renamed into place, so a reader never sees a half-written file; the file
gets the mode a plain ``open(path, "w")`` would (``0666`` less the umask),
not ``mkstemp``'s private ``0600``.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np

from mdjax import validate
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process umask: from ``/proc/self/status`` where available (no race), else by setting
    and restoring it under a lock."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yields a temporary path beside ``path``; renames it over ``path`` on success.

    The renamed file has mode ``0666 & ~umask`` (like any newly created file).
    """
    path = Path(path)
    if path.is_dir():
        validate.fail("output", "a file path", f"an existing directory {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix or path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        if os.path.exists(tmp):
            os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj) -> None:
    """Atomic JSON write; non-finite floats must already be ``None``."""
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def save_worlds(path: str | os.PathLike, worlds: Worlds | np.ndarray, *, task_ids: Sequence[str] | None = None,
                visible=None) -> None:
    """Writes a worlds ``.npz`` atomically (see module docstring)."""
    pts = np.asarray(worlds.points if isinstance(worlds, Worlds) else worlds, np.float32)
    arrays = {"points": pts}
    if task_ids is not None:
        ids = np.asarray([str(t) for t in task_ids])
        expected = pts.shape[0] if pts.ndim == 4 else 1
        if ids.shape != (expected,):
            validate.fail("task_ids", f"{expected} ids (one per task)", len(ids))
        arrays["task_ids"] = ids
    if visible is not None:
        arrays["visible"] = np.asarray(visible, np.float32)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_worlds(path: str | os.PathLike, *, vocab: Vocabulary = DEFAULT_VOCAB, fuse_visible: bool = False):
    """Reads a worlds ``.npz``.

    Returns:
      ``(worlds, task_ids, visible)``: ``worlds.points`` is always
      ``[T N M 4]`` (a one-task file gets T = 1); ``task_ids`` a list of T
      strings or None when the file has none; ``visible`` ``[V 4]`` or None.
    """
    path = Path(path)
    if not path.is_file():
        validate.fail("worlds", "an existing .npz file", str(path))
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            validate.fail("worlds", "an .npz archive with a 'points' array (np.savez)",
                          f"a plain .npy array of shape {getattr(loaded, 'shape', '?')} in {path}")
        with loaded as z:
            files = set(z.files)
            if "points" not in files:
                validate.fail("worlds", "an npz with a 'points' array", f"keys {sorted(files)} in {path}")
            points = z["points"]
            ids = z["task_ids"] if "task_ids" in files else None
            visible = z["visible"] if "visible" in files else None
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ValueError(f"worlds: {path} is truncated or not an npz file ({e})") from None
    except ValueError as e:
        if str(e).startswith("worlds"):
            raise
        raise ValueError(f"worlds: {path} is corrupt ({e})") from None
    points = validate.as_points(points, field="worlds.points", ranks=(3, 4), vocab=vocab)
    if points.ndim == 3:
        points = points[None]
    task_ids = None
    if ids is not None:
        ids = np.atleast_1d(ids)
        if ids.shape != (points.shape[0],):
            validate.fail("worlds.task_ids", f"{points.shape[0]} ids (one per task)", f"shape {ids.shape}")
        task_ids = [str(t) for t in ids]
    if visible is not None:
        visible = validate.as_points(visible, field="worlds.visible", ranks=(2,), vocab=vocab)
    worlds = Worlds.from_numpy(points, vocab=vocab)
    if fuse_visible and visible is not None:
        worlds = worlds.fuse(visible)
    return worlds, task_ids, visible
