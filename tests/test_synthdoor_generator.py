"""SynthDoor generator: determinism, geometry ranges, rendering vs analytic references, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mdjax.synthdoor import generator as G
from mdjax.synthdoor import layout as L
from mdjax.synthdoor import render as R
from mdjax.tasks import ROOMS, read_tasks
from mdjax.vocab import DEFAULT_VOCAB

CFG = G.GeneratorConfig(width=160, height=128)


@pytest.fixture(scope="module")
def contexts():
    return [G.generate_context(i, seed=3, room=ROOMS[i % 5], config=CFG) for i in range(10)]


def _overlap_volume(a, b):
    d = np.minimum(a[3:], b[3:]) - np.maximum(a[:3], b[:3])
    return float(np.prod(np.clip(d, 0, None)))


def test_deterministic_by_seed():
    a = G.generate_context(4, seed=11, room="kitchen", config=CFG)
    b = G.generate_context(4, seed=11, room="kitchen", config=CFG)
    c = G.generate_context(4, seed=12, room="kitchen", config=CFG)
    for f in ("rgb", "depth", "label", "visible", "gt_cloud", "cam_to_world", "crop"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert [i.parts.tolist() for i in a.instances] == [i.parts.tolist() for i in b.instances]
    assert a.splits == b.splits
    assert not np.array_equal(a.cam_to_world, c.cam_to_world)


def test_no_interpenetration(contexts):
    n = 0
    for ctx in contexts:
        parts = [(k, p) for k, inst in enumerate(ctx.instances) for p in inst.parts]
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                if parts[i][0] != parts[j][0]:
                    assert _overlap_volume(parts[i][1], parts[j][1]) < 1e-9
                    n += 1
        s = ctx.shell
        for inst in ctx.instances:   # inside the room, out of the door swing zone
            b = inst.box
            assert b[0] >= -1e-9 and b[1] >= -1e-9 and b[3] <= s.width + 1e-9 and b[4] <= s.depth + 1e-9
            assert b[2] >= -1e-9 and b[5] <= s.height
            assert not (b[1] < L.DOOR_ZONE_DEPTH and b[3] > s.door[0] - 0.15 and b[0] < s.door[1] + 0.15)
    assert n > 100


def test_ranges(contexts):
    for ctx in contexts:
        dw = ctx.shell.door[1] - ctx.shell.door[0]
        assert 0.8 <= dw <= 1.0
        assert 1.38 <= ctx.cam_to_world[2, 3] <= 1.54
        assert ctx.cam_to_world[1, 3] < -ctx.shell.thickness  # outside the doorway
        (w0, w1), (d0, d1) = L.ROOM_SIZES[ctx.room]
        assert w0 <= ctx.shell.width <= w1 and d0 <= ctx.shell.depth <= d1
        u0, v0, u1, v1 = ctx.crop
        frac = (u1 - u0) * (v1 - v0) / (CFG.width * CFG.height)
        assert 0.08 <= frac <= 0.6
        # synthdoor-3: the start is in the doorway (middle of the wall thickness), inside the search footprint
        assert -ctx.shell.thickness < ctx.start[1] < 0 and ctx.shell.door[0] < ctx.start[0] < ctx.shell.door[1]
        from matplotlib.path import Path as MPath
        assert MPath(ctx.search_volume.polygon).contains_point(ctx.start[:2])
        # completion side: the hidden polygon lies beyond the jamb on that side
        jamb = ctx.shell.door[1] if ctx.side == "right" else ctx.shell.door[0]
        xs = ctx.hidden_polygon[:, 0]
        assert (xs >= jamb - 1e-9).all() if ctx.side == "right" else (xs <= jamb + 1e-9).all()


def test_depth_matches_analytic_planes(contexts):
    """Floor pixels vs the plane z = 0 and corridor-facade pixels vs the plane y = −t."""
    checked = 0
    for ctx in contexts[:4]:
        o, d, zs = R.pixel_rays(ctx.K, ctx.cam_to_world, CFG.width, CFG.height)
        depth, lab = ctx.depth.reshape(-1).astype(np.float64), ctx.label.reshape(-1)
        with np.errstate(divide="ignore"):
            t_floor = -o[:, 2] / d[:, 2]
        floor = lab == DEFAULT_VOCAB.floor
        np.testing.assert_allclose(depth[floor], (t_floor * zs)[floor], rtol=1e-5, atol=1e-5)
        s = ctx.shell
        t_wall = (-s.thickness - o[:, 1]) / d[:, 1]
        p = o + d * t_wall[:, None]
        x0, x1, dh = s.door
        facade = (t_wall > 0) & (p[:, 2] > 0.01) & (p[:, 2] < s.height - 0.01) & (
            (p[:, 0] < x0 - 0.01) | (p[:, 0] > x1 + 0.01) | (p[:, 2] > dh + 0.01))
        np.testing.assert_allclose(depth[facade], (t_wall * zs)[facade], rtol=1e-5, atol=1e-5)
        assert (lab[facade] == DEFAULT_VOCAB.other).all()
        checked += floor.sum() + facade.sum()
    assert checked > 5000


@pytest.mark.skipif(not R.has_embree(), reason="embreex not installed: only the numpy caster is available")
def test_embree_matches_numpy_caster(contexts):
    ctx = contexts[0]
    shell_b = L.shell_boxes(ctx.shell)
    boxes = np.array([b for b, _, _ in shell_b] + [p for i in ctx.instances for p in i.parts])
    o, d, _ = R.pixel_rays(ctx.K, ctx.cam_to_world, 80, 64)
    te, be, _ = R.cast(o, d, boxes, engine="embree")
    tn, bn, _ = R.cast(o, d, boxes, engine="numpy")
    ok = np.isfinite(te) & np.isfinite(tn)
    assert ok.mean() > 0.99
    np.testing.assert_allclose(te[ok], tn[ok], atol=1e-4)


def test_label_image_matches_objects_in_view(contexts):
    for ctx in contexts:
        u0, v0, u1, v1 = ctx.crop
        in_crop = set(np.unique(ctx.label[v0:v1, u0:u1]).tolist())
        everywhere = set(np.unique(ctx.label).tolist())
        names = {i.label for i in ctx.instances}
        assert everywhere <= names | {DEFAULT_VOCAB.other, DEFAULT_VOCAB.floor, -1}
        for lab in in_crop - {DEFAULT_VOCAB.other, DEFAULT_VOCAB.floor, -1}:
            # a class seen in the crop has an instance whose box is partially in the crop
            assert any(i.label == lab and s == "partially_in_crop" for i, s in zip(ctx.instances, ctx.splits))
        # every seen pixel of a class projects from inside a box of that class
        hits = {int(k) for k in np.unique(ctx.label) if k not in (-1, 0, 11)}
        assert hits <= {i.label for i in ctx.instances}


def test_gt_cloud_labels(contexts):
    for ctx in contexts:
        c = ctx.gt_cloud
        assert c.dtype == np.float32 and c.shape[1] == 4 and len(c) > 1000
        floor = c[c[:, 3] == DEFAULT_VOCAB.floor]
        assert len(floor) > 100 and np.abs(floor[:, 2]).max() < 1e-4
        for lab in np.unique(c[:, 3]).astype(int):
            if lab in (DEFAULT_VOCAB.other, DEFAULT_VOCAB.floor):
                continue
            pts = c[c[:, 3] == lab, :3]
            boxes = np.array([i.box for i in ctx.instances if i.label == lab])
            inside = ((pts[:, None, :] >= boxes[None, :, :3] - 1e-4) & (pts[:, None, :] <= boxes[None, :, 3:] + 1e-4)).all(-1)
            assert inside.any(1).all()
        s = ctx.shell
        assert c[:, 0].min() >= -1e-3 and c[:, 0].max() <= s.width + 1e-3 and c[:, 2].max() <= s.height + 1e-3


def test_visibility_split_vs_dense_projection(contexts):
    """The split vs an independent check: project a dense grid of each box's volume."""
    g = np.linspace(0, 1, 9)
    for ctx in contexts:
        u0, v0, u1, v1 = ctx.crop
        for inst, split in zip(ctx.instances, ctx.splits):
            b = inst.box
            pts = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) * (b[3:] - b[:3]) + b[:3]
            uv, z = R.project(pts, ctx.K, ctx.cam_to_world)
            assert (z > 0).all()
            inside = (uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1)
            if inside.any():
                assert split == "partially_in_crop"
            elif split == "partially_in_crop":  # only when the box grazes the crop
                du = np.maximum(np.maximum(u0 - uv[:, 0], uv[:, 0] - u1), 0)
                dv = np.maximum(np.maximum(v0 - uv[:, 1], uv[:, 1] - v1), 0)
                assert np.hypot(du, dv).min() < 3.0


