"""Run directories: an exclusive lock, input fingerprints, and output-path checks.

Three things every resumable command (``eval gen --checkpoint``, ``perceive``,
``reproduce``) needs:

* :class:`RunLock` — an exclusive ``fcntl.flock`` on ``DIR/.lock`` held for
  the life of the process (the kernel drops it when the process dies, so a
  killed run never leaves a stale lock). A second process on the same
  directory is refused with the holder's pid.
* :class:`Fingerprint` — named components, each a SHA-256 of *every byte*
  of what it covers (arrays, whole files read in 1 MiB blocks, JSON settings,
  source code of functions). :func:`check_fingerprint` stores them as
  ``fingerprint.json`` on the first run and, on a resume, refuses a directory
  whose components differ, naming each one that differs.
* :func:`check_output_file` / :func:`check_run_dir` — output and checkpoint
  paths checked before any work: not an existing directory (resp. file), a
  writable parent, not the same file as an input.

Every refusal is a ``ValueError`` naming the field (see :mod:`mdjax.validate`).
"""

from __future__ import annotations

import errno
import hashlib
import inspect
import json
import os
import weakref
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from mdjax import validate

LOCK_NAME = ".lock"
FINGERPRINT_NAME = "fingerprint.json"
_BLOCK = 1 << 20


# -- hashing ------------------------------------------------------------------------


def hash_array(arr) -> str:
    """SHA-256 of an array's dtype, shape and every byte (C order)."""
    a = np.ascontiguousarray(np.asarray(arr))
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    flat = a.reshape(-1).view(np.uint8) if a.size else np.zeros(0, np.uint8)
    for lo in range(0, flat.size, _BLOCK):
        h.update(flat[lo: lo + _BLOCK].tobytes())
    return h.hexdigest()


def hash_file(path) -> str:
    """SHA-256 of every byte of a file, streamed in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(_BLOCK):
            h.update(block)
    return h.hexdigest()


#: Files above this size are fingerprinted by size, mtime and their first and last MiB (model weights).
TREE_FULL_LIMIT = 64 << 20


def hash_tree(root) -> str:
    """SHA-256 over a folder: each file's relative path and every byte (files above
    :data:`TREE_FULL_LIMIT`, e.g. model weights: their size, mtime and first and last MiB)."""
    root = Path(root)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        st = f.stat()
        h.update(f"{f.relative_to(root)}\0{st.st_size}\0".encode())
        if st.st_size <= TREE_FULL_LIMIT:
            h.update(hash_file(f).encode())
        else:
            with open(f, "rb") as fh:
                h.update(fh.read(_BLOCK))
                fh.seek(-_BLOCK, os.SEEK_END)
                h.update(fh.read(_BLOCK))
            h.update(str(st.st_mtime_ns).encode())
    return h.hexdigest()


def hash_json(obj) -> str:
    """SHA-256 of a canonical JSON dump (sorted keys; unknown types via ``str``)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def hash_source(obj) -> str:
    """SHA-256 of a function's (or class's) source code; its qualified name when no source is available."""
    fn = getattr(obj, "__wrapped__", obj)
    try:
        text = inspect.getsource(fn)
    except (OSError, TypeError):
        text = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
    return hashlib.sha256(text.encode()).hexdigest()


