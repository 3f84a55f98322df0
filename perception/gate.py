"""Gate backend: Qwen2.5-VL room posterior p(r | c) for a doorway crop (paper appendix F, Stage 0).

Room posterior. The crop and a fixed question (:data:`ROOM_QUESTION`) are
put in Qwen's chat format (:func:`chat_text`); each room name r (``ROOMS``,
written with spaces: "living room") is scored by the summed log-probability
of its tokens after the assistant turn opens,

    ℓ_r = Σ_j log p(a_rj | prompt, image, a_r<j),   p(r | c) = softmax_r(ℓ_r),

where ``a_r`` is the room name tokenised on its own (no special tokens) and
appended to the prompt's token ids. The gate score is

    s(c, o) = Σ_r p(r | c) π(o | r)

with the room–object table π = :func:`mdjax.synthdoor.prior.prior_matrix`;
the query is accepted iff ``s >= γ`` (γ = 0.40).

Accepted-query prompt (fixed across seeds: it depends on the crop and the
target only): :data:`PROMPT_TEMPLATE` filled with the most probable room,
the target and the visible doorway evidence — a one-sentence description
the VLM writes greedily (``do_sample=False``) for :data:`EVIDENCE_QUESTION`,
or ``query.extra["evidence"]`` when given.

Pre-processing: the stock Qwen2.5-VL processor wants torchvision (for its
video processor), so :class:`_ImageOnlyProcessor` builds it with
``video_processor=None`` and the PIL image processor
(``Qwen2VLImageProcessorPil``); it returns ``mm_token_type_ids``, which the
model needs for its multimodal rotary positions.
"""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import re
from pathlib import Path

import numpy as np
import torch

from mdjax.tasks import ROOMS
from mdjax.validate import fail
from mdjax.vocab import DEFAULT_CLASSES
from perception import _checks, _hf

from mdjax.synthdoor.gate import GAMMA, gate_scores  # noqa: E402  (the gate score and gamma = 0.40, one place)
SYSTEM = "You are a helpful assistant."
ROOM_QUESTION = ("The image shows a doorway. What type of room is behind it? "
                 "Answer with one of: bathroom, bedroom, kitchen, living room, office.")
EVIDENCE_QUESTION = ("In one short sentence, describe the floor, walls, door frame and furniture "
                     "visible through the doorway.")
PROMPT_TEMPLATE = ("A photorealistic {room} seen through a doorway, with a {target} in the room. {evidence} "
                   "The visible doorway, walls and floor continue seamlessly into the new regions.")
TOKENIZER_FILES = ("tokenizer.json", "vocab.json")
IMAGE_SUFFIXES = (".npy", ".npz", ".png", ".jpg", ".jpeg")


def room_phrase(room: str) -> str:
    """The room name as the model reads and writes it ("living_room" -> "living room")."""
    return room.replace("_", " ")


def chat_text(question: str, *, image: bool = True) -> str:
    """Qwen2.5 chat text: system turn, one user turn (image placeholder + question), open assistant turn."""
    vision = "<|vision_start|><|image_pad|><|vision_end|>" if image else ""
    return (f"<|im_start|>system\n{SYSTEM}<|im_end|>\n<|im_start|>user\n{vision}{question}<|im_end|>\n"
            f"<|im_start|>assistant\n")


def gate_score(posterior, target: str, prior=None) -> float:
    """``s = Σ_r p(r | c) π(o | r)`` for target class ``o``.

    Args:
      posterior: f[5] p(r | c) over ``ROOMS``.
      target: a class of ``DEFAULT_CLASSES``.
      prior: f[10 5] π(o | r); default :func:`mdjax.synthdoor.prior.prior_matrix`.
    """
    from mdjax.synthdoor.prior import prior_matrix

    if target not in DEFAULT_CLASSES:
        fail("target", f"one of {DEFAULT_CLASSES}", repr(target))
    p = np.asarray(posterior, np.float64)
    if p.shape != (len(ROOMS),) or not np.all(np.isfinite(p)) or np.any(p < 0) or abs(p.sum() - 1) > 1e-6:
        fail("posterior", f"f[{len(ROOMS)}] probabilities summing to 1", p)
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    if pi.shape != (len(DEFAULT_CLASSES), len(ROOMS)):
        fail("prior", f"f[{len(DEFAULT_CLASSES)} {len(ROOMS)}] π(o | r)", f"shape {pi.shape}")
    return float(gate_scores(p[None], np.array([DEFAULT_CLASSES.index(target)]), prior=pi)[0])


