"""Outpainting backend: FLUX.1-Fill through diffusers (paper appendix F, Stage 1).

The doorway crop ``u8[H W 3]`` is widened by ``expand`` (500) pixels on the
left and on the right in ``stages`` (2) chunks: stage j adds ``expand /
stages`` (250) new columns on each side of the current canvas and repaints
only those, with everything already on the canvas (the crop, then the
stage-1 completion) as context. Each stage runs ``FluxFillPipeline`` at a
working resolution of about ``working_size²`` pixels (768², the aspect ratio
kept, both sides multiples of ``2 · vae_scale_factor``, as the pipeline
requires): canvas and mask are resized there (antialiased bilinear; a
working pixel is repainted if any canvas pixel under it is new), the
pipeline's output is resized back to the canvas, and only the new columns
are taken from it. FLUX.1-Fill regenerates every pixel (its VAE decode does
not reproduce the input), so the known pixels are pasted back: the crop
stays bit-identical in the centre of every sample (``keep`` mask).

Sample k uses the seed ``41 + 4k`` (``Query.seeds``): one CPU
``torch.Generator`` per sample, seeded once, drives both stages, so a
sample depends on its seed only (not on the batch it ran in, up to float
rounding of batched matmuls when ``batch_size > 1``). 25 denoising steps,
guidance 30 (the diffusers default for FLUX.1-Fill-dev).

Prompts: a string (encoded by the pipeline's CLIP + T5) or precomputed
embeddings (:meth:`FluxOutpainter.encode_prompt`; the paper computes
prompts once). With ``text_encoders=False`` the pipeline is loaded without
CLIP/T5 and only embeddings are accepted. ``pipeline_hook`` receives the
loaded pipeline and returns the one to use (the place for quantised
transformers, caching, offloading, compilation); none is required.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mdjax.validate import fail
from perception import _checks
from perception.gate import load_rgb

DIFFUSERS_WEIGHTS = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.safetensors.index.json",
                     "diffusion_pytorch_model.bin")
TRANSFORMERS_WEIGHTS = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                        "pytorch_model.bin.index.json")
TOKENIZER_FILES = ("tokenizer.json", "vocab.json", "spiece.model", "tokenizer_config.json")
MODEL_COMPONENTS = {"transformer": DIFFUSERS_WEIGHTS, "vae": DIFFUSERS_WEIGHTS}
TEXT_COMPONENTS = {"text_encoder": TRANSFORMERS_WEIGHTS, "text_encoder_2": TRANSFORMERS_WEIGHTS}


@dataclasses.dataclass(frozen=True)
class StagePlan:
    """One outpainting stage on a canvas of height ``height``.

    Attributes:
      in_width, out_width: canvas width before / after the stage (``out = in + left + right``).
      left, right: new columns added on each side.
      work_height, work_width: the pipeline's working resolution.
    """

    height: int
    in_width: int
    out_width: int
    left: int
    right: int
    work_height: int
    work_width: int


def working_shape(height: int, width: int, working_size: int, multiple: int) -> tuple[int, int]:
    """About ``working_size²`` pixels with the aspect of ``height × width``, sides multiples of ``multiple``."""
    sc = working_size / math.sqrt(height * width)
    return (max(multiple, round(height * sc / multiple) * multiple),
            max(multiple, round(width * sc / multiple) * multiple))


def plan_outpaint(height: int, width: int, *, expand: int = 500, stages: int = 2, working_size: int = 768,
                  multiple: int = 16) -> list[StagePlan]:
    """The stages that widen an ``height × width`` crop by ``expand`` columns on each side.

    ``expand`` is split as evenly as possible over ``stages`` (500 / 2 = 250 per stage and side).
    """
    for name, v, lo in (("height", height, 1), ("width", width, 1), ("expand", expand, 1), ("stages", stages, 1),
                        ("working_size", working_size, 1), ("multiple", multiple, 1)):
        if int(v) != v or v < lo:
            fail(name, f"an integer >= {lo}", v)
    if stages > expand:
        fail("stages", f"at most expand = {expand}", stages)
    chunks = [expand // stages + (1 if i < expand % stages else 0) for i in range(stages)]
    out, w = [], int(width)
    for c in chunks:
        wh, ww = working_shape(int(height), w + 2 * c, int(working_size), int(multiple))
        out.append(StagePlan(int(height), w, w + 2 * c, c, c, wh, ww))
        w += 2 * c
    return out


def keep_mask(height: int, width: int, expand: int) -> np.ndarray:
    """``bool[H W+2·expand]``: True on the crop's pixels (kept), False on the outpainted columns."""
    m = np.zeros((height, width + 2 * expand), bool)
    m[:, expand:expand + width] = True
    return m


