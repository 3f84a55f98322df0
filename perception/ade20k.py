"""ADE20K (150 SegFormer classes) -> MatterDoor vocabulary grouping, as data.

``GROUPS`` is the paper's list (appendix F, "Class grouping") verbatim;
``ADE20K_NAMES`` resolves each paper name to the ADE20K-150 class that
carries it (SegFormer ``id2label`` names; ``"bed "`` has a trailing space in
the original, names are compared stripped). Paper names with no class of
their own in ADE20K-150 are listed in ``UNMATCHED`` (they are fine-grained
ADE20K-full names folded into a broader 150-class label, e.g. "dining
table" -> "table"). Two resolutions are synonyms, not exact names:
"bookshelf" -> ADE20K "bookcase" and "office chair" -> "swivel chair";
"television" -> "television receiver". Floor: ADE20K "floor" and "rug".
Everything else maps to ``other`` (0).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from mdjax.validate import fail
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary

#: Paper appendix F, class grouping (vocabulary name -> paper's member names).
GROUPS: dict[str, tuple[str, ...]] = {
    "bed": ("bed", "bedframe"),
    "cabinet": ("cabinet", "wardrobe", "dresser", "chest of drawers"),
    "chair": ("chair", "armchair", "dining chair", "office chair", "small chair"),
    "microwave": ("microwave",),
    "plant": ("plant", "flower", "flowers"),
    "refrigerator": ("refrigerator", "fridge"),
    "shelf": ("shelf", "shelves", "bookshelf", "kitchen shelf"),
    "sink": ("sink",),
    "table": ("table", "coffee table", "side table", "end table", "dining table", "kitchen table"),
    "tv": ("television", "monitor", "crt screen"),
    "floor": ("floor", "rug"),
}

#: Paper name -> ADE20K-150 class name, where the names differ.
SYNONYMS: dict[str, str] = {
    "bookshelf": "bookcase",
    "office chair": "swivel chair",
    "television": "television receiver",
}

#: The resolved grouping: ADE20K-150 class id -> vocabulary name (SegFormer id order).
ADE20K_IDS: dict[int, str] = {
    7: "bed", 10: "cabinet", 35: "cabinet", 44: "cabinet",
    19: "chair", 30: "chair", 75: "chair",
    124: "microwave",
    17: "plant", 66: "plant",
    50: "refrigerator",
    24: "shelf", 62: "shelf",
    47: "sink",
    15: "table", 64: "table",
    89: "tv", 141: "tv", 143: "tv",
    3: "floor", 28: "floor",
}

#: Paper names without an ADE20K-150 class of their own.
UNMATCHED: tuple[str, ...] = (
    "bedframe", "dresser", "dining chair", "small chair", "flowers", "fridge", "shelves",
    "kitchen shelf", "side table", "end table", "dining table", "kitchen table",
)

NUM_ADE20K = 150


def resolve(id2label: dict, groups: dict[str, tuple[str, ...]] = GROUPS,
            synonyms: dict[str, str] = SYNONYMS) -> tuple[dict[int, str], tuple[str, ...]]:
    """Resolves the grouping against a label list: ``(id -> group, unmatched paper names)``.

    Args:
      id2label: SegFormer ``config.id2label`` (keys int or str, names compared stripped, lower case).
    """
    by_name = {str(v).strip().lower(): int(k) for k, v in id2label.items()}
    out, missing = {}, []
    for group, names in groups.items():
        for name in names:
            key = synonyms.get(name, name)
            if key in by_name:
                out[by_name[key]] = group
            else:
                missing.append(name)
    return out, tuple(missing)


def load_id2label(path) -> dict[int, str]:
    """Reads an ``id2label`` JSON (e.g. ``ade20k_id2label.json``)."""
    d = json.loads(Path(path).read_text())
    return {int(k): v for k, v in d.items()}


def lookup_table(vocab: Vocabulary = DEFAULT_VOCAB, *, ids: dict[int, str] = ADE20K_IDS,
                 num_classes: int = NUM_ADE20K) -> torch.Tensor:
    """``i64[num_classes]``: ADE20K id -> vocabulary label (``vocab.other`` when ungrouped)."""
    table = torch.full((num_classes,), vocab.other, dtype=torch.int64)
    for i, name in ids.items():
        table[i] = vocab.label_of(name)
    return table


def group_probs(probs, *, vocab: Vocabulary = DEFAULT_VOCAB, ids: dict[int, str] = ADE20K_IDS):
    """Sums ADE20K class probabilities into group probabilities.

    Args:
      probs: f[B 150 h w] softmax probabilities (any resolution).

    Returns:
      ``(group_probs f32[B G h w], group_labels i64[G])``: groups in vocabulary
      order (the groups named in ``ids``) and their vocabulary labels.
      Bilinear upsampling is linear, so grouping at logit resolution and then
      upsampling equals upsampling every class first.
    """
    p = probs if isinstance(probs, torch.Tensor) else torch.as_tensor(np.asarray(probs))
    if p.ndim == 3:
        p = p[None]
    if p.ndim != 4 or p.shape[1] < max(ids) + 1 or min(p.shape) == 0:
        fail("probs", f"shape [B {NUM_ADE20K} H W] (class probabilities)", f"shape {tuple(p.shape)}")
    if not p.dtype.is_floating_point or not bool(torch.isfinite(p).all()) or float(p.min()) < 0 or float(p.max()) > 1 + 1e-5:
        fail("probs", "finite probabilities in [0, 1]", f"dtype {p.dtype}")
    groups = sorted(set(ids.values()), key=vocab.label_of)
    gp = torch.stack([p[:, [i for i, g in ids.items() if g == name]].sum(1) for name in groups], 1)
    return gp.float(), torch.tensor([vocab.label_of(g) for g in groups])


def labels_from_group_probs(gp: torch.Tensor, group_labels: torch.Tensor, *, threshold: float = 0.25,
                            min_area: float = 0.005, vocab: Vocabulary = DEFAULT_VOCAB) -> torch.Tensor:
    """Binarise (``>= threshold``), drop masks under ``min_area`` of the image, resolve overlaps by
    the most probable group; pixels in no mask are ``vocab.other``. ``gp``: f[B G H W] -> i64[B H W]."""
    mask = gp >= threshold
    area = mask.flatten(2).float().mean(-1)  # [B G]
    mask &= (area >= min_area)[..., None, None]
    score = torch.where(mask, gp, torch.full_like(gp, -1.0))
    labels = group_labels[score.argmax(1)]
    return torch.where(mask.any(1), labels, torch.full_like(labels, vocab.other))


def labels_from_probs(probs, *, threshold: float = 0.25, min_area: float = 0.005,
                      vocab: Vocabulary = DEFAULT_VOCAB, ids: dict[int, str] = ADE20K_IDS) -> torch.Tensor:
    """Per-pixel vocabulary labels from ADE20K class probabilities (paper appendix F, Stage 2).

    Each group's probability is the sum of its members' probabilities; a
    group's mask is ``prob >= threshold``; masks covering less than
    ``min_area`` of the image are dropped; where masks overlap the most
    probable group wins; pixels in no mask are ``other``.

    Args:
      probs: f[B 150 H W] softmax probabilities (already at image resolution).
      threshold: binarisation threshold (0.25).
      min_area: smallest kept segment as a fraction of the image (0.005).

    Returns:
      i64[B H W] vocabulary labels.

    Raises:
      ValueError: wrong shape, non-finite or out-of-range probabilities.
    """
    gp, gl = group_probs(probs, vocab=vocab, ids=ids)
    return labels_from_group_probs(gp, gl, threshold=threshold, min_area=min_area, vocab=vocab)
