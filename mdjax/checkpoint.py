"""Chunk checkpoints for long sweeps (orbax), locked and fingerprinted.

A run directory is identified by a :class:`mdjax.runlock.Fingerprint` of its
inputs and settings (every byte of the worlds, the parsed tasks and their GT
clouds, every setting that changes a number, the source code of the
registered metrics and of mdjax itself), written to ``DIR/fingerprint.json``;
a directory made by a different run is refused, naming the components that
differ. While a run is going it holds an exclusive lock on ``DIR/.lock``, so
a second process on the same directory is refused with the holder's pid.

After every finished chunk the accumulated per-sample statistics are saved
as orbax step ``tasks_done`` (orbax writes into a temporary directory and
renames it, so an interrupted save never leaves a readable half-step). A
rerun restores the latest step and continues with the next task: no task
is lost or computed twice, whatever chunk size the rerun uses.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np

from mdjax.runlock import Fingerprint, RunLock, check_fingerprint


def gen_fingerprint(tasks: Sequence, points, cfg, metrics: Sequence, *, vocab=None,
                    gt_size: int | None = None, presorted: bool = False) -> Fingerprint:
    """The fingerprint of a generative evaluation (see the module docstring).

    Components: ``worlds`` (every byte of the evaluated points), ``tasks``
    (the parsed tasks, GT boxes at full precision), ``gt_points:<id>`` (every
    byte of each GT cloud), ``config`` (the :class:`GenConfig`, GT padding,
    presorting, the vocabulary; not the chunk size: steps count tasks done), ``metric:<name>`` (each
    registered metric's settings and the source of its function), ``code``.
    """
    from mdjax.runlock import code_version, hash_source

    fp = Fingerprint()
    fp.add_array("worlds", np.asarray(points))
    fp.add_json("tasks", [t.to_json() | {"label": int(t.label)} for t in tasks])
    for t in tasks:
        if t.gt_points is not None:
            fp.add_array(f"gt_points:{t.task_id}", t.gt_points)
    fp.add_json("config", {"gen": dataclasses.asdict(cfg), "gt_size": gt_size,
                           "presorted": bool(presorted),
                           "vocab": None if vocab is None else list(getattr(vocab, "names", []))})
    for m in metrics:
        fields = {f.name: getattr(m, f.name) for f in dataclasses.fields(m) if f.name != "fn"}
        fp.add_json(f"metric:{m.name}", {"fields": fields, "source": hash_source(m.fn)})
    fp.add("code", code_version())
    return fp


class ChunkCheckpoint:
    """Per-chunk statistics under ``directory``; refuses a directory of another run or in use."""

    def __init__(self, directory, fingerprint: Fingerprint, *, field: str = "--checkpoint"):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.dir = Path(directory).absolute()
        self.lock = RunLock(self.dir, field=field)
        try:
            check_fingerprint(self.dir, fingerprint, field=field)
            opts = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
            self.manager = ocp.CheckpointManager(self.dir / "steps", options=opts)
        except BaseException:
            self.lock.release()
            raise

    def restore(self, like: dict):
        """``(tasks_done, state)`` from the latest step, or None."""
        step = self.manager.latest_step()
        if step is None:
            return None
        restored = self.manager.restore(step, args=self._ocp.args.StandardRestore(
            {k: np.asarray(v) for k, v in like.items()}))
        return int(step), {k: np.array(restored[k]) for k in like}

    def save(self, tasks_done: int, state: dict) -> None:
        self.manager.save(tasks_done, args=self._ocp.args.StandardSave({k: np.asarray(v) for k, v in state.items()}))
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.close()
        self.lock.release()
