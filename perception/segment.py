"""Segmentation backend: SegFormer (ADE20K, 150 classes) -> vocabulary label maps (paper appendix F, Stage 2).

Pre-processing: RGB to [0, 1], bilinear (antialiased) resize to
``size × size`` (640), ImageNet normalisation (SegFormer's processor
defaults: mean 0.485, 0.456, 0.406; std 0.229, 0.224, 0.225). Post-processing
as the paper: softmax over the 150 classes at the logit resolution (1/4 of
the input), grouped into the vocabulary groups there (exact: bilinear
upsampling is linear), upsampled bilinearly to the image, binarised at
0.25, segments under 0.5 % of the image dropped
(:func:`perception.ade20k.labels_from_group_probs`).
"""

from __future__ import annotations

import gc

import torch
import torch.nn.functional as F

from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from perception import _checks, _hf
from perception.ade20k import group_probs, labels_from_group_probs

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def preprocess(images: torch.Tensor, size: int) -> torch.Tensor:
    """``[B H W 3]`` (u8, or float in [0, 1]) -> ``f32[B 3 size size]`` SegFormer pixel values."""
    x = (images.float() / 255.0 if images.dtype == torch.uint8 else images.float()).permute(0, 3, 1, 2)
    x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return (x - torch.tensor(MEAN)[:, None, None]) / torch.tensor(STD)[:, None, None]


class SegFormerSegmenter:
    """Runner backend ``segment``: ``outpaint.images`` u8[N H W 3] -> ``labels`` i64[N H W].

    Args:
      model_dir: local folder of a ``SegformerForSemanticSegmentation`` checkpoint.
      model: an already built model (tests: tiny random configs); overrides ``model_dir``.
      size: square working resolution (640).
      threshold, min_area: mask binarisation and smallest kept segment (fraction of the image).
      batch_size: images per forward pass.
    """

    name = "segment"

    def __init__(self, model_dir=None, *, model=None, size: int = 640, threshold: float = 0.25,
                 min_area: float = 0.005, batch_size: int = 16, vocab: Vocabulary = DEFAULT_VOCAB):
        self.model_dir, self._given, self.model = model_dir, model, model
        self.size, self.threshold, self.min_area, self.batch_size, self.vocab = size, threshold, min_area, batch_size, vocab

    def config(self) -> dict:
        return {"model_dir": None if self.model_dir is None else str(self.model_dir), "size": self.size,
                "threshold": self.threshold, "min_area": self.min_area}

    def load(self) -> None:
        if self.model is None:
            tf = _hf.require_transformers()
            self.model = _hf.from_pretrained_local(tf.SegformerForSemanticSegmentation, self.model_dir,
                                                   field="models.segment")

    def release(self) -> None:
        if self._given is None:
            self.model = None
            gc.collect()

    @torch.no_grad()
    def segment(self, images) -> torch.Tensor:
        """``u8[B H W 3]`` (or float in [0, 1]) -> ``i64[B H W]`` vocabulary labels."""
        if self.model is None:
            self.load()
        img = _checks.as_image(images)
        out = []
        for i in range(0, img.shape[0], self.batch_size):
            h, w = img.shape[1:3]
            x = preprocess(img[i:i + self.batch_size], self.size)
            logits = self.model(pixel_values=x).logits  # [b 150 size/4 size/4]
            gp, gl = group_probs(logits.float().softmax(1), vocab=self.vocab)
            gp = F.interpolate(gp, size=(h, w), mode="bilinear", align_corners=False)
            out.append(labels_from_group_probs(gp, gl, threshold=self.threshold, min_area=self.min_area, vocab=self.vocab))
        return torch.cat(out)

    def run(self, query, inputs):
        return {"labels": self.segment(inputs["outpaint.images"]).numpy()}
