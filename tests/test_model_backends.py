"""Gate (Qwen2.5-VL) and outpainting (FLUX.1-Fill) backends, built from tiny random configs of the real classes.

Every model is saved with ``save_pretrained`` and loaded back through the
backend from its folder, offline. References: the room log-likelihood is
recomputed token by token from the model's logits on hand-built inputs; the
gate score from the paper's table (``PRIOR_PERCENT``); the outpainting plan
from its arithmetic; the chain end to end against a planted floor.
"""

from __future__ import annotations

import math
import os
import types

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # read once, when huggingface_hub is first imported
transformers = pytest.importorskip("transformers", reason="model backends need transformers (the 'models' extra)")
diffusers = pytest.importorskip("diffusers", reason="the outpainting backend needs diffusers (the 'models' extra)")

from mdjax.synthdoor.prior import PRIOR_PERCENT  # noqa: E402
from mdjax.tasks import ROOMS  # noqa: E402
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB  # noqa: E402
from perception.gate import (GAMMA, ROOM_QUESTION, QwenRoomGate, accepted_prompt, chat_text,  # noqa: E402
                             gate_score, room_phrase)
from perception.outpaint import FluxOutpainter, PromptEmbeds, keep_mask, plan_outpaint  # noqa: E402

SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>", "<|image_pad|>",
           "<|video_pad|>"]


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    """Hub offline mode even if huggingface_hub was imported before this module set the variable."""
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)


def byte_vocab():
    from tokenizers.pre_tokenizers import ByteLevel

    return {c: i for i, c in enumerate(sorted(ByteLevel.alphabet()))}


def tiny_qwen_dir(path):
    """A Qwen2.5-VL folder: byte-level tokenizer with the vision tokens, PIL image processor, random model."""
    vocab, merges = byte_vocab(), []
    for word in ("bathroom", "bedroom", "kitchen", "living"):  # one token each; "Ġroom" and "office" stay bytes
        for j in range(2, len(word) + 1):
            if word[:j] not in vocab:
                merges.append((word[:j - 1], word[j - 1]))
                vocab[word[:j]] = len(vocab)
    tok = transformers.Qwen2Tokenizer(vocab=vocab, merges=merges)
    tok.add_special_tokens({"additional_special_tokens": SPECIAL[1:]})
    ids = {s: tok.convert_tokens_to_ids(s) for s in SPECIAL}
    cfg = transformers.Qwen2_5_VLConfig(
        text_config=dict(vocab_size=300, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                         num_key_value_heads=1, max_position_embeddings=512, bos_token_id=0, eos_token_id=0,
                         pad_token_id=0, rope_parameters={"rope_type": "default", "mrope_section": [4, 2, 2],
                                                          "rope_theta": 10000.0}),
        vision_config=dict(depth=2, hidden_size=32, intermediate_size=64, num_heads=2, out_hidden_size=32, patch_size=14,
                           spatial_merge_size=2, temporal_patch_size=2, window_size=56, fullatt_block_indexes=[1]),
        image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"])
    torch.manual_seed(0)
    model = transformers.Qwen2_5_VLForConditionalGeneration(cfg).eval()
    with torch.no_grad():  # a larger output scale so the five rooms' scores differ visibly
        model.lm_head.weight.mul_(20.0)
    tok.save_pretrained(path)
    transformers.Qwen2VLImageProcessorPil(min_pixels=28 * 28, max_pixels=56 * 56 * 2).save_pretrained(path)
    model.save_pretrained(path)
    return path


def tiny_flux_pipe():
    torch.manual_seed(0)
    vae = diffusers.AutoencoderKL(in_channels=3, out_channels=3, down_block_types=["DownEncoderBlock2D"] * 2,
                                  up_block_types=["UpDecoderBlock2D"] * 2, block_out_channels=[8, 16], layers_per_block=1,
                                  latent_channels=4, norm_num_groups=4, use_quant_conv=False, use_post_quant_conv=False,
                                  shift_factor=0.0609, scaling_factor=1.5035)
    vs = 2  # 2 ** (len(block_out_channels) - 1)
    tr = diffusers.FluxTransformer2DModel(patch_size=1, in_channels=8 * 4 + 4 * vs * vs, out_channels=4 * 4, num_layers=1,
                                          num_single_layers=1, attention_head_dim=16, num_attention_heads=2,
                                          joint_attention_dim=32, pooled_projection_dim=32, guidance_embeds=True,
                                          axes_dims_rope=[4, 6, 6])
    clip = transformers.CLIPTextModel(transformers.CLIPTextConfig(
        vocab_size=1000, hidden_size=32, intermediate_size=37, num_hidden_layers=2, num_attention_heads=4,
        projection_dim=32, max_position_embeddings=77, bos_token_id=0, eos_token_id=2, pad_token_id=1)).eval()
    t5 = transformers.T5EncoderModel(transformers.T5Config(vocab_size=1000, d_model=32, d_kv=8, d_ff=37, num_layers=2,
                                                           num_heads=4, relative_attention_num_buckets=8)).eval()
    bv = byte_vocab()
    cv = dict(bv, **{c + "</w>": 258 + i for i, c in enumerate(sorted(bv))}, **{"<|startoftext|>": 600, "<|endoftext|>": 601})
    ctok = transformers.CLIPTokenizer(vocab=cv, merges=[], model_max_length=77)
    ttok = transformers.T5Tokenizer(vocab=[("<pad>", 0.0), ("</s>", 0.0), ("<unk>", 0.0), ("▁", -1.0)]
                                    + [(chr(c), -1.0) for c in range(33, 127)], extra_ids=0)
    return diffusers.FluxFillPipeline(scheduler=diffusers.FlowMatchEulerDiscreteScheduler(), vae=vae, text_encoder=clip,
                                      tokenizer=ctok, text_encoder_2=t5, tokenizer_2=ttok, transformer=tr)


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory):
    return tiny_qwen_dir(tmp_path_factory.mktemp("models") / "gate")


