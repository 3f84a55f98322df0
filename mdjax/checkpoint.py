"""Chunk checkpoints for long sweeps (orbax).

A run is identified by a fingerprint of its inputs and settings, written to
``DIR/fingerprint.txt``; a directory made by a different run is refused.
After every finished chunk the accumulated per-sample statistics are saved
as orbax step ``chunks_done`` (orbax writes into a temporary directory and
renames it, so an interrupted save never leaves a readable half-step). A
rerun restores the latest step and continues with the next chunk: no chunk
is lost or computed twice.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mdjax.io import atomic_write_text


class ChunkCheckpoint:
    def __init__(self, directory, fingerprint: str):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.dir = Path(directory).absolute()
        self.dir.mkdir(parents=True, exist_ok=True)
        fp_file = self.dir / "fingerprint.txt"
        if fp_file.exists():
            old = fp_file.read_text().strip()
            if old != fingerprint:
                raise ValueError(f"checkpoint_dir: {self.dir} holds a run with other inputs or settings "
                                 f"(fingerprint {old[:12]} != {fingerprint[:12]}); use a new directory")
        else:
            atomic_write_text(fp_file, fingerprint + "\n")
        opts = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
        self.manager = ocp.CheckpointManager(self.dir / "steps", options=opts)

    def restore(self, like: dict):
        """``(chunks_done, state)`` from the latest step, or None."""
        step = self.manager.latest_step()
        if step is None:
            return None
        restored = self.manager.restore(step, args=self._ocp.args.StandardRestore(
            {k: np.asarray(v) for k, v in like.items()}))
        return int(step), {k: np.array(restored[k]) for k in like}

    def save(self, chunks_done: int, state: dict) -> None:
        self.manager.save(chunks_done, args=self._ocp.args.StandardSave({k: np.asarray(v) for k, v in state.items()}))
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.close()
