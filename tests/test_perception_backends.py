"""Model backends built from tiny random configs of the real transformers classes (offline, CPU)."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

transformers = pytest.importorskip("transformers", reason="model backends need transformers (the perception extra)")

from perception.camera import Intrinsics  # noqa: E402
from perception.depth import DepthProEstimator, native_size  # noqa: E402
from perception.runner import Query, run_shard  # noqa: E402
from perception.segment import SegFormerSegmenter  # noqa: E402

DINO = dict(model_type="dinov2", hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
            image_size=32, patch_size=16)


def tiny_segformer():
    torch.manual_seed(0)
    cfg = transformers.SegformerConfig(num_encoder_blocks=2, depths=[1, 1], sr_ratios=[2, 1], hidden_sizes=[8, 16],
                                       patch_sizes=[7, 3], strides=[4, 2], num_attention_heads=[1, 2], mlp_ratios=[2, 2],
                                       decoder_hidden_size=16, num_labels=150)
    return transformers.SegformerForSemanticSegmentation(cfg).eval()


def tiny_depthpro():
    torch.manual_seed(0)
    cfg = transformers.DepthProConfig(patch_size=32, fusion_hidden_size=16, intermediate_hook_ids=[1, 0],
                                      intermediate_feature_dims=[16, 16], scaled_images_feature_dims=[32, 32, 16],
                                      use_fov_model=False, image_model_config=DINO, patch_model_config=DINO,
                                      fov_model_config=DINO)
    return transformers.DepthProForDepthEstimation(cfg).eval()


def images(b=2, h=48, w=80, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


def test_segformer_from_local_dir(tmp_path):
    tiny_segformer().save_pretrained(tmp_path / "seg")
    seg = SegFormerSegmenter(tmp_path / "seg", size=64, min_area=0.0)
    seg.load()
    lab = seg.segment(images())
    assert lab.shape == (2, 48, 80) and lab.dtype == torch.int64
    assert int(lab.min()) >= 0 and int(lab.max()) <= 11
    seg.release()
    assert seg.model is None


def test_missing_or_incomplete_model_dirs(tmp_path):
    with pytest.raises(ValueError, match="models.segment.*existing local model directory"):
        SegFormerSegmenter(tmp_path / "nope").load()
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="missing model.safetensors"):
        DepthProEstimator(tmp_path / "half").load()


def test_depthpro_from_local_dir(tmp_path):
    tiny_depthpro().save_pretrained(tmp_path / "dp")
    est = DepthProEstimator(tmp_path / "dp")
    est.load()
    assert native_size(est.model.config) == 128 and est.model.config.use_fov_model is False
    d = est.estimate(images(), Intrinsics(60.0, 60.0, 39.5, 23.5))
    assert d.shape == (2, 48, 80) and bool(torch.isfinite(d).all()) and float(d.min()) >= 0


def test_depthpro_inverse_depth_to_metres():
    # a stand-in with DepthPro's interface and a constant canonical inverse depth c: depth = fx / (c · W)
    class Const(torch.nn.Module):
        config = types.SimpleNamespace(patch_size=32, scaled_images_ratios=[0.25, 0.5, 1])

        def forward(self, pixel_values):
            assert pixel_values.shape[-2:] == (128, 128)
            assert float(pixel_values.min()) >= -1 and float(pixel_values.max()) <= 1
            return types.SimpleNamespace(predicted_depth=torch.full((pixel_values.shape[0], 128, 128), 0.25))

    d = DepthProEstimator(model=Const()).estimate(images(w=80), Intrinsics(60.0, 60.0, 39.5, 23.5))
    assert torch.allclose(d, torch.full_like(d, 60.0 / (0.25 * 80)))


def test_model_chain_in_the_runner(tmp_path):
    seg, dp = tiny_segformer(), tiny_depthpro()
    seg.save_pretrained(tmp_path / "models" / "segment")
    dp.save_pretrained(tmp_path / "models" / "depth")

    class Outpaint:  # stand-in for FLUX: fixed-seed noise images, one per sample seed
        name = "outpaint"

        def config(self):
            return {"width": 80}

        def load(self):
            pass

        def release(self):
            pass

        def run(self, q, inputs):
            return {"images": np.stack([images(1, seed=s)[0] for s in q.seeds()])}

    q = Query("q0", "table", "kitchen", num_samples=2, extra={"intrinsics": [60.0, 60.0, 39.5, 23.5]})
    stages = [Outpaint(), SegFormerSegmenter(tmp_path / "models" / "segment", size=64),
              DepthProEstimator(tmp_path / "models" / "depth")]
    m = run_shard([q], tmp_path / "out", stages, progress=False)
    assert m["queries"]["q0"]["status"] == "complete"
    assert set(m["queries"]["q0"]["timings_s"]) == {"outpaint", "segment", "depth"}
    with np.load(tmp_path / "out" / "q0" / "depth.npz") as z:
        assert z["depth"].shape == (2, 48, 80)
    with np.load(tmp_path / "out" / "q0" / "segment.npz") as z:
        assert z["labels"].shape == (2, 48, 80)


def test_segformer_preprocessing_matches_the_reference_processor():
    from perception.segment import preprocess

    proc_cls = getattr(transformers, "SegformerImageProcessorPil", None) or transformers.SegformerImageProcessor
    yy, xx = np.mgrid[:96, :160]
    img = (127 + 100 * np.sin(xx / 9.0)[..., None] * np.cos(yy / 7.0)[..., None] * np.array([1, 0.5, -0.7]))
    img = img.clip(0, 255).astype(np.uint8)
    ref = proc_cls(size={"height": 64, "width": 64})(images=img, return_tensors="pt")["pixel_values"]
    x = preprocess(torch.tensor(img)[None], 64)
    # PIL's bilinear filter vs torch's antialiased bilinear on a smooth image (normalised units)
    assert float((ref - x).abs().max()) < 0.03


def test_perceive_with_tiny_models(tmp_path):
    from perception.cli import perceive

    tiny_segformer().save_pretrained(tmp_path / "models" / "segment")
    tiny_depthpro().save_pretrained(tmp_path / "models" / "depth")
    np.save(tmp_path / "a.npy", images(2))
    qf = tmp_path / "q.json"
    qf.write_text(__import__("json").dumps([{"id": "a", "object": "tv", "room": "office", "num_samples": 2,
                                             "extra": {"images": "a.npy", "intrinsics": [60.0, 60.0, 39.5, 23.5]}}]))
    # random weights give no floor: the lift stage refuses cleanly, earlier stages are kept for a resume
    with pytest.raises(ValueError, match="floor"):
        perceive(qf, tmp_path / "models", tmp_path / "out", progress=False)
    for stage in ("outpaint", "segment", "depth"):
        assert (tmp_path / "out" / "a" / f"{stage}.npz").exists()
    assert not (tmp_path / "out" / "a" / "lift.npz").exists()