def clean_evidence(text: str, max_chars: int = 300) -> str:
    """One line, collapsed whitespace, at most ``max_chars`` characters, ending with a full stop."""
    s = re.sub(r"\s+", " ", str(text)).strip()[:max_chars].strip()
    return s if not s or s[-1] in ".!?" else s + "."


def accepted_prompt(room: str, target: str, evidence: str) -> str:
    """The outpainting prompt of an accepted query (:data:`PROMPT_TEMPLATE`)."""
    if room not in ROOMS:
        fail("room", f"one of {ROOMS}", repr(room))
    return re.sub(r"\s+", " ", PROMPT_TEMPLATE.format(room=room_phrase(room), target=target,
                                                      evidence=clean_evidence(evidence))).strip()


def load_rgb(path, *, field: str) -> np.ndarray:
    """Reads ``u8[H W 3]`` from ``.npy``/``.npz`` (first array) or an image file (PNG/JPEG, via PIL)."""
    p = Path(path)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        fail(field, f"a file ending in {IMAGE_SUFFIXES}", str(p))
    if not p.is_file():
        fail(field, "an existing image file", str(p))
    if p.suffix.lower() in (".npy", ".npz"):
        arr = np.load(p, allow_pickle=False)
        if hasattr(arr, "files"):
            with arr:
                arr = arr[arr.files[0]]
    else:
        from PIL import Image

        with Image.open(p) as im:
            arr = np.asarray(im.convert("RGB"))
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3:
        fail(field, "a u8[H W 3] RGB image", f"{arr.dtype}{list(arr.shape)} in {p}")
    return arr


def _image_only_processor(tf, image_processor, tokenizer):
    """A ``Qwen2_5_VLProcessor`` without its video processor (which needs torchvision)."""

    class _ImageOnlyProcessor(tf.Qwen2_5_VLProcessor):
        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            super().__init__(image_processor=image_processor, tokenizer=tokenizer, video_processor=None,
                             chat_template=chat_template, **kwargs)

    return _ImageOnlyProcessor(image_processor=image_processor, tokenizer=tokenizer)


def check_vlm_dir(path, *, field: str) -> Path:
    """A Qwen2.5-VL folder: config + weights (:func:`perception._hf.check_model_dir`), tokenizer, image processor."""
    p = _hf.check_model_dir(path, field=field)
    missing = []
    if not any((p / f).is_file() for f in TOKENIZER_FILES):
        missing.append(" or ".join(TOKENIZER_FILES) + " (tokenizer)")
    if not (p / "preprocessor_config.json").is_file():
        missing.append("preprocessor_config.json (image processor)")
    if missing:
        fail(field, f"a complete Qwen2.5-VL directory at {p}", f"missing {', '.join(missing)}")
    return p


@dataclasses.dataclass(frozen=True)
class GateResult:
    """One crop's gate decision.

    Attributes:
      loglik: f64[5] summed token log-likelihood of each room name (``ROOMS`` order).
      posterior: f64[5] p(r | c) = softmax(loglik).
      score: s = Σ_r p(r | c) π(o | r).
      accept: ``score >= gamma``.
      room: most probable room.
      prompt: the accepted-query prompt ("" when rejected).
      evidence: the visible-evidence sentence used in the prompt ("" when rejected).
    """

    loglik: np.ndarray
    posterior: np.ndarray
    score: float
    accept: bool
    room: str
    prompt: str
    evidence: str