@pytest.fixture(scope="module")
def flux_dir(tmp_path_factory):
    p = tmp_path_factory.mktemp("models") / "outpaint"
    tiny_flux_pipe().save_pretrained(p)
    return p


def crop(h=40, w=56, seed=0):
    yy, xx = np.mgrid[:h, :w]
    base = 128 + 90 * np.sin(xx / 5.0 + seed)[..., None] * np.cos(yy / 4.0)[..., None] * np.array([1.0, 0.6, -0.8])
    return base.clip(0, 255).astype(np.uint8)


# ---------------------------------------------------------------- gate


def brute_force_loglik(model_dir, model, image, room):
    """Σ_j log p(a_j | prefix, a_<j), one forward per answer token, inputs built here by hand."""
    tok = transformers.AutoTokenizer.from_pretrained(str(model_dir))
    px = transformers.Qwen2VLImageProcessorPil.from_pretrained(str(model_dir))(images=[image], return_tensors="pt")
    n_img = int(px["image_grid_thw"][0].prod()) // 4  # spatial_merge_size² image patches per token
    text = chat_text(ROOM_QUESTION).replace("<|image_pad|>", "<|image_pad|>" * n_img)
    prefix = tok(text)["input_ids"]
    answer = tok(room_phrase(room), add_special_tokens=False)["input_ids"]
    img_id = tok.convert_tokens_to_ids("<|image_pad|>")
    total = 0.0
    with torch.no_grad():
        for j, a in enumerate(answer):
            ids = torch.tensor([prefix + answer[:j]])
            out = model(input_ids=ids, attention_mask=torch.ones_like(ids), mm_token_type_ids=(ids == img_id).long(),
                        pixel_values=px["pixel_values"], image_grid_thw=px["image_grid_thw"])
            total += float(torch.log_softmax(out.logits[0, -1].double(), -1)[a])
    return total, prefix