def test_visible_cloud(contexts):
    for ctx in contexts:
        v = ctx.visible
        assert len(v) > 100 and v.dtype == np.float32
        assert (v[:, 1] >= -ctx.shell.thickness - 1e-4).all()
        labs = set(np.unique(v[:, 3]).astype(int).tolist())
        assert DEFAULT_VOCAB.floor in labs
        assert labs <= {i.label for i in ctx.instances} | {0, 11}


def test_write_benchmark_files(tmp_path):
    m = G.write_benchmark(tmp_path, contexts=3, seed=5, config=CFG, progress=False)
    assert m["queries"] == 30 and m["generator"] == "synthdoor-3"
    tasks = read_tasks(tmp_path / "tasks.jsonl")
    assert len(tasks) == m["tasks"]
    queries = [json.loads(line) for line in open(tmp_path / "queries.jsonl")]
    assert len(queries) == 30 and sum(len(q["task_ids"]) for q in queries) == len(tasks)
    for q in queries:
        assert q["gt_present"] == (q["num_instances"] > 0)
        assert 0 <= q["plausibility"] <= 1
    for t in tasks:
        assert t.split in G.SPLITS and t.search_volume is not None and t.start is not None
        b = t.gt_boxes[0]
        assert t.gt_points is not None and np.any(t.gt_points[:, 3] == t.label)
        assert b[3] > b[0] and b[5] > b[2]
    recs = [json.loads(line) for line in open(tmp_path / "contexts.jsonl")]
    assert len(recs) == 3 and (tmp_path / recs[0]["images"]).is_file()
    with np.load(tmp_path / recs[0]["images"]) as z:
        assert z["rgb"].shape == (CFG.height, CFG.width, 3) and z["rgb"].dtype == np.uint8