class QwenRoomGate:
    """Runner backend ``gate``: a doorway crop -> room posterior, score, accept, prompt.

    Args:
      model_dir: local folder of a ``Qwen2_5_VLForConditionalGeneration`` checkpoint with its
        tokenizer and ``preprocessor_config.json``.
      model, processor: already built objects (tests); override ``model_dir``. ``processor`` maps
        ``images=[u8[H W 3]], text=[str]`` to model inputs (a Qwen2.5-VL processor).
      gamma: acceptance threshold on s (0.40).
      prior: f[10 5] π(o | r); default the SynthDoor/Matterport table.
      max_pixels: cap on the image processor's pixel budget (None: the folder's setting).
      evidence_tokens: new tokens for the evidence sentence.
      root: folder that relative ``query.extra["crop"]`` paths are relative to.
    """

    name = "gate"

    def __init__(self, model_dir=None, *, model=None, processor=None, gamma: float = GAMMA, prior=None,
                 max_pixels: int | None = None, evidence_tokens: int = 48, root=None):
        if not 0.0 <= float(gamma) <= 1.0:
            fail("gamma", "a threshold in [0, 1]", gamma)
        if (model is None) != (processor is None):
            fail("model/processor", "both given or neither", f"model={type(model).__name__}, "
                                                             f"processor={type(processor).__name__}")
        self.model_dir, self._given, self.model, self.processor = model_dir, model, model, processor
        self.gamma, self.max_pixels, self.evidence_tokens = float(gamma), max_pixels, int(evidence_tokens)
        self.prior = None if prior is None else np.asarray(prior, np.float64)
        self.root = None if root is None else Path(root)

    def config(self) -> dict:
        from mdjax.synthdoor.prior import prior_matrix

        pi = prior_matrix() if self.prior is None else self.prior
        return {"model_dir": None if self.model_dir is None else str(self.model_dir), "gamma": self.gamma,
                "room_question": ROOM_QUESTION, "evidence_question": EVIDENCE_QUESTION, "template": PROMPT_TEMPLATE,
                "prior_sha256": hashlib.sha256(np.ascontiguousarray(pi, np.float64).tobytes()).hexdigest()[:16],
                "max_pixels": self.max_pixels, "evidence_tokens": self.evidence_tokens}

    def load(self) -> None:
        if self.model is not None:
            return
        tf = _hf.require_transformers()
        p = check_vlm_dir(self.model_dir, field="models.gate")
        try:
            tok = tf.AutoTokenizer.from_pretrained(str(p), local_files_only=True)
            kw = {} if self.max_pixels is None else {"max_pixels": int(self.max_pixels)}
            ip = tf.Qwen2VLImageProcessorPil.from_pretrained(str(p), local_files_only=True, **kw)
        except (OSError, ValueError) as e:
            raise ValueError(f"models.gate: could not load the tokenizer / image processor from {p}: {e}") from None
        self.processor = _image_only_processor(tf, ip, tok)
        self.model = _hf.from_pretrained_local(tf.Qwen2_5_VLForConditionalGeneration, p, field="models.gate")

    def release(self) -> None:
        if self._given is None:
            self.model = self.processor = None
            gc.collect()

    def _inputs(self, image: np.ndarray, question: str) -> dict:
        enc = self.processor(images=[image], text=[chat_text(question)], return_tensors="pt")
        dev = next(self.model.parameters()).device
        dtype = next(self.model.parameters()).dtype
        return {k: (v.to(dev, dtype) if k == "pixel_values" else v.to(dev)) for k, v in enc.items()}

    @staticmethod
    def _image(image) -> np.ndarray:
        t = _checks.as_image(image, field="crop")
        if t.shape[0] != 1:
            fail("crop", "one image u8[H W 3]", f"shape {tuple(t.shape)}")
        t = t[0]
        if t.dtype != torch.uint8:
            t = (t.float() * 255.0).round().clamp(0, 255).to(torch.uint8)
        return t.numpy()

    @torch.no_grad()
    def room_loglik(self, image) -> np.ndarray:
        """``u8[H W 3]`` crop -> f64[5] summed log-probability of each room name's tokens (``ROOMS`` order).

        One batched forward: the prompt (with the image) followed by each room name, right-padded.
        """
        if self.model is None:
            self.load()
        enc = self._inputs(self._image(image), ROOM_QUESTION)
        tok, ids0 = self.processor.tokenizer, enc["input_ids"]
        answers = [tok(room_phrase(r), add_special_tokens=False)["input_ids"] for r in ROOMS]
        for r, a in zip(ROOMS, answers):
            if not a:
                fail("tokenizer", f"at least one token for {room_phrase(r)!r}", "none")
        k, n = len(ROOMS), max(len(a) for a in answers)
        ans = torch.zeros(k, n, dtype=ids0.dtype, device=ids0.device)
        real = torch.zeros(k, n, dtype=torch.bool, device=ids0.device)
        for i, a in enumerate(answers):
            ans[i, :len(a)] = torch.tensor(a, dtype=ids0.dtype)
            real[i, :len(a)] = True
        inp = {"input_ids": torch.cat([ids0.expand(k, -1), ans], 1),
               "attention_mask": torch.cat([enc["attention_mask"].expand(k, -1), real.to(enc["attention_mask"].dtype)], 1),
               "pixel_values": enc["pixel_values"].repeat(k, 1), "image_grid_thw": enc["image_grid_thw"].repeat(k, 1)}
        if "mm_token_type_ids" in enc:
            inp["mm_token_type_ids"] = torch.cat([enc["mm_token_type_ids"].expand(k, -1), torch.zeros_like(ans)], 1)
        # only the last n + 1 positions' logits (the prompt's last token and the answers'): position t predicts t+1
        logits = self.model(**inp, logits_to_keep=n + 1).logits[:, :-1].double()  # [k n V]
        lp = logits.log_softmax(-1).gather(2, ans[..., None])[..., 0]
        return (lp * real).sum(1).cpu().numpy()

    @torch.no_grad()
    def describe(self, image) -> str:
        """The VLM's greedy one-sentence description of the visible doorway evidence."""
        if self.model is None:
            self.load()
        enc = self._inputs(self._image(image), EVIDENCE_QUESTION)
        ids = self.model.generate(**enc, max_new_tokens=self.evidence_tokens, do_sample=False)
        return clean_evidence(self.processor.tokenizer.decode(ids[0, enc["input_ids"].shape[1]:],
                                                              skip_special_tokens=True))

    def score(self, image, target: str, *, evidence: str | None = None) -> GateResult:
        """The gate on one crop ``u8[H W 3]`` and target class; ``evidence`` overrides :meth:`describe`."""
        if target not in DEFAULT_CLASSES:
            fail("target", f"one of {DEFAULT_CLASSES}", repr(target))
        ll = self.room_loglik(image)
        post = np.exp(ll - ll.max())
        post /= post.sum()
        s = gate_score(post, target, self.prior)
        room = ROOMS[int(np.argmax(post))]
        accept = s >= self.gamma
        ev = prompt = ""
        if accept:
            ev = clean_evidence(evidence) if evidence is not None else self.describe(image)
            prompt = accepted_prompt(room, target, ev)
        return GateResult(loglik=ll, posterior=post, score=s, accept=bool(accept), room=room, prompt=prompt, evidence=ev)

    def run(self, query, inputs):
        crop = query.extra.get("crop")
        if crop is None:
            fail(f"query[{query.id}].extra.crop", "a path to the doorway crop (u8[H W 3] .npy/.npz/.png/.jpg)", None)
        path = Path(crop) if Path(crop).is_absolute() or self.root is None else self.root / crop
        r = self.score(load_rgb(path, field=f"query[{query.id}].extra.crop"), query.object,
                       evidence=query.extra.get("evidence"))
        return {"accept": np.bool_(r.accept), "score": np.float64(r.score), "posterior": r.posterior,
                "loglik": r.loglik, "room": np.str_(r.room), "prompt": np.str_(r.prompt),
                "evidence": np.str_(r.evidence)}
