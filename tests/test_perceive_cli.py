"""``mdjax perceive`` end to end through the typer CLI with tiny random models of the real classes.

Gate (Qwen2.5-VL) -> FLUX.1-Fill -> SegFormer -> DepthPro -> lift, all loaded from
``MODELS/{gate,outpaint,segment,depth}`` written with ``save_pretrained``. References: a planted γ
between two queries' gate scores (one accepted, one rejected, one rejected but GT-present and kept);
the seed of a sample by outpainting it again on its own; the lifted floor height and the
camera-frame extent of the points against the planted constant depth and the canvas intrinsics;
resume after a kill by forbidding the finished stages' models to load.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("transformers", reason="model backends need transformers (the 'models' extra)")
pytest.importorskip("diffusers", reason="the outpainting backend needs diffusers (the 'models' extra)")

from test_model_backends import (
    crop,
    planted_depthpro,
    planted_segformer,
    tiny_flux_pipe,
    tiny_qwen_dir,
)
from typer.testing import CliRunner

from mdjax.cli import app
from mdjax.io import load_worlds
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB
from perception.depth import DepthProEstimator
from perception.gate import QwenRoomGate, accepted_prompt
from perception.outpaint import FluxOutpainter, PromptEmbeds
from perception.segment import SegFormerSegmenter

H, W, E = 32, 40, 24  # crop height, width; columns outpainted on each side
FX, INV = 40.0, 0.5  # focal (px); the planted DepthPro's canonical inverse depth
FLUX_OPTS = ["--expand", str(E), "--steps", "2", "--working-size", "48"]


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    tiny_qwen_dir(root / "gate")
    tiny_flux_pipe().save_pretrained(root / "outpaint")
    planted_segformer().save_pretrained(root / "segment")
    planted_depthpro(INV).save_pretrained(root / "depth")
    return root


@pytest.fixture(scope="module")
def planted(models):
    """The crop, and two objects with gate scores s_hi > s_lo (computed by the gate directly)."""
    img = crop(H, W)
    gate = QwenRoomGate(models / "gate")
    res = {o: gate.score(img, o, evidence="x") for o in DEFAULT_CLASSES}
    gate.release()
    hi, lo = max(res, key=lambda o: res[o].score), min(res, key=lambda o: res[o].score)
    assert res[hi].score - res[lo].score > 1e-6
    return img, hi, lo, res


def perceive(*args):
    return CliRunner().invoke(app, ["perceive", "--no-progress", *map(str, args)])


def write_queries(tmp_path, img, items):
    np.save(tmp_path / "crop.npy", img)
    qf = tmp_path / "queries.json"
    qf.write_text(json.dumps(items))
    return qf


def query(qid, obj, n=2, **extra):
    return {"id": qid, "object": obj, "room": "bedroom", "num_samples": n,
            "extra": {"crop": "crop.npy", "intrinsics": [FX, FX, (W - 1) / 2, (H - 1) / 2], **extra}}


def mtimes(d):
    return {p.name: p.stat().st_mtime_ns for p in sorted(d.iterdir())}


@pytest.mark.slow  # ~12 s alone, ~20 s on the shared 2-core machine
def test_gate_flux_chain_manifest_resume_and_refusal(tmp_path, models, planted, monkeypatch):
    img, hi, lo, res = planted
    gamma = (res[hi].score + res[lo].score) / 2
    qf = write_queries(tmp_path, img, [query("acc", hi, evidence="a wooden floor"), query("rej", lo),
                                       query("gt", lo, gt_present=True, evidence="a tiled floor")])
    out = tmp_path / "out"

    def cli_args(g=gamma, steps=2):
        return ["--queries", qf, "--models", models, "--out", out, "--gamma", repr(g), "--expand", E,
                "--steps", steps, "--working-size", 48, "--stride", 2, "--cloud-voxel", 0]

    args = cli_args()

    # a run killed in the depth stage: the earlier stages' outputs stay on disk
    def killed(self, q, inputs):
        raise RuntimeError("killed")

    with monkeypatch.context() as mp:
        mp.setattr(DepthProEstimator, "run", killed)
        r = perceive(*args)
    assert r.exit_code != 0 and isinstance(r.exception, RuntimeError)
    assert sorted(p.name for p in (out / "acc").iterdir()) == ["gate.npz", "outpaint.npz", "segment.npz"]
    before = {q: mtimes(out / q) for q in ("acc", "rej", "gt")}

    # resume: the gate, FLUX and SegFormer must not even load again
    def forbidden(self):
        raise AssertionError(f"{type(self).__name__} loaded on resume")

    with monkeypatch.context() as mp:
        for cls in (QwenRoomGate, FluxOutpainter, SegFormerSegmenter):
            mp.setattr(cls, "load", forbidden)
        r = perceive(*args)
    assert r.exit_code == 0, r.output
    assert "2/3 queries complete, 1 rejected" in r.output
    for q in ("acc", "gt"):
        now = mtimes(out / q)
        assert {k: now[k] for k in before[q]} == before[q]  # gate, outpaint, segment untouched
        assert set(now) == {"gate.npz", "outpaint.npz", "segment.npz", "depth.npz", "lift.npz"}
    assert mtimes(out / "rej") == before["rej"] == {"gate.npz": before["rej"]["gate.npz"]}  # never generated

    m = json.loads((out / "manifest.json").read_text())
    acc, rej, gt = (m["queries"][q] for q in ("acc", "rej", "gt"))
    assert acc["status"] == "complete" and acc["gate"]["decision"] == "accepted"
    assert acc["gate"]["accept"] is True and acc["gate"]["vlm_accept"] is True
    assert rej["status"] == "rejected" and rej["gate"]["decision"] == "rejected"
    assert rej["gate"]["accept"] is False and rej["gate"]["vlm_accept"] is False
    assert gt["status"] == "complete" and gt["gate"]["decision"] == "gt_fallback"
    assert gt["gate"]["accept"] is True and gt["gate"]["vlm_accept"] is False and gt["gate"]["gt_present"] is True
    for e, o in ((acc, hi), (rej, lo), (gt, lo)):
        assert e["gate"]["score"] == pytest.approx(res[o].score, abs=1e-9) and e["gate"]["room"] == res[o].room
        assert e["seeds"] == [41, 45]
    assert acc["prompt"] == acc["gate"]["prompt"] == accepted_prompt(res[hi].room, hi, "a wooden floor")
    assert gt["prompt"] == accepted_prompt(res[lo].room, lo, "a tiled floor")  # kept with the accepted-query prompt
    assert rej["prompt"] == ""
    for e in (acc, gt):
        assert set(e["timings_s"]) == {"gate", "outpaint", "segment", "depth", "lift"}
        assert all(t > 0 for t in e["timings_s"].values())
    assert set(rej["timings_s"]) == {"gate"}
    assert set(m["load_s"]) == {"gate", "outpaint", "segment", "depth", "lift"}
    assert m["stages"]["outpaint"]["steps"] == 2 and m["stages"]["gate"]["gamma"] == gamma

    # the outpainted samples: crop kept, sample k made with seed 41 + 4k (redone here on its own)
    with np.load(out / "acc" / "outpaint.npz") as z:
        images, seeds = z["images"], z["seeds"]
    assert images.shape == (2, H, W + 2 * E, 3) and seeds.tolist() == [41, 45]
    assert np.array_equal(images[:, :, E:E + W], np.broadcast_to(img, (2, H, W, 3)))
    op = FluxOutpainter(models / "outpaint", expand=E, steps=2, working_size=48, progress=False)
    assert np.array_equal(op.outpaint(img, [45], prompt=acc["prompt"])[0], images[1])
    op.release()

    # the worlds: planted floor everywhere at z-depth fx / (inv · W_canvas); canvas cx = crop cx + E
    worlds, _, _ = load_worlds(out / "acc" / "lift.npz")
    pts = np.asarray(worlds.points)[0]
    with np.load(out / "acc" / "lift.npz") as z:
        rot, trans, floor_h, counts = z["rotation"], z["translation"], z["floor_height"], z["counts"]
    wc, depth = W + 2 * E, FX / (INV * (W + 2 * E))
    np.testing.assert_allclose(floor_h, depth, rtol=1e-4)
    valid = pts[..., 3] >= 0
    assert pts.shape[0] == 2 and counts.tolist() == valid.sum(1).tolist() and counts.min() > 0
    assert (pts[..., 3][valid] == DEFAULT_VOCAB.floor).all()
    for k in range(2):
        cam = (pts[k][valid[k], :3] - trans[k]) @ rot[k]  # world -> camera: R^T (p - t)
        np.testing.assert_allclose(cam[:, 2], depth, atol=1e-3)
        us = np.arange(0, wc, 2)  # stride-2 pixel columns, brute-force back-projection with cx = (wc - 1) / 2
        assert abs(cam[:, 0].mean() - ((us - (wc - 1) / 2) * depth / FX).mean()) < 0.05
        assert cam[:, 0].min() == pytest.approx((0 - (wc - 1) / 2) * depth / FX, abs=3 * depth / FX)

    # other settings: refused, naming what differs, nothing touched
    snap = {q: mtimes(out / q) for q in ("acc", "rej", "gt")}
    r = perceive(*cli_args(steps=3))
    assert r.exit_code == 2 and "outpaint.steps: 2 there, 3 now" in r.output, r.output
    r = perceive(*cli_args(g=0.5))
    assert r.exit_code == 2 and "gate.gamma" in r.output and "0.5 now" in r.output, r.output
    assert {q: mtimes(out / q) for q in ("acc", "rej", "gt")} == snap


def test_precomputed_prompt_embeds_without_a_gate(tmp_path, models, planted):
    img = planted[0]
    op = FluxOutpainter(models / "outpaint", expand=E, steps=2, working_size=48, progress=False)
    emb = op.encode_prompt("a kitchen with a sink")
    ref = op.outpaint(img, [41], prompt="a kitchen with a sink")[0]
    op.release()
    emb.save(tmp_path / "emb.npz")
    m2 = tmp_path / "models"  # no gate: every query accepted
    m2.mkdir()
    for s in ("outpaint", "segment", "depth"):
        os.symlink(models / s, m2 / s)
    qf = write_queries(tmp_path, img, [query("k", "sink", n=1)])
    out = tmp_path / "out"
    r = perceive("--queries", qf, "--models", m2, "--out", out, "--prompt-embeds", tmp_path / "emb.npz", *FLUX_OPTS)
    assert r.exit_code == 0, r.output
    m = json.loads((out / "manifest.json").read_text())
    e = m["queries"]["k"]
    assert e["status"] == "complete" and "gate" not in e and e["prompt"].startswith("<embeddings emb.npz sha256:")
    assert m["stages"]["outpaint"]["text_encoders"] is False  # CLIP/T5 not loaded
    with np.load(out / "k" / "outpaint.npz") as z:
        assert np.array_equal(z["images"][0], ref)  # the embeddings of the same prompt, seed 41
    assert PromptEmbeds.load(tmp_path / "emb.npz").prompt_embeds.shape == emb.prompt_embeds.shape


def copy_without(src, dst, missing):
    shutil.copytree(src, dst, ignore=lambda d, names: [n for n in names if os.path.join(d, n) in
                                                       {os.path.join(src, x) for x in missing}])


def test_missing_model_files_and_bad_queries_are_named(tmp_path, models, planted):
    img, hi, _, _ = planted
    qf = write_queries(tmp_path, img, [query("a", hi)])
    for stage, missing, message in (("gate", ["preprocessor_config.json"], "missing preprocessor_config.json"),
                                    ("outpaint", ["transformer"], "missing transformer/"),
                                    ("depth", ["model.safetensors"], "missing model.safetensors")):
        m2 = tmp_path / f"models_{stage}"
        m2.mkdir()
        for s in ("gate", "outpaint", "segment", "depth"):
            if s == stage:
                copy_without(models / s, m2 / s, missing)
            else:
                os.symlink(models / s, m2 / s)
        r = perceive("--queries", qf, "--models", m2, "--out", tmp_path / f"out_{stage}", *FLUX_OPTS)
        assert r.exit_code == 2 and f"--models/{stage}" in r.output and message in r.output, r.output
        assert not (tmp_path / f"out_{stage}").exists()  # nothing written

    m3 = tmp_path / "models_nogate"
    m3.mkdir()
    for s in ("outpaint", "segment", "depth"):
        os.symlink(models / s, m3 / s)
    r = perceive("--queries", qf, "--models", m3, "--out", tmp_path / "o", *FLUX_OPTS)  # FLUX, no gate, no prompt
    assert r.exit_code == 2 and "query[a].extra.prompt" in r.output, r.output
    bad = write_queries(tmp_path, img, [dict(query("a", hi), extra={"crop": "nope.npy", "intrinsics": [1, 1, 0, 0]})])
    r = perceive("--queries", bad, "--models", models, "--out", tmp_path / "o", *FLUX_OPTS)
    assert r.exit_code == 2 and "query[a].extra.crop" in r.output and "nope.npy" in r.output, r.output
    r = perceive("--queries", qf, "--models", models, "--out", tmp_path / "o", "--gamma", "1.5")
    assert r.exit_code == 2 and "--gamma" in r.output
    m4 = tmp_path / "models_provided"  # no outpaint/: embeddings would condition nothing
    m4.mkdir()
    for s in ("segment", "depth"):
        os.symlink(models / s, m4 / s)
    np.savez(tmp_path / "emb.npz", prompt_embeds=np.zeros((1, 4, 32), np.float32),
             pooled_prompt_embeds=np.zeros((1, 32), np.float32))
    r = perceive("--queries", qf, "--models", m4, "--out", tmp_path / "o", "--prompt-embeds", tmp_path / "emb.npz")
    assert r.exit_code == 2 and "--prompt-embeds" in r.output and "outpaint" in r.output, r.output
    np.savez(tmp_path / "bad.npz", prompt_embeds=np.zeros((1, 4, 32), np.float32))
    r = perceive("--queries", qf, "--models", models, "--out", tmp_path / "o", "--prompt-embeds", tmp_path / "bad.npz")
    assert r.exit_code == 2 and "pooled_prompt_embeds" in r.output, r.output
    assert not (tmp_path / "o").exists()