def code_version(*modules: str) -> str:
    """A digest of the source of ``modules`` (a package: all its ``*.py`` files) and the mdjax version.

    Default: the kernels (``mdjax_kernels``) and the mdjax modules that compute
    a generative evaluation's numbers (:data:`GEN_CODE`).
    """
    import importlib

    import mdjax

    h = hashlib.sha256(str(getattr(mdjax, "__version__", "0")).encode())
    for name in modules or GEN_CODE:
        try:
            mod = importlib.import_module(name)
        except ImportError:
            h.update(f"missing {name}".encode())
            continue
        paths = getattr(mod, "__path__", None)
        files = ([f for p in paths for f in sorted(Path(p).rglob("*.py"))] if paths is not None
                 else [Path(mod.__file__)])
        for f in files:
            h.update(f"{name}:{f.name}".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


#: Modules whose code changes a generative evaluation's numbers.
GEN_CODE = ("mdjax_kernels", "mdjax.generative", "mdjax.registry", "mdjax.bounds", "mdjax.worlds", "mdjax.vocab",
            "mdjax.tasks", "mdjax.validate")


class Fingerprint:
    """Named digests of everything that changes a run's numbers.

    ``add_array``, ``add_file``, ``add_json`` and ``add_source`` each store one
    component; :meth:`digest` is the SHA-256 of all of them.
    """

    def __init__(self):
        self.components: dict[str, str] = {}

    def add(self, name: str, digest: str) -> "Fingerprint":
        self.components[name] = digest
        return self

    def add_array(self, name: str, arr) -> "Fingerprint":
        return self.add(name, hash_array(arr))

    def add_file(self, name: str, path) -> "Fingerprint":
        return self.add(name, hash_file(path))

    def add_json(self, name: str, obj) -> "Fingerprint":
        return self.add(name, hash_json(obj))

    def add_source(self, name: str, obj) -> "Fingerprint":
        return self.add(name, hash_source(obj))

    def digest(self) -> str:
        return hash_json(self.components)

    def to_json(self) -> dict:
        return {"digest": self.digest(), "components": dict(sorted(self.components.items()))}


def differing(old: Mapping[str, str], new: Mapping[str, str]) -> list[str]:
    """Names of the components that differ (or exist on one side only), sorted."""
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def check_fingerprint(directory, fp: Fingerprint, *, field: str = "checkpoint") -> None:
    """Writes ``DIR/fingerprint.json`` on the first run; refuses a directory made with other inputs.

    Raises:
      ValueError: naming every component that differs (``worlds``, ``tasks``,
        ``config``, ``metric:<name>``...), or when the directory holds an
        unreadable or old-format fingerprint.
    """
    from mdjax.io import atomic_write_text

    directory = Path(directory)
    path = directory / FINGERPRINT_NAME
    if path.exists():
        try:
            old = json.loads(path.read_text())["components"]
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            validate.fail(field, f"a directory made by this run (a readable {FINGERPRINT_NAME})",
                          f"{path} unreadable; use a new directory")
        diff = differing(old, fp.components)
        if diff:
            validate.fail(field, f"a directory made with the same inputs and settings ({directory})",
                          f"a run whose {', '.join(diff)} differ; use a new directory to run these inputs")
        return
    legacy = directory / "fingerprint.txt"
    if legacy.exists():
        validate.fail(field, "a directory made by this version (whole-input fingerprint)",
                      f"{legacy} from an older version that sampled the worlds; use a new directory")
    atomic_write_text(path, json.dumps(fp.to_json(), indent=2) + "\n")


# -- the lock -----------------------------------------------------------------------


_HELD: dict = {}


class RunLock:
    """Exclusive, non-blocking ``flock`` on ``DIR/.lock``; the file records the holder's pid.

    Use as a context manager or call :meth:`release`. The lock is tied to the
    open file description, so it is released when the process exits or dies.
    A lock this same process still holds from an earlier call that did not
    finish (an exception left its object alive in a traceback) is taken over.
    """

    def __init__(self, directory, *, field: str = "run directory"):
        import fcntl

        self.dir = Path(directory)
        self.path = self.dir / LOCK_NAME
        self._fh = None
        check_run_dir(self.dir, field=field)
        self.dir.mkdir(parents=True, exist_ok=True)
        key = str(self.path.resolve())
        stale = _HELD.get(key)
        if stale is not None and stale() is not None:
            stale().release()  # ours, from an unfinished earlier call in this process
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            fh.close()
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                validate.fail(field, f"a directory no other process is using ({self.dir})",
                              f"locked by pid {holder} (wait for it to finish, or use another directory)")
            raise
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self._fh = fh
        _HELD[key] = weakref.ref(self)

    def release(self) -> None:
        if self._fh is not None:
            import fcntl

            fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self):
        self.release()


def holder_pid(directory) -> int | None:
    """The pid recorded in ``DIR/.lock`` (whether or not it still holds the lock)."""
    try:
        return int((Path(directory) / LOCK_NAME).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


# -- output paths -------------------------------------------------------------------


def _writable_dir(d: Path) -> Path:
    """The nearest existing ancestor of ``d`` (the one a mkdir would start from)."""
    d = d.absolute()
    while not d.exists():
        d = d.parent
    return d


def check_output_file(path, *, field: str = "--out", inputs: Iterable = ()) -> Path:
    """Checks, before any work, that ``path`` can be written as a file.

    Refuses: an existing directory, a path whose nearest existing ancestor is
    a file or not writable, and the same file as one of ``inputs``.
    """
    path = Path(path)
    if path.is_dir():
        validate.fail(field, "a file path", f"an existing directory {path}")
    anc = _writable_dir(path.parent)
    if not anc.is_dir():
        validate.fail(field, "a path under a directory", f"{path} (its ancestor {anc} is a file)")
    if not os.access(anc, os.W_OK | os.X_OK):
        validate.fail(field, "a writable location", f"{path} ({anc} is not writable)")
    if path.exists() and not os.access(path, os.W_OK):
        validate.fail(field, "a writable file", f"{path} (read-only)")
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        if inp.exists() and path.exists() and os.path.samefile(inp, path):
            validate.fail(field, "a path different from every input", f"{path} (also given as input {inp})")
        if path.absolute() == inp.absolute():
            validate.fail(field, "a path different from every input", f"{path} (also given as input {inp})")
    return path


def check_run_dir(path, *, field: str = "--checkpoint") -> Path:
    """Checks, before any work, that ``path`` is (or can be created as) a writable directory."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        validate.fail(field, "a directory", f"an existing file {path}")
    anc = _writable_dir(path)
    if not anc.is_dir():
        validate.fail(field, "a path under a directory", f"{path} (its ancestor {anc} is a file)")
    if not os.access(anc, os.W_OK | os.X_OK):
        validate.fail(field, "a writable directory", f"{path} ({anc} is not writable)")
    return path