def test_gate_posterior_is_the_softmax_of_brute_force_room_logliks(qwen_dir):
    gate = QwenRoomGate(qwen_dir)
    gate.load()
    img = crop()
    ll = gate.room_loglik(img)
    ref = []
    for room in ROOMS:
        v, prefix = brute_force_loglik(qwen_dir, gate.model, img, room)
        ref.append(v)
    enc = gate.processor(images=[img], text=[chat_text(ROOM_QUESTION)], return_tensors="pt")
    assert enc["input_ids"][0].tolist() == prefix  # the processor's tokens = the hand-built ones
    np.testing.assert_allclose(ll, ref, rtol=0, atol=1e-4)
    assert np.ptp(ll) > 0.1  # the rooms are told apart (not a degenerate uniform model)

    res = gate.score(img, "sink", evidence="tiled floor")
    post_ref = np.exp(np.array(ref) - max(ref)) / np.exp(np.array(ref) - max(ref)).sum()
    np.testing.assert_allclose(res.posterior, post_ref, atol=1e-6)
    assert abs(res.posterior.sum() - 1) < 1e-12
    s_ref = sum(post_ref[j] * PRIOR_PERCENT["sink"][j] / 100.0 for j in range(5))
    assert abs(res.score - s_ref) < 1e-6
    assert res.room == ROOMS[int(np.argmax(ref))]
    gate.release()
    assert gate.model is None


def test_gate_threshold_and_fixed_prompt(qwen_dir):
    gate = QwenRoomGate(qwen_dir, evidence_tokens=6)
    img = crop(seed=1)
    s = gate.score(img, "chair", evidence="x").score
    gate.gamma = s + 1e-9
    rej = gate.score(img, "chair")
    assert not rej.accept and rej.prompt == "" and rej.evidence == ""
    gate.gamma = s - 1e-9
    a1, a2 = gate.score(img, "chair"), gate.score(img, "chair")  # evidence written by the VLM (greedy)
    assert a1.accept and a1.prompt == a2.prompt and a1.evidence == a2.evidence
    assert a1.prompt == accepted_prompt(a1.room, "chair", a1.evidence)
    given = gate.score(img, "chair", evidence="  a white door frame and a wooden floor ")
    assert room_phrase(given.room) in given.prompt and "chair" in given.prompt
    assert "a white door frame and a wooden floor." in given.prompt
    assert QwenRoomGate().gamma == GAMMA == 0.40


def test_gate_score_against_the_table():
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = rng.dirichlet(np.ones(5))
        for o in DEFAULT_CLASSES:
            assert abs(gate_score(p, o) - float(np.dot(p, PRIOR_PERCENT[o])) / 100.0) < 1e-12
    with pytest.raises(ValueError, match="target"):
        gate_score(np.full(5, 0.2), "sofa")
    with pytest.raises(ValueError, match="posterior"):
        gate_score(np.full(5, 0.3), "bed")


def test_gate_missing_and_incomplete_dirs(tmp_path, qwen_dir):
    with pytest.raises(ValueError, match="models.gate.*existing local model directory"):
        QwenRoomGate(tmp_path / "nope").load()
    half = tmp_path / "half"
    half.mkdir()
    for f in ("config.json", "model.safetensors", "tokenizer.json"):
        (half / f).write_bytes((qwen_dir / f).read_bytes())
    with pytest.raises(ValueError, match="missing preprocessor_config.json"):
        QwenRoomGate(half).load()
    with pytest.raises(ValueError, match="extra.crop"):
        QwenRoomGate(qwen_dir).run(types.SimpleNamespace(id="q", object="bed", extra={}), {})


# ---------------------------------------------------------------- outpaint plan


def test_plan_is_500_px_per_side_in_two_stages_at_768():
    plans = plan_outpaint(512, 384)
    assert [(p.in_width, p.left, p.right, p.out_width) for p in plans] == [(384, 250, 250, 884), (884, 250, 250, 1384)]
    for p in plans:
        assert p.work_height % 16 == 0 and p.work_width % 16 == 0
        assert abs(p.work_height * p.work_width / 768 ** 2 - 1) < 0.06  # about 768² pixels
        assert abs(p.work_width / p.work_height - p.out_width / p.height) < 0.1  # aspect kept
    odd = plan_outpaint(100, 100, expand=7, stages=3)
    assert [p.left for p in odd] == [3, 2, 2] and odd[-1].out_width == 114
    m = keep_mask(4, 6, 3)
    assert m.shape == (4, 12) and m[:, 3:9].all() and not m[:, :3].any() and not m[:, 9:].any()
    with pytest.raises(ValueError, match="expand"):
        plan_outpaint(10, 10, expand=0)