def _missing_component(p: Path, name: str, weights) -> str | None:
    d = p / name
    if not d.is_dir():
        return f"{name}/"
    if not (d / "config.json").is_file():
        return f"{name}/config.json"
    if not any((d / w).is_file() for w in weights):
        return f"{name}/{' or '.join(weights[::2])}"
    return None


def check_pipeline_dir(path, *, field: str, text_encoders: bool = True) -> Path:
    """A ``FluxFillPipeline.save_pretrained`` folder: ``model_index.json`` and every component it needs."""
    if path is None:
        fail(field, "a local FLUX.1-Fill pipeline directory", None)
    p = Path(path)
    if not p.is_dir():
        fail(field, "an existing local pipeline directory", str(p))
    missing = [] if (p / "model_index.json").is_file() else ["model_index.json"]
    comps = dict(MODEL_COMPONENTS, **(TEXT_COMPONENTS if text_encoders else {}))
    missing += [m for n, w in comps.items() if (m := _missing_component(p, n, w))]
    if not (p / "scheduler" / "scheduler_config.json").is_file():
        missing.append("scheduler/scheduler_config.json")
    if text_encoders:
        for t in ("tokenizer", "tokenizer_2"):
            if not any((p / t / f).is_file() for f in TOKENIZER_FILES):
                missing.append(f"{t}/ (one of {', '.join(TOKENIZER_FILES)})")
    if missing:
        fail(field, f"a complete FLUX.1-Fill pipeline directory at {p}", f"missing {', '.join(missing)}")
    return p


@dataclasses.dataclass(frozen=True)
class PromptEmbeds:
    """Precomputed FLUX prompt: ``prompt_embeds`` f[1 L D] (T5), ``pooled_prompt_embeds`` f[1 P] (CLIP)."""

    prompt_embeds: torch.Tensor
    pooled_prompt_embeds: torch.Tensor

    def save(self, path) -> None:
        """Writes both tensors (float32) to an ``.npz`` (atomic)."""
        from mdjax.io import atomic_path

        with atomic_path(Path(path), suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, prompt_embeds=self.prompt_embeds.float().cpu().numpy(),
                     pooled_prompt_embeds=self.pooled_prompt_embeds.float().cpu().numpy())

    @classmethod
    def load(cls, path, *, field: str = "prompt_embeds") -> PromptEmbeds:
        p = Path(path)
        if not p.is_file():
            fail(field, "an existing .npz with prompt_embeds and pooled_prompt_embeds", str(p))
        with np.load(p, allow_pickle=False) as z:
            miss = {"prompt_embeds", "pooled_prompt_embeds"} - set(z.files)
            if miss:
                fail(field, "an .npz with prompt_embeds and pooled_prompt_embeds", f"missing {sorted(miss)} in {p}")
            pe, pp = z["prompt_embeds"], z["pooled_prompt_embeds"]
        if pe.ndim != 3 or pp.ndim != 2 or pe.shape[0] != 1 or pp.shape[0] != 1:
            fail(field, "prompt_embeds f[1 L D] and pooled_prompt_embeds f[1 P]", f"{pe.shape}, {pp.shape}")
        return cls(torch.from_numpy(pe), torch.from_numpy(pp))


