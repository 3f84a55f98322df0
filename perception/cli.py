"""``mdjax perceive``: the staged perception runner from the command line (SPEC §6, issue 5 §4).

Stages, in order, each loaded once per shard and released before the next
(:func:`perception.runner.run_shard`; every stage output is written
atomically to ``OUT/<query id>/<stage>.npz``, so a killed run resumes where
it stopped):

``gate``
    Only when ``MODELS/gate`` exists: Qwen2.5-VL room posterior for the crop
    (``extra.crop``), score ``s = Σ_r p(r|c) π(o|r)``, accepted iff
    ``s >= --gamma`` (0.40) (:class:`perception.gate.QwenRoomGate`). A
    rejected query is recorded in the manifest (``status: "rejected"``) and
    not generated. *GT fallback* (the paper's "GT-present queries always
    kept"): a query with ``extra.gt_present: true`` is generated even when
    the VLM rejects it, with the prompt it would have had if accepted (most
    probable room, target, evidence). The manifest's ``gate`` records
    ``accept`` (kept for generation), ``vlm_accept`` (``s >= γ``),
    ``decision`` (``"accepted"``, ``"rejected"`` or ``"gt_fallback"``),
    ``gt_present``, ``score``, ``room``, ``prompt`` and ``evidence``.
    Without ``MODELS/gate`` every query is accepted.
``outpaint``
    When ``MODELS/outpaint`` exists: FLUX.1-Fill (:class:`perception.outpaint.FluxOutpainter`)
    widens ``extra.crop`` by ``--expand`` (500) px on each side in two
    stages, ``--steps`` (25) steps at ``--working-size`` (768), seed
    ``41 + 4k`` for sample k. Conditioning, first that applies:
    ``extra.prompt_embeds`` (an ``.npz`` with ``prompt_embeds`` and
    ``pooled_prompt_embeds``), ``--prompt-embeds`` (the same, for every
    query without its own), the gate's prompt, ``extra.prompt``. When every
    query comes with embeddings the pipeline is loaded without CLIP/T5 (and
    ``MODELS/outpaint`` need not hold them). ``extra.intrinsics`` are then
    the *crop's* ``[fx, fy, cx, cy]``: the outpainted canvas is the same
    camera widened by ``expand`` columns on each side, so the depth and lift
    stages get ``[fx, fy, cx + expand, cy]`` (the crop's own values are
    kept in ``extra.crop_intrinsics``). ``extra.reference_depth`` (optional,
    ``.npy`` ``f32[H W]`` in the crop's grid, 0 where unobserved) is padded
    to the canvas.

    Otherwise: the already generated images of ``extra.images``
    (``.npy``/``.npz`` ``u8[N H W 3]``, N = ``num_samples``), with
    ``extra.intrinsics`` of those images and optional
    ``extra.reference_depth`` in their grid (:class:`ProvidedImages`).
``segment``, ``depth``, ``lift``
    SegFormer (``MODELS/segment``), DepthPro (``MODELS/depth``), the
    geometry chain. ``OUT/<id>/lift.npz`` holds ``points`` f32[N M 4] (a
    worlds file: :func:`mdjax.io.load_worlds` reads it) in the query's
    floor frame, with ``rotation``/``translation`` (camera -> floor frame),
    ``floor_height`` and, with a reference depth, ``scale``/``shift``.

Manifest (``OUT/manifest.json``): the settings, their hash and every
stage's config; per query ``status``, ``seeds`` (41 + 4k), ``prompt`` (the
conditioning actually used by the outpainter; ``<embeddings FILE
sha256:…>`` for embeddings without text), ``gate`` (above) and
``timings_s`` per stage; ``load_s`` per stage. A shard directory made with
other settings (any option, model folder or stage) is refused with the
differing fields named.

Options beyond the stages: ``--cloud-voxel`` (0.05 m) is the edge of the
per-label voxel downsampling of each lifted cloud (``LiftSettings.voxel_size``;
0 turns it off) — not the occupancy voxel that ``--voxel`` means in ``eval
plan`` and ``collide``, which ``perceive`` does not build, so ``--voxel`` is
refused naming ``--cloud-voxel``. ``--stop-width EPS`` (with ``--stop-delta``
0.05, ``--stop-batch`` 1) stops each query's samples at the first N where
the anytime-valid betting confidence sequence of its detection indicator has
width <= EPS (:class:`perception.runner.StopRule`); the manifest's ``stop``
and ``lift.npz``'s ``stop_*`` record the N and the interval there.
``--ray auto|ADDRESS`` splits the queries into shards of ``--shard-size``
(1) in ``OUT/shard-NNNNN`` (indexed by ``OUT/shards.json``, which at the end
also holds every query's entry and its shard) and runs each as a Ray actor
call (:mod:`perception.distributed`; ``--ray-workers``, ``--ray-cpus``,
``--ray-gpus``, ``--ray-retries``); a directory made with ``--ray`` is
refused without it and the other way round.

Queries file: a JSON list of objects with ``id``, ``object``, ``room``,
``num_samples`` and ``extra`` (fields above); relative paths are relative
to the queries file. Every model folder is checked before anything loads:
a missing or incomplete one is an error naming the missing file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from mdjax.validate import fail

DEFAULTS = {"gamma": 0.40, "steps": 25, "working_size": 768, "expand": 500}


class ProvidedImages:
    """Runner backend ``outpaint`` that reads pre-generated images from disk."""

    name = "outpaint"
    shared_outputs = ("reference",)  # per query, not per sample (runner batches: --stop-width)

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
        if images.ndim != 4 or images.shape[0] != q.whole:
            fail(f"query[{q.id}].extra.images", f"u8[{q.whole} H W 3] (num_samples images)", f"shape {images.shape}")
        out = {"images": images[q.first_sample: q.first_sample + q.num_samples]}
        ref = self._read(q, "reference_depth")
        if ref is not None:
            out["reference"] = ref.astype(np.float32)
        return out


class GatedWithFallback:
    """Runner backend ``gate``: a :class:`perception.gate.QwenRoomGate` plus the GT fallback.

    A query with ``extra.gt_present`` true is kept (``accept`` true) whatever the VLM says; its prompt
    is the one an accepted query gets. Adds ``vlm_accept`` (``score >= gamma``), ``decision`` and
    ``gt_present`` to the gate's outputs.
    """

    name = "gate"

    def __init__(self, gate):
        self.gate = gate

    def config(self) -> dict:
        return dict(self.gate.config(), gt_fallback="extra.gt_present")

    def load(self) -> None:
        self.gate.load()

    def release(self) -> None:
        self.gate.release()

    def run(self, query, inputs):
        forced = bool(query.extra.get("gt_present", False))
        gamma = self.gate.gamma
        if forced:  # score as usual, but write the accepted-query prompt whatever the score
            self.gate.gamma = 0.0
            try:
                out = self.gate.run(query, inputs)
            finally:
                self.gate.gamma = gamma
        else:
            out = self.gate.run(query, inputs)
        vlm = bool(float(out["score"]) >= gamma)
        out["accept"] = np.bool_(vlm or forced)
        out["vlm_accept"] = np.bool_(vlm)
        out["gt_present"] = np.bool_(forced)
        out["decision"] = np.str_("accepted" if vlm else "gt_fallback" if forced else "rejected")
        return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _embeds_label(path: Path) -> str:
    """The text stored beside precomputed embeddings (a ``prompt`` array), else a name for them."""
    with np.load(path, allow_pickle=False) as z:
        if "prompt" in z.files:
            return str(z["prompt"])
    return f"<embeddings {Path(path).name} sha256:{_sha256(path)}>"


def _flux_outpainter(model_dir, *, prompt_embeds: Path | None, **kw):
    """A :class:`perception.outpaint.FluxOutpainter` that takes ``--prompt-embeds`` and reports its prompt."""
    from perception.outpaint import FluxOutpainter

    class CliOutpainter(FluxOutpainter):
        shared_outputs = ("keep", "offset", "reference")  # per query (runner batches: --stop-width)

        def config(self) -> dict:
            return dict(super().config(), text_encoders=self.text_encoders,
                        prompt_embeds=None if prompt_embeds is None else _sha256(prompt_embeds))

        def run(self, query, inputs):
            if prompt_embeds is not None and query.extra.get("prompt_embeds") is None:
                query = dataclasses.replace(query, extra={**query.extra, "prompt_embeds": str(prompt_embeds)})
            out = super().run(query, inputs)
            if query.extra.get("prompt_embeds") is not None:
                out["prompt"] = np.str_(_embeds_label(self._path(query.extra["prompt_embeds"])))
            elif "gate.prompt" in inputs:
                out["prompt"] = np.str_(str(np.asarray(inputs["gate.prompt"])))
            else:
                out["prompt"] = np.str_(query.extra["prompt"])
            return out

    return CliOutpainter(model_dir, **kw)


#: Query ``extra`` fields naming input files (hashed into each query's fingerprint).
INPUT_FILES = ("crop", "images", "prompt_embeds", "reference_depth")


def _resolve(root: Path, p) -> Path:
    p = Path(p)
    return p if p.is_absolute() else root / p


def _check_queries(qs, root: Path, *, gate: bool, flux: bool, prompt_embeds: Path | None) -> None:
    """Every field the chosen stages will read, checked before any model loads."""
    for q in qs:
        f = f"query[{q.id}].extra"
        intr = q.extra.get("intrinsics")
        if (not isinstance(intr, (list, tuple)) or len(intr) != 4
                or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in intr) or min(intr[:2]) <= 0):
            fail(f"{f}.intrinsics", "[fx, fy, cx, cy] finite, fx and fy > 0", intr)
        gt = q.extra.get("gt_present", False)
        if not isinstance(gt, bool):
            fail(f"{f}.gt_present", "true or false", repr(gt))
        need = (["crop"] if gate or flux else []) + ([] if flux else ["images"])
        for key in need + [k for k in ("prompt_embeds", "reference_depth") if q.extra.get(k) is not None]:
            p = q.extra.get(key)
            if p is None:
                fail(f"{f}.{key}", "a path to an existing file", None)
            if not _resolve(root, p).is_file():
                fail(f"{f}.{key}", "an existing file", str(_resolve(root, p)))
        text = q.extra.get("prompt")
        if (flux and not gate and prompt_embeds is None and q.extra.get("prompt_embeds") is None
                and (not isinstance(text, str) or not text.strip())):
            fail(f"{f}.prompt", "a text prompt (no gate writes one), or extra.prompt_embeds / --prompt-embeds",
                     q.extra.get("prompt"))


def _canvas_queries(qs, expand: int):
    """Queries whose ``extra.intrinsics`` are those of the outpainted canvas (``cx + expand``)."""
    out = []
    for q in qs:
        fx, fy, cx, cy = (float(v) for v in q.extra["intrinsics"])
        out.append(dataclasses.replace(q, extra={**q.extra, "crop_intrinsics": [fx, fy, cx, cy],
                                                  "intrinsics": [fx, fy, cx + expand, cy]}))
    return out


def _jsonable(obj):
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def settings_diff(manifest: dict, stages, settings: dict) -> list[str]:
    """``"field: A there, B now"`` for every stage config / shard setting that differs from ``manifest``."""
    diffs = []
    old_s, new_s = manifest.get("stages", {}), {s.name: _jsonable(s.config()) for s in stages}
    if list(old_s) != list(new_s):
        diffs.append(f"stages: {list(old_s)} there, {list(new_s)} now")
    for name, new in new_s.items():
        old = old_s.get(name)
        if isinstance(old, dict):
            for k in sorted(set(old) | set(new)):
                a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
                if a != b:
                    diffs.append(f"{name}.{k}: {a!r} there, {b!r} now")
    old_t, new_t = manifest.get("settings", {}), _jsonable(settings)
    for k in sorted(set(old_t) | set(new_t)):
        if old_t.get(k, "<absent>") != new_t.get(k, "<absent>"):
            diffs.append(f"settings.{k}: {old_t.get(k, '<absent>')!r} there, {new_t.get(k, '<absent>')!r} now")
    return diffs


def perceive(queries: Path, models: Path, out: Path, stride: int = 4, cloud_voxel: float = 0.05,
             progress: bool = True, *, gamma: float = DEFAULTS["gamma"], steps: int = DEFAULTS["steps"],
             working_size: int = DEFAULTS["working_size"], expand: int = DEFAULTS["expand"],
             prompt_embeds: Path | None = None, stop_width: float | None = None, stop_delta: float | None = None,
             stop_batch: int | None = None, ray: str | None = None, shard_size: int | None = None,
             ray_workers: int | None = None, ray_cpus: float | None = None, ray_gpus: float | None = None,
             ray_retries: int | None = None):
    """Runs [gate] -> outpaint (FLUX or provided) -> segment -> depth -> lift over a shard of queries.

    Args:
      queries: JSON list of queries (module docstring).
      models: folder with ``segment/`` and ``depth/``; optional ``gate/`` (Qwen2.5-VL) and
        ``outpaint/`` (FLUX.1-Fill pipeline).
      out: shard directory (created; resumed when it holds a shard with the same settings).
      stride: lifting pixel stride.
      cloud_voxel: edge (m) of the per-label voxel downsampling of the lifted cloud (0: none); not the
        occupancy voxel of the collision model (``--voxel`` of ``eval plan`` / ``collide``).
      progress: tqdm bars.
      gamma: gate threshold; steps, working_size, expand: FLUX settings.
      prompt_embeds: ``.npz`` of precomputed FLUX embeddings for queries without ``extra.prompt_embeds``.
      stop_width, stop_delta, stop_batch: :class:`perception.runner.StopRule` (None: every query gets its
        ``num_samples``).
      ray: None (this process), ``"auto"`` or a Ray cluster address: the queries are split into shards of
        ``shard_size`` (``out/shard-00000``, …, listed in ``out/shards.json``), one Ray actor call per
        shard (:mod:`perception.distributed`); ``ray_workers``, ``ray_cpus``, ``ray_gpus``, ``ray_retries``
        go to :func:`perception.distributed.run_shards`.

    Returns:
      The manifest dict (also ``out/manifest.json``); with ``ray``, the index ``out/shards.json`` (its
      ``queries`` hold every shard's entries, each with its ``shard``).

    Raises:
      ValueError: a bad option, query field or model folder (named), or a shard with other settings.
    """
    from perception import _hf
    from perception.chain import LiftSettings
    from perception.depth import DepthProEstimator
    from perception.runner import MANIFEST, LiftStage, Query, run_shard
    from perception.segment import SegFormerSegmenter

    queries, models, out = Path(queries), Path(models), Path(out)
    from mdjax.runlock import check_run_dir

    check_run_dir(out, field="--out")  # before any model loads
    if not queries.is_file():
        fail("--queries", "an existing JSON file", str(queries))
    try:
        items = json.loads(queries.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"--queries: {queries} is not valid JSON ({e})") from None
    if not isinstance(items, list) or not items:
        fail("--queries", "a non-empty JSON list of queries", type(items).__name__)
    if not all(isinstance(d, dict) for d in items):
        fail("--queries", "a JSON list of objects", [type(d).__name__ for d in items])
    qs = [Query.from_dict(d) for d in items]
    if not 0.0 <= float(gamma) <= 1.0:
        fail("--gamma", "a threshold in [0, 1]", gamma)
    for flag, v in (("--stop-delta", stop_delta), ("--stop-batch", stop_batch)):
        if v is not None and stop_width is None:
            fail(flag, "--stop-width with it (it sets the stop rule)", f"{flag} {v} alone")
    for flag, v in (("--shard-size", shard_size), ("--ray-workers", ray_workers), ("--ray-cpus", ray_cpus),
                    ("--ray-gpus", ray_gpus), ("--ray-retries", ray_retries)):
        if v is not None and ray is None:
            fail(flag, "--ray with it (it sets the Ray run)", f"{flag} {v} alone")
    shard_size = 1 if shard_size is None else shard_size
    if ray is not None:
        from perception.distributed import check_options

        check_options(workers=ray_workers, num_cpus=1.0 if ray_cpus is None else ray_cpus,
                      num_gpus=0.0 if ray_gpus is None else ray_gpus,
                      max_retries=3 if ray_retries is None else ray_retries)
    for name, v in (("--steps", steps), ("--working-size", working_size), ("--expand", expand),
                    ("--shard-size", shard_size)):
        if int(v) != v or v < 1:
            fail(name, "an integer >= 1", v)
    if not (isinstance(cloud_voxel, (int, float)) and math.isfinite(cloud_voxel) and cloud_voxel >= 0):
        fail("--cloud-voxel", "a voxel edge in metres >= 0 (0: no downsampling)", cloud_voxel)
    from perception.runner import StopRule

    stop = None
    if stop_width is not None:
        stop = StopRule(float(stop_width), 0.05 if stop_delta is None else float(stop_delta),
                        1 if stop_batch is None else int(stop_batch))
    index = out / SHARDS
    if ray is None and index.is_file():
        fail("--ray", f"the --ray option: {out} holds Ray shards ({index})", "no --ray")
    if ray is not None and (out / MANIFEST).is_file():
        fail("--ray", f"no --ray: {out} holds a shard made without Ray ({out / MANIFEST})", f"--ray {ray}")
    if not models.is_dir():
        fail("--models", "an existing folder with segment/ and depth/ (optional gate/, outpaint/)", str(models))
    for stage in ("segment", "depth"):
        _hf.check_model_dir(models / stage, field=f"--models/{stage}")
    use_gate, use_flux = (models / "gate").is_dir(), (models / "outpaint").is_dir()
    root = queries.parent
    if prompt_embeds is not None:
        from perception.outpaint import PromptEmbeds

        prompt_embeds = Path(prompt_embeds).resolve()
        PromptEmbeds.load(prompt_embeds, field="--prompt-embeds")
        if not use_flux:
            fail("--prompt-embeds", f"a FLUX pipeline in {models / 'outpaint'} (the embeddings condition it)",
                 "no outpaint/ folder")
    stages = []
    if use_gate:
        from perception.gate import QwenRoomGate, check_vlm_dir

        check_vlm_dir(models / "gate", field="--models/gate")
        stages.append(GatedWithFallback(QwenRoomGate(models / "gate", gamma=float(gamma), root=root)))
    _check_queries(qs, root, gate=use_gate, flux=use_flux, prompt_embeds=prompt_embeds)
    if use_flux:
        from perception.outpaint import check_pipeline_dir

        all_embeds = prompt_embeds is not None or all(q.extra.get("prompt_embeds") is not None for q in qs)
        check_pipeline_dir(models / "outpaint", field="--models/outpaint", text_encoders=not all_embeds)
        stages.append(_flux_outpainter(models / "outpaint", prompt_embeds=prompt_embeds, expand=int(expand),
                                       steps=int(steps), working_size=int(working_size),
                                       text_encoders=not all_embeds, root=root, progress=progress))
        qs = _canvas_queries(qs, int(expand))
    else:
        stages.append(ProvidedImages(root))
    settings = LiftSettings(pixel_stride=stride, voxel_size=float(cloud_voxel))
    stages += [SegFormerSegmenter(models / "segment"), DepthProEstimator(models / "depth"), LiftStage(settings)]
    from mdjax.runlock import hash_file, hash_tree

    shard = {"queries": str(queries.name), "models": hash_tree(models)}
    # every byte of each query's input files: a changed crop under the same id is refused, never reused
    digests = {q.id: {k: hash_file(_resolve(root, q.extra[k])) for k in INPUT_FILES
                      if isinstance(q.extra.get(k), str) and _resolve(root, q.extra[k]).is_file()} for q in qs}
    if stop is not None:
        shard["stop"] = stop.config()
    if ray is None:
        _check_settings(out, stages, shard)
        return run_shard(qs, out, stages, settings=shard, progress=progress, input_digests=digests, stop=stop)
    return _perceive_ray(qs, out, stages, shard, digests, stop, progress=progress, address=ray,
                         shard_size=int(shard_size), workers=ray_workers,
                         num_cpus=1.0 if ray_cpus is None else ray_cpus, num_gpus=0.0 if ray_gpus is None else ray_gpus,
                         max_retries=3 if ray_retries is None else ray_retries)


#: The index of a ``--ray`` run's shards (``OUT/shards.json``).
SHARDS = "shards.json"


def _check_settings(out: Path, stages, shard: dict) -> None:
    from perception.runner import MANIFEST

    if (out / MANIFEST).is_file():
        try:
            old = json.loads((out / MANIFEST).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"--out: {out / MANIFEST} is not valid JSON ({e}); use a new --out directory") from None
        diffs = settings_diff(old, stages, shard)
        if diffs:
            fail("--out", f"a new directory or one made with these settings (shard {out})",
                 f"a shard made with other settings: {'; '.join(diffs)}")


def _perceive_ray(qs, out: Path, stages, shard: dict, digests, stop, *, progress, address, shard_size, workers,
                  num_cpus, num_gpus, max_retries) -> dict:
    """``perceive --ray``: shards of ``shard_size`` queries in ``out/shard-NNNNN``, run by
    :func:`perception.distributed.run_shards`; ``out/shards.json`` indexes them."""
    from mdjax.io import write_json
    from mdjax.runlock import RunLock
    from perception.distributed import Shard, run_shards

    groups = [qs[i:i + shard_size] for i in range(0, len(qs), shard_size)]
    layout = {f"shard-{k:05d}": [q.id for q in g] for k, g in enumerate(groups)}
    index = out / SHARDS
    with RunLock(out, field="--out"):
        if index.is_file():
            try:
                old = json.loads(index.read_text())
            except json.JSONDecodeError as e:
                raise ValueError(f"--out: {index} is not valid JSON ({e}); use a new --out directory") from None
            if old.get("shards") != layout:
                fail("--shard-size", f"the shards {out} was made with (shard size {old.get('shard_size')}, "
                     f"the same queries in the same order)", f"shard size {shard_size} giving other shards")
        for name in layout:
            _check_settings(out / name, stages, shard)  # every shard's settings, before any work
        base = {"format": 1, "shard_size": shard_size, "shards": layout, "settings": shard}
        write_json(index, base)
        jobs = [Shard(name, out / name, g, {q.id: digests.get(q.id, {}) for q in g})
                for name, g in zip(layout, groups)]
        manifests = run_shards(jobs, stages, address=address, workers=workers, num_cpus=num_cpus,
                               num_gpus=num_gpus, max_retries=max_retries, settings=shard, stop=stop,
                               progress=progress)
        merged = dict(base, queries={qid: dict(m["queries"][qid], shard=name)
                                     for name, m in manifests.items() for qid in layout[name]})
        write_json(index, merged)
        return merged


def register(app, eval_app) -> None:
    """Adds ``mdjax perceive`` to the typer app."""

    @app.command("perceive")
    def _perceive(queries: Annotated[Path, typer.Option("--queries", help="JSON list of queries")],
                  models: Annotated[Path, typer.Option(
                      "--models", help="folder with segment/ and depth/ (optional gate/, outpaint/)")],
                  out: Annotated[Path, typer.Option("--out", help="shard output folder (resumable)")],
                  gamma: float = typer.Option(DEFAULTS["gamma"], help="gate threshold on s = Σ_r p(r|c) π(o|r)"),
                  steps: int = typer.Option(DEFAULTS["steps"], help="FLUX denoising steps per outpainting stage"),
                  working_size: int = typer.Option(DEFAULTS["working_size"], "--working-size",
                                                   help="FLUX working resolution (side of ~size² pixels)"),
                  expand: int = typer.Option(DEFAULTS["expand"], help="pixels outpainted on each side of the crop"),
                  prompt_embeds: Annotated[Path | None, typer.Option(
                      "--prompt-embeds", help=".npz of precomputed FLUX prompt embeddings")] = None,
                  stride: int = typer.Option(4, help="pixel stride of the lifting"),
                  cloud_voxel: float = typer.Option(0.05, "--cloud-voxel", help=(
                      "edge (m) of the per-label voxel downsampling of each lifted cloud (0: none); not the "
                      "occupancy voxel of eval plan / collide")),
                  voxel: Annotated[str | None, typer.Option(
                      "--voxel", hidden=True, help="removed: --cloud-voxel")] = None,
                  stop_width: Annotated[float | None, typer.Option("--stop-width", help=(
                      "stop a query's samples once the anytime-valid betting CS of its detection indicator "
                      "has width <= EPS"))] = None,
                  stop_delta: Annotated[float | None, typer.Option("--stop-delta", help=(
                      "miss probability of that CS (default 0.05)"))] = None,
                  stop_batch: Annotated[int | None, typer.Option("--stop-batch", help=(
                      "samples generated between two checks of the stop rule (default 1)"))] = None,
                  ray: Annotated[str | None, typer.Option("--ray", help=(
                      "run the shards on Ray: 'auto' (attach to or start a local instance) or a cluster "
                      "address"))] = None,
                  shard_size: Annotated[int | None, typer.Option("--shard-size", help=(
                      "queries per Ray shard (default 1)"))] = None,
                  ray_workers: Annotated[int | None, typer.Option("--ray-workers", help=(
                      "Ray actors (default: as many as the CPUs allow)"))] = None,
                  ray_cpus: Annotated[float | None, typer.Option("--ray-cpus", help="CPUs per Ray actor (1)")] = None,
                  ray_gpus: Annotated[float | None, typer.Option("--ray-gpus", help="GPUs per Ray actor (0)")] = None,
                  ray_retries: Annotated[int | None, typer.Option("--ray-retries", help=(
                      "restarts of a dead Ray worker, its shard retried and resumed (3)"))] = None,
                  progress: bool = typer.Option(True, help="show progress bars")):
        """Doorway crops -> sampled worlds: gate (if MODELS/gate), outpaint (FLUX if MODELS/outpaint, else
        extra.images), segment, depth, lift; resumable shards, manifest in OUT/manifest.json."""
        try:
            if voxel is not None:
                fail("--voxel", "--cloud-voxel (perceive's voxel is the downsampling edge of the lifted cloud; "
                     "--voxel is the occupancy voxel of eval plan / collide, which perceive does not build)",
                     f"--voxel {voxel}")
            m = perceive(queries, models, out, stride=stride, cloud_voxel=cloud_voxel, progress=progress,
                         gamma=gamma, steps=steps, working_size=working_size, expand=expand,
                         prompt_embeds=prompt_embeds, stop_width=stop_width, stop_delta=stop_delta,
                         stop_batch=stop_batch, ray=ray, shard_size=shard_size, ray_workers=ray_workers,
                         ray_cpus=ray_cpus, ray_gpus=ray_gpus, ray_retries=ray_retries)
        except (ValueError, ImportError) as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(2)
        status = [q["status"] for q in m["queries"].values()]
        where = f"{len(m['shards'])} Ray shards in {out}" if ray is not None else str(out)
        typer.echo(f"{status.count('complete')}/{len(status)} queries complete, {status.count('rejected')} rejected "
                   f"by the gate, in {where}")
        stops = [q["stop"] for q in m["queries"].values() if "stop" in q]
        if stops:
            typer.echo(f"--stop-width {stop_width}: {sum(r['reached'] for r in stops)}/{len(stops)} queries "
                       f"stopped early, {sum(r['n'] for r in stops)} samples kept, "
                       f"{sum(r['generated'] for r in stops)} generated")