@pytest.mark.parametrize("call, field", [
    (lambda: G.generate_context(0, room="garage"), "room"),
    (lambda: G.generate_context(0, room="office", side="up"), "side"),
    (lambda: G.GeneratorConfig(width=4), "width"),
    (lambda: G.write_benchmark("never_written", contexts=0), "contexts"),  # fails before any write
    (lambda: R.cast(np.zeros((1, 3)), np.ones((1, 3)), np.zeros((1, 6)), engine="gpu"), "engine"),
])
def test_bad_input(call, field):
    with pytest.raises(ValueError, match=field):
        call()


# --- synthdoor-3 rules ------------------------------------------------------------

def test_crop_fraction_vs_dense_grid_and_task_rule(contexts):
    """crop_fraction against a dense grid over the projected 2-D box; > 50 % inside → no task."""
    g = np.linspace(0, 1, 201)
    n_checked = 0
    for ctx in contexts:
        for i, inst in enumerate(ctx.instances):
            uv, z = R.project(R.box_corners(inst.box), ctx.K, ctx.cam_to_world)
            uv = uv[z > 0]
            lo, hi = uv.min(0), uv.max(0)
            gu, gv = np.meshgrid(lo[0] + g * (hi[0] - lo[0]), lo[1] + g * (hi[1] - lo[1]))
            u0, v0, u1, v1 = ctx.crop
            inside = ((gu >= u0) & (gu <= u1) & (gv >= v0) & (gv <= v1)).mean()
            assert abs(ctx.crop_fractions[i] - inside) < 0.02
            n_checked += 1
        task_boxes = [tuple(t.gt_boxes[0]) for t in G.context_tasks(ctx)]
        for i, inst in enumerate(ctx.instances):
            if inst.name not in DEFAULT_VOCAB.names[1:11]:
                continue
            made = tuple(np.float32(inst.box)) in task_boxes
            assert made == (ctx.crop_fractions[i] <= 0.5)
    assert n_checked > 30