class FluxOutpainter:
    """Runner backend ``outpaint``: a doorway crop and a prompt -> N outpainted samples.

    Args:
      model_dir: local ``FluxFillPipeline`` folder (``save_pretrained`` layout).
      pipe: an already built pipeline (tests); overrides ``model_dir``.
      expand, stages: columns added on each side, and in how many stages (500, 2).
      steps: denoising steps per stage (25).
      working_size: the working resolution's side (about ``working_size²`` pixels; 768).
      guidance_scale: FLUX guidance (30, diffusers' default for FLUX.1-Fill).
      base_seed, seed_step: sample k uses ``base_seed + seed_step·k`` (41, 4).
      batch_size: samples per pipeline call.
      text_encoders: load CLIP/T5 (False: precomputed embeddings only).
      max_sequence_length: T5 prompt length (512).
      device, dtype: where and in what precision to run (default: CUDA in bfloat16 if available,
        else CPU in float32).
      pipeline_hook: ``pipe -> pipe`` applied after loading (quantisation, caching, offloading).
      root: folder that relative ``query.extra`` paths are relative to.
      progress: a tqdm bar over the samples of a query.
    """

    name = "outpaint"

    def __init__(self, model_dir=None, *, pipe=None, expand: int = 500, stages: int = 2, steps: int = 25,
                 working_size: int = 768, guidance_scale: float = 30.0, base_seed: int = 41, seed_step: int = 4,
                 batch_size: int = 1, text_encoders: bool = True, max_sequence_length: int = 512,
                 device=None, dtype=None, pipeline_hook: Callable | None = None, root=None, progress: bool = True):
        plan_outpaint(1, 1, expand=expand, stages=stages, working_size=working_size)  # validates the integers
        for name, v in (("steps", steps), ("batch_size", batch_size), ("max_sequence_length", max_sequence_length)):
            if int(v) != v or v < 1:
                fail(name, "an integer >= 1", v)
        self.model_dir, self._given, self.pipe = model_dir, pipe, pipe
        self.expand, self.stages, self.steps, self.working_size = int(expand), int(stages), int(steps), int(working_size)
        self.guidance_scale, self.base_seed, self.seed_step = float(guidance_scale), int(base_seed), int(seed_step)
        self.batch_size, self.text_encoders, self.max_sequence_length = int(batch_size), bool(text_encoders), int(max_sequence_length)
        self.device = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")
        self.dtype = dtype if dtype is not None else (torch.bfloat16 if self.device.type == "cuda" else torch.float32)
        self.pipeline_hook, self.progress = pipeline_hook, progress
        self.root = None if root is None else Path(root)

    def config(self) -> dict:
        return {"model_dir": None if self.model_dir is None else str(self.model_dir), "expand": self.expand,
                "stages": self.stages, "steps": self.steps, "working_size": self.working_size,
                "guidance_scale": self.guidance_scale, "base_seed": self.base_seed, "seed_step": self.seed_step,
                "max_sequence_length": self.max_sequence_length, "dtype": str(self.dtype),
                "pipeline_hook": None if self.pipeline_hook is None else getattr(self.pipeline_hook, "__name__", "hook")}

    def load(self) -> None:
        if self.pipe is not None:
            return
        p = check_pipeline_dir(self.model_dir, field="models.outpaint", text_encoders=self.text_encoders)
        # Offline: local_files_only below; HF_HUB_OFFLINE only counts if set before huggingface_hub's first import.
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            import diffusers
        except ImportError as e:
            raise ImportError("the outpainting backend needs `diffusers` (pip install 'mdjax[perception]')") from e
        skip = {} if self.text_encoders else {k: None for k in ("text_encoder", "text_encoder_2", "tokenizer", "tokenizer_2")}
        try:
            pipe = diffusers.FluxFillPipeline.from_pretrained(str(p), local_files_only=True, dtype=self.dtype, **skip)
        except (OSError, ValueError) as e:
            raise ValueError(f"models.outpaint: could not load FluxFillPipeline from {p}: {e}") from None
        pipe = pipe.to(self.device)
        self.pipe = self.pipeline_hook(pipe) if self.pipeline_hook is not None else pipe

    def release(self) -> None:
        if self._given is None:
            self.pipe = None
            gc.collect()
            if torch.cuda.is_available():
                torch.cuda.empty_cache()

    @property
    def multiple(self) -> int:
        """Side multiple the pipeline needs: ``2 · vae_scale_factor`` (16 for FLUX)."""
        return 2 * int(self.pipe.vae_scale_factor)

    @torch.no_grad()
    def encode_prompt(self, prompt: str) -> PromptEmbeds:
        """Encodes ``prompt`` once with the pipeline's CLIP + T5 (needs ``text_encoders``)."""
        if self.pipe is None:
            self.load()
        if not isinstance(prompt, str) or not prompt.strip():
            fail("prompt", "a non-empty string", repr(prompt))
        if getattr(self.pipe, "text_encoder", None) is None or getattr(self.pipe, "text_encoder_2", None) is None:
            fail("prompt", "precomputed embeddings (the pipeline was loaded without text encoders)", "a string")
        pe, pooled, _ = self.pipe.encode_prompt(prompt, prompt_2=None, device=self.device,
                                                max_sequence_length=self.max_sequence_length)
        return PromptEmbeds(pe, pooled)

    def plan(self, height: int, width: int) -> list[StagePlan]:
        return plan_outpaint(height, width, expand=self.expand, stages=self.stages, working_size=self.working_size,
                             multiple=self.multiple)

    def _stage(self, canvas: torch.Tensor, repaint: torch.Tensor, st: StagePlan, gens, emb: PromptEmbeds) -> torch.Tensor:
        """One pipeline pass: ``canvas`` f32[B 3 H W] in [0, 1], ``repaint`` bool[H W] -> f32[B 3 H W]."""
        b, hw = canvas.shape[0], (st.work_height, st.work_width)
        x = F.interpolate(canvas, size=hw, mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)
        m = (F.interpolate(repaint[None, None].float(), size=hw, mode="area") > 0).float().expand(b, 1, *hw)
        out = self.pipe(image=x.to(self.device, self.dtype), mask_image=m.to(self.device, self.dtype),
                        height=hw[0], width=hw[1], num_inference_steps=self.steps, guidance_scale=self.guidance_scale,
                        generator=gens, prompt_embeds=emb.prompt_embeds.to(self.device, self.dtype).expand(b, -1, -1),
                        pooled_prompt_embeds=emb.pooled_prompt_embeds.to(self.device, self.dtype).expand(b, -1),
                        output_type="pt", max_sequence_length=self.max_sequence_length).images
        y = F.interpolate(out.float().cpu(), size=canvas.shape[-2:], mode="bilinear", align_corners=False,
                          antialias=True).clamp(0, 1)
        return torch.where(repaint, y, canvas)

    def outpaint(self, image, seeds, *, prompt: str | None = None, embeds: PromptEmbeds | None = None) -> np.ndarray:
        """``u8[H W 3]`` crop -> ``u8[N H W+2·expand 3]``, one sample per seed; the crop kept exactly in the centre.

        Give either ``prompt`` or precomputed ``embeds`` (:meth:`encode_prompt`).
        """
        t = _checks.as_image(image, field="crop")
        if t.shape[0] != 1:
            fail("crop", "one image u8[H W 3]", f"shape {tuple(t.shape)}")
        crop = t[0] if t.dtype == torch.uint8 else (t[0].float() * 255).round().clamp(0, 255).to(torch.uint8)
        seeds = [int(s) for s in seeds]
        if not seeds:
            fail("seeds", "at least one seed", seeds)
        if (prompt is None) == (embeds is None):
            fail("prompt/embeds", "exactly one of a prompt string or precomputed embeddings",
                 f"prompt={prompt!r}, embeds={'given' if embeds is not None else None}")
        if self.pipe is None:
            self.load()
        emb = embeds if embeds is not None else self.encode_prompt(prompt)
        if not isinstance(emb, PromptEmbeds):
            fail("embeds", "a PromptEmbeds", type(emb).__name__)
        self.pipe.set_progress_bar_config(disable=True)
        h, w = crop.shape[:2]
        plans = self.plan(h, w)
        base = crop.permute(2, 0, 1).float() / 255.0  # [3 H W]
        out = []
        batches = [seeds[i:i + self.batch_size] for i in range(0, len(seeds), self.batch_size)]
        if self.progress:
            from tqdm import tqdm

            batches = tqdm(batches, desc="outpaint", unit="batch", leave=False)
        for chunk in batches:
            gens = [torch.Generator("cpu").manual_seed(s) for s in chunk]
            canvas = base[None].expand(len(chunk), -1, -1, -1).contiguous()
            for st in plans:
                canvas = F.pad(canvas, (st.left, st.right), value=0.5)
                repaint = torch.ones(st.height, st.out_width, dtype=torch.bool)
                repaint[:, st.left:st.left + st.in_width] = False
                canvas = self._stage(canvas, repaint, st, gens, emb)
            img = (canvas * 255.0).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1)
            img[:, :, self.expand:self.expand + w] = crop  # exact: never resampled
            out.append(img)
        return torch.cat(out).numpy()

    def _path(self, p) -> Path:
        p = Path(p)
        return p if p.is_absolute() or self.root is None else self.root / p

    def run(self, query, inputs):
        """Reads ``extra.crop``; prompt from the gate (``gate.prompt``), ``extra.prompt`` or ``extra.prompt_embeds`` (.npz)."""
        crop = query.extra.get("crop")
        if crop is None:
            fail(f"query[{query.id}].extra.crop", "a path to the doorway crop (u8[H W 3])", None)
        img = load_rgb(self._path(crop), field=f"query[{query.id}].extra.crop")
        embeds = prompt = None
        if query.extra.get("prompt_embeds") is not None:
            embeds = PromptEmbeds.load(self._path(query.extra["prompt_embeds"]), field=f"query[{query.id}].extra.prompt_embeds")
        else:
            prompt = str(np.asarray(inputs["gate.prompt"])) if "gate.prompt" in inputs else query.extra.get("prompt")
            if not prompt:
                fail(f"query[{query.id}] prompt", "a gate prompt, extra.prompt or extra.prompt_embeds", None)
        seeds = query.seeds(self.base_seed, self.seed_step)
        out = {"images": self.outpaint(img, seeds, prompt=prompt, embeds=embeds),
               "keep": keep_mask(*img.shape[:2], self.expand), "offset": np.int64(self.expand),
               "seeds": np.asarray(seeds, np.int64)}
        ref = query.extra.get("reference_depth")
        if ref is not None:
            d = np.load(self._path(ref), allow_pickle=False)
            if d.shape != img.shape[:2]:
                fail(f"query[{query.id}].extra.reference_depth", f"f32{list(img.shape[:2])} (the crop's pixel grid)",
                     f"shape {d.shape}")
            out["reference"] = np.pad(d.astype(np.float32), ((0, 0), (self.expand, self.expand)))
        return out
