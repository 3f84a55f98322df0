"""``mdjax perceive``: the staged perception runner from the command line.

Today's stages: ``outpaint`` reads each query's already generated images
(``extra.images``: ``.npy``/``.npz`` ``u8[N H W 3]``; FLUX.1-Fill is not wired
in yet) and optional observed depth (``extra.reference_depth``: ``.npy``
``f32[H W]`` in the images' pixel grid, 0 outside the observed crop);
``segment`` (SegFormer from ``MODELS/segment``), ``depth`` (DepthPro from
``MODELS/depth``) and ``lift`` (the geometry chain). The gate (Qwen2.5-VL)
is not wired in yet: every query is accepted.

Queries file: a JSON list of objects with ``id``, ``object``, ``room``,
``num_samples`` and ``extra`` (``images``, ``intrinsics`` ``[fx, fy, cx, cy]``
of the images, optional ``reference_depth``); relative paths are relative to
the queries file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mdjax.validate import fail


class ProvidedImages:
    """Runner backend ``outpaint`` that reads pre-generated images from disk."""

    name = "outpaint"

    def __init__(self, root: Path):
        self.root = Path(root)

    def config(self) -> dict:
        return {"source": "provided"}

    def load(self) -> None:
        pass

    def release(self) -> None:
        pass

    def _read(self, q, key):
        p = q.extra.get(key)
        if p is None:
            return None
        path = (self.root / p) if not Path(p).is_absolute() else Path(p)
        if not path.is_file():
            fail(f"query[{q.id}].extra.{key}", "an existing .npy/.npz file", str(path))
        arr = np.load(path, allow_pickle=False)
        if hasattr(arr, "files"):
            with arr:
                arr = arr[arr.files[0]]
        return arr

    def run(self, q, inputs):
        images = self._read(q, "images")
        if images is None:
            fail(f"query[{q.id}].extra.images", "a path to u8[N H W 3] images", None)
        if images.ndim != 4 or images.shape[0] != q.num_samples:
            fail(f"query[{q.id}].extra.images", f"u8[{q.num_samples} H W 3] (num_samples images)", f"shape {images.shape}")
        out = {"images": images}
        ref = self._read(q, "reference_depth")
        if ref is not None:
            out["reference"] = ref.astype(np.float32)
        return out


def perceive(queries: Path, models: Path, out: Path, stride: int = 4, voxel: float = 0.05, progress: bool = True):
    """Runs outpaint (provided) -> segment -> depth -> lift over a shard of queries."""
    from perception.chain import LiftSettings
    from perception.depth import DepthProEstimator
    from perception.runner import LiftStage, Query, run_shard
    from perception.segment import SegFormerSegmenter
    from perception import _hf

    queries, models = Path(queries), Path(models)
    if not queries.is_file():
        fail("--queries", "an existing JSON file", str(queries))
    try:
        items = json.loads(queries.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"--queries: {queries} is not valid JSON ({e})") from None
    if not isinstance(items, list) or not items:
        fail("--queries", "a non-empty JSON list of queries", type(items).__name__)
    qs = [Query.from_dict(d) for d in items]
    for stage in ("segment", "depth"):
        _hf.check_model_dir(models / stage, field=f"--models/{stage}")
    settings = LiftSettings(pixel_stride=stride, voxel_size=voxel)
    stages = [ProvidedImages(queries.parent), SegFormerSegmenter(models / "segment"),
              DepthProEstimator(models / "depth"), LiftStage(settings)]
    return run_shard(qs, out, stages, settings={"queries": str(queries.name)}, progress=progress)


def register(app, eval_app) -> None:
    """Adds ``mdjax perceive`` to the typer app."""
    import typer

    @app.command("perceive")
    def _perceive(queries: Path = typer.Option(..., "--queries", help="JSON list of queries"),
                  models: Path = typer.Option(..., "--models", help="folder with segment/ and depth/ checkpoints"),
                  out: Path = typer.Option(..., "--out", help="shard output folder (resumable)"),
                  stride: int = typer.Option(4, help="pixel stride of the lifting"),
                  voxel: float = typer.Option(0.05, help="voxel size in metres"),
                  progress: bool = typer.Option(True, help="show progress bars")):
        """Doorway crops -> sampled worlds (segment, depth, lift; resumable shards)."""
        try:
            m = perceive(queries, models, out, stride=stride, voxel=voxel, progress=progress)
        except (ValueError, ImportError) as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(2)
        done = sum(1 for q in m["queries"].values() if q["status"] == "complete")
        typer.echo(f"{done}/{len(m['queries'])} queries complete in {out}")