class Spy:
    """Records each pipeline call's arguments; returns the image it was given (no denoising)."""

    vae_scale_factor = 8
    text_encoder = text_encoder_2 = "stand-in"

    def __init__(self):
        self.calls, self.prompts = [], []

    def encode_prompt(self, prompt, **kw):
        self.prompts.append(prompt)
        return torch.zeros(1, 3, 8), torch.zeros(1, 4), None

    def set_progress_bar_config(self, **kw):
        pass

    def __call__(self, **kw):
        self.calls.append(kw)
        return types.SimpleNamespace(images=kw["image"].float())


def test_pipeline_calls_follow_the_paper_settings():
    spy = Spy()
    op = FluxOutpainter(pipe=spy, progress=False)
    emb = PromptEmbeds(torch.zeros(1, 3, 8), torch.zeros(1, 4))
    out = op.outpaint(crop(96, 64), [41, 45, 49], embeds=emb)
    assert out.shape == (3, 96, 64 + 1000, 3) and out.dtype == np.uint8
    assert len(spy.calls) == 3 * 2  # one call per sample and stage
    for c in spy.calls:
        assert c["num_inference_steps"] == 25 and c["guidance_scale"] == 30.0
        assert c["height"] % 16 == 0 and c["width"] % 16 == 0
        assert abs(c["height"] * c["width"] / 768 ** 2 - 1) < 0.06
        assert c["image"].shape[-2:] == c["mask_image"].shape[-2:] == (c["height"], c["width"])
    seeds = [c["generator"][0].initial_seed() for c in spy.calls]
    assert seeds == [41, 41, 45, 45, 49, 49]
    # stage 1 repaints the outer working columns only; the crop's columns are kept
    m = spy.calls[0]["mask_image"][0, 0]
    w1 = spy.calls[0]["width"]
    assert bool(m[:, 0].all()) and bool(m[:, -1].all()) and not bool(m[:, w1 // 2].any())


# ---------------------------------------------------------------- outpaint with the tiny FLUX


@pytest.fixture(scope="module")
def outpainter(flux_dir):
    op = FluxOutpainter(flux_dir, expand=24, stages=2, steps=2, working_size=48, max_sequence_length=16, progress=False)
    op.load()
    return op


def test_outpaint_from_local_dir_keeps_the_crop_and_is_seeded(outpainter):
    img = crop(32, 40)
    out = outpainter.outpaint(img, [41, 45], prompt="a kitchen with a sink")
    assert out.shape == (2, 32, 40 + 48, 3) and out.dtype == np.uint8
    keep = keep_mask(32, 40, 24)
    assert np.array_equal(out[:, keep], np.broadcast_to(img.reshape(-1, 3), (2, keep.sum(), 3)))
    assert (out[:, ~keep] != 128).any()  # the new columns were generated, not the grey fill
    assert not np.array_equal(out[0], out[1])  # seeds 41 and 45 differ
    again = outpainter.outpaint(img, [45], prompt="a kitchen with a sink")
    assert np.array_equal(again[0], out[1])  # a sample depends on its own seed only
    emb = outpainter.encode_prompt("a kitchen with a sink")
    assert np.array_equal(outpainter.outpaint(img, [41], embeds=emb)[0], out[0])  # precomputed embeddings


def test_batched_samples_equal_single_ones(outpainter):
    img = crop(32, 40, seed=3)
    batched = FluxOutpainter(pipe=outpainter.pipe, expand=24, stages=2, steps=2, working_size=48, batch_size=2,
                             max_sequence_length=16, progress=False)
    emb = outpainter.encode_prompt("an office")
    a = outpainter.outpaint(img, [41, 45, 49], embeds=emb)
    b = batched.outpaint(img, [41, 45, 49], embeds=emb)
    assert np.abs(a.astype(np.int16) - b).max() <= 1  # float rounding of batched matmuls at most


def test_outpaint_without_text_encoders_uses_saved_embeddings(outpainter, flux_dir, tmp_path):
    emb = outpainter.encode_prompt("a bedroom")
    emb.save(tmp_path / "e.npz")
    op = FluxOutpainter(flux_dir, expand=24, stages=2, steps=2, working_size=48, text_encoders=False, progress=False)
    op.load()
    assert op.pipe.text_encoder is None and op.pipe.text_encoder_2 is None
    img = crop(32, 40, seed=2)
    got = op.outpaint(img, [41], embeds=PromptEmbeds.load(tmp_path / "e.npz"))
    assert np.array_equal(got, outpainter.outpaint(img, [41], embeds=emb))
    with pytest.raises(ValueError, match="without text encoders"):
        op.outpaint(img, [41], prompt="a bedroom")


def test_outpaint_missing_and_incomplete_dirs(tmp_path, flux_dir):
    with pytest.raises(ValueError, match="models.outpaint.*existing local pipeline directory"):
        FluxOutpainter(tmp_path / "nope").load()
    half = tmp_path / "half"
    half.mkdir()
    (half / "model_index.json").write_text((flux_dir / "model_index.json").read_text())
    (half / "vae").mkdir()
    (half / "vae" / "config.json").write_text((flux_dir / "vae" / "config.json").read_text())
    with pytest.raises(ValueError, match=r"missing transformer/, vae/diffusion_pytorch_model.safetensors"):
        FluxOutpainter(half).load()
    with pytest.raises(ValueError, match="text_encoder/"):
        FluxOutpainter(half, text_encoders=True).load()
    with pytest.raises(ValueError, match="prompt/embeds"):
        FluxOutpainter(pipe=Spy()).outpaint(crop(), [41])


# ---------------------------------------------------------------- the chain


def planted_segformer():
    """Tiny SegFormer whose classifier says ADE20K "floor" (id 3) everywhere."""
    torch.manual_seed(0)
    cfg = transformers.SegformerConfig(num_encoder_blocks=2, depths=[1, 1], sr_ratios=[2, 1], hidden_sizes=[8, 16],
                                       patch_sizes=[7, 3], strides=[4, 2], num_attention_heads=[1, 2], mlp_ratios=[2, 2],
                                       decoder_hidden_size=16, num_labels=150)
    m = transformers.SegformerForSemanticSegmentation(cfg).eval()
    with torch.no_grad():
        m.decode_head.classifier.weight.zero_()
        m.decode_head.classifier.bias.zero_()
        m.decode_head.classifier.bias[3] = 10.0
    return m


def planted_depthpro(inv: float):
    """Tiny DepthPro whose head outputs the canonical inverse depth ``inv`` everywhere."""
    torch.manual_seed(0)
    dino = dict(model_type="dinov2", hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                image_size=32, patch_size=16)
    cfg = transformers.DepthProConfig(patch_size=32, fusion_hidden_size=16, intermediate_hook_ids=[1, 0],
                                      intermediate_feature_dims=[16, 16], scaled_images_feature_dims=[32, 32, 16],
                                      use_fov_model=False, image_model_config=dino, patch_model_config=dino,
                                      fov_model_config=dino)
    m = transformers.DepthProForDepthEstimation(cfg).eval()
    with torch.no_grad():
        last = m.head.layers[4]
        last.weight.zero_()
        last.bias.fill_(inv)
    return m


def test_tiny_chain_gate_outpaint_segment_depth_lift(tmp_path, qwen_dir, flux_dir):
    from perception.chain import LiftSettings
    from perception.depth import DepthProEstimator
    from perception.runner import LiftStage, Query, run_shard
    from perception.segment import SegFormerSegmenter

    models = tmp_path / "models"
    planted_segformer().save_pretrained(models / "segment")
    inv = 0.5
    planted_depthpro(inv).save_pretrained(models / "depth")
    h, w, e = 32, 40, 24
    np.save(tmp_path / "crop.npy", crop(h, w))
    fx = 40.0
    intr = [fx, fx, (w + 2 * e - 1) / 2, (h - 1) / 2]  # intrinsics of the outpainted canvas
    q = Query("q0", "chair", "living_room", num_samples=2, extra={"crop": "crop.npy", "intrinsics": intr,
                                                                  "evidence": "a wooden floor"})
    stages = [QwenRoomGate(qwen_dir, gamma=0.0, root=tmp_path),
              FluxOutpainter(flux_dir, expand=e, stages=2, steps=2, working_size=48, max_sequence_length=16,
                             root=tmp_path, progress=False),
              SegFormerSegmenter(models / "segment", size=64), DepthProEstimator(models / "depth"),
              LiftStage(LiftSettings(pixel_stride=2, voxel_size=0.0, outlier_neighbors=0))]
    m = run_shard([q], tmp_path / "out", stages, progress=False)
    entry = m["queries"]["q0"]
    assert entry["status"] == "complete" and entry["gate"]["accept"] is True
    assert "chair" in entry["prompt"] and "a wooden floor." in entry["prompt"]
    assert set(entry["timings_s"]) == {"gate", "outpaint", "segment", "depth", "lift"}
    with np.load(tmp_path / "out" / "q0" / "outpaint.npz") as z:
        assert z["images"].shape == (2, h, w + 2 * e, 3) and z["seeds"].tolist() == [41, 45]
    with np.load(tmp_path / "out" / "q0" / "lift.npz") as z:
        pts, counts, floor_h = z["points"], z["counts"], z["floor_height"]
    # planted: every pixel floor at z-depth fx / (inv · W): the camera sits that high above the floor
    depth = fx / (inv * (w + 2 * e))
    np.testing.assert_allclose(floor_h, depth, rtol=1e-4)
    valid = pts[..., 3] >= 0
    assert counts.tolist() == valid.sum(1).tolist() and counts.min() > 0
    assert (pts[..., 3][valid] == DEFAULT_VOCAB.floor).all() and np.abs(pts[..., 2][valid]).max() < 1e-4
    assert math.isclose(float(np.asarray(m["queries"]["q0"]["gate"]["score"])),
                        float(np.load(tmp_path / "out" / "q0" / "gate.npz")["score"]), rel_tol=1e-12)


def test_rejected_queries_skip_generation(tmp_path, qwen_dir):
    from perception.runner import Query, run_shard

    img = crop(seed=4)
    np.save(tmp_path / "crop.npy", img)
    gate = QwenRoomGate(qwen_dir, evidence_tokens=4, root=tmp_path)
    s_bed, s_cab = gate.score(img, "bed", evidence="x").score, gate.score(img, "cabinet", evidence="x").score
    assert s_bed != s_cab
    gate.gamma = (s_bed + s_cab) / 2
    spy = Spy()
    qs = [Query(o, o, "bedroom", num_samples=1, extra={"crop": "crop.npy"}) for o in ("bed", "cabinet")]
    m = run_shard(qs, tmp_path / "out", [gate, FluxOutpainter(pipe=spy, expand=16, root=tmp_path, progress=False)],
                  progress=False)
    hi, lo = ("bed", "cabinet") if s_bed > s_cab else ("cabinet", "bed")
    assert m["queries"][hi]["status"] == "complete" and m["queries"][hi]["gate"]["accept"] is True
    assert m["queries"][lo]["status"] == "rejected" and m["queries"][lo]["gate"]["accept"] is False
    assert (tmp_path / "out" / hi / "outpaint.npz").exists() and not (tmp_path / "out" / lo / "outpaint.npz").exists()
    assert len(spy.calls) == 2 and m["queries"][lo].get("prompt", "") == ""
    assert spy.prompts == [m["queries"][hi]["prompt"]]  # the gate's prompt reaches the outpainter