def test_room_mix_follows_matterdoor():
    from mdjax.synthdoor import prior as P

    assert G.room_counts(100) == {"bathroom": 4, "bedroom": 25, "kitchen": 18, "living_room": 37, "office": 16}
    for n in (1, 7, 10, 33):
        c = G.room_counts(n)
        assert sum(c.values()) == n
        assert all(abs(c[r] - n * m) < 1 for r, m in zip(ROOMS, P.room_mix()))
    sched = G.room_schedule(100, 3)
    assert {r: sched.count(r) for r in ROOMS} == G.room_counts(100)


def test_presence_is_the_scaled_table():
    from mdjax.synthdoor import prior as P

    pi = P.prior_matrix()
    for j, r in enumerate(ROOMS):
        n_ctx, n_q, _ = P.MATTERDOOR_ROOMS[r]
        alpha = P.PRESENCE_CORRECTION[r] * (n_q / n_ctx) / pi[:, j].sum()
        np.testing.assert_allclose(P.presence_probabilities(pi, r), np.clip(alpha * pi[:, j], 0, 1))
    # empirical presence frequency of a class under sample_layout vs the table (no placement failure for tv)
    rng = np.random.default_rng(0)
    shell = L.Shell(6.0, 5.0, 2.6, 0.1, (0.5, 1.4, 2.1))
    hits = [any(i.name == "table" for i in L.sample_layout(shell, "living_room", rng, prior=pi)) for _ in range(300)]
    p = P.presence_probabilities(pi, "living_room")[DEFAULT_VOCAB.names[1:11].index("table")]
    assert abs(np.mean(hits) - p) < 4 * np.sqrt(p * (1 - p) / 300)


def test_room_dims_and_l_shapes():
    rng = np.random.default_rng(1)
    areas = {r: [] for r in ROOMS}
    n_l = 0
    for k in range(400):
        r = ROOMS[k % 5]
        a, w, d, fill = L.sample_room_dims(r, rng)
        lo, hi = L.ROOM_AREA[r]
        assert lo <= a <= hi and w >= L.MIN_SIDE - 1e-9 and d >= L.MIN_SIDE - 1e-9
        (w0, w1), (d0, d1) = L.ROOM_SIZES[r]
        assert w0 <= w <= w1 and d0 <= d <= d1
        assert fill == 1.0 or L.L_SHAPE["fill"][0] <= fill <= L.L_SHAPE["fill"][1]
        n_l += fill < 1
        areas[r].append(a)
    assert abs(n_l / 400 - L.L_SHAPE["probability"]) < 0.08
    shells = [L.sample_shell(ROOMS[k % 5], ("left", "right")[k % 2], rng) for k in range(200)]
    notched = [s for s in shells if s.notch is not None]
    assert len(notched) > 20
    for s in notched:
        x0, y0, x1, y1 = s.notch
        assert y1 == s.depth and (x0 == 0.0 or x1 == s.width) and y0 >= L.DOOR_ZONE_DEPTH + 0.3 - 1e-9
        assert L.L_SHAPE["fill"][0] - 1e-6 <= s.floor_area / (s.width * s.depth) < 1
        assert any(np.allclose(b[[0, 1, 3, 4]], [x0, y0, x1, y1]) for b, _, _ in L.shell_boxes(s))
    # furniture never enters the block
    for s in notched[:15]:
        for inst in L.sample_layout(s, "living_room", rng, prior=__import__("mdjax.synthdoor.prior",
                                                                            fromlist=["x"]).prior_matrix()):
            fp = L.footprint(inst.parts)
            x0, y0, x1, y1 = s.notch
            assert fp[2] <= x0 + 1e-9 or fp[0] >= x1 - 1e-9 or fp[3] <= y0 + 1e-9
