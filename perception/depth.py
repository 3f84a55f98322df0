"""Depth backend: DepthPro with the FOV head off and known intrinsics (paper appendix F, Stage 3).

Pre-processing (hand-written: the stock image processor needs torchvision):
RGB to [0, 1], normalised with mean = std = 0.5, bilinear resize to the
model's native square ``patch_size / min(scaled_images_ratios)`` (1536
for the released model). ``predicted_depth`` is inverse depth in canonical
units; resized bilinearly back to the image, metric depth along the optical
axis is ``fx / (inv · W)`` for an image of width W and known focal fx
(pixels). Non-positive inverse depth gives 0 (missing).
"""

from __future__ import annotations

import gc

import torch
import torch.nn.functional as F

from mdjax.validate import fail
from perception import _checks, _hf
from perception.camera import Intrinsics


def native_size(config) -> int:
    """The square input size a DepthPro config expects."""
    return int(round(config.patch_size / min(config.scaled_images_ratios)))


class DepthProEstimator:
    """Runner backend ``depth``: ``outpaint.images`` u8[N H W 3] -> ``depth`` f32[N H W] metres.

    Args:
      model_dir: local folder of a ``DepthProForDepthEstimation`` checkpoint.
      model: an already built model (tests); overrides ``model_dir``.
      batch_size: images per forward pass.
    """

    name = "depth"

    def __init__(self, model_dir=None, *, model=None, batch_size: int = 4):
        self.model_dir, self._given, self.model, self.batch_size = model_dir, model, model, batch_size

    def config(self) -> dict:
        return {"model_dir": None if self.model_dir is None else str(self.model_dir), "fov_head": False}

    def load(self) -> None:
        if self.model is None:
            tf = _hf.require_transformers()
            p = _hf.check_model_dir(self.model_dir, field="models.depth")
            cfg = tf.DepthProConfig.from_pretrained(str(p), local_files_only=True)
            cfg.use_fov_model = False
            try:
                self.model = tf.DepthProForDepthEstimation.from_pretrained(str(p), config=cfg, local_files_only=True,
                                                                          use_kernels=False).eval()
            except (OSError, ValueError) as e:
                raise ValueError(f"models.depth: could not load DepthPro from {p}: {e}") from None

    def release(self) -> None:
        if self._given is None:
            self.model = None
            gc.collect()

    @torch.no_grad()
    def estimate(self, images, intr: Intrinsics) -> torch.Tensor:
        """``u8[B H W 3]`` images with intrinsics ``intr`` -> ``f32[B H W]`` z-depth in metres (0 missing)."""
        if not isinstance(intr, Intrinsics):
            fail("intrinsics", "a perception.camera.Intrinsics", type(intr).__name__)
        if self.model is None:
            self.load()
        img = _checks.as_image(images)
        n = native_size(self.model.config)
        out = []
        for i in range(0, img.shape[0], self.batch_size):
            x = img[i:i + self.batch_size]
            x = (x.float() / 255.0 if x.dtype == torch.uint8 else x.float()).permute(0, 3, 1, 2)
            h, w = x.shape[-2:]
            x = F.interpolate((x - 0.5) / 0.5, size=(n, n), mode="bilinear", align_corners=False)
            inv = self.model(pixel_values=x).predicted_depth.float()  # [b n n] canonical inverse depth
            inv = F.interpolate(inv[:, None], size=(h, w), mode="bilinear", align_corners=False)[:, 0]
            ok = torch.isfinite(inv) & (inv > 0)
            out.append(torch.where(ok, intr.fx / (torch.where(ok, inv, torch.ones_like(inv)) * w), torch.zeros_like(inv)))
        return torch.cat(out)

    def run(self, query, inputs):
        intr = query.extra.get("intrinsics")
        if intr is None or len(intr) != 4:
            fail(f"query[{query.id}].extra.intrinsics", "[fx, fy, cx, cy]", intr)
        return {"depth": self.estimate(inputs["outpaint.images"], Intrinsics(*intr)).numpy()}
