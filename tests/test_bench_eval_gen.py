"""The real-scan workload of ``experiments/bench_eval_gen.py`` at a tiny size (3 tasks x 2 worlds x 500
points), checked against brute force: the files are what ``mdjax eval gen`` reads, every GT point's label
is the one a per-point loop over the raw label file's oriented boxes gives, each world is a small rigid
perturbation of real scan points, and the exact Chamfer of the GT against itself is 0 (and of a world
against the GT equals a brute-force all-pairs value)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from conftest import ROOT, SHARED_DATA, shared_data

sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    shared_data("sunrgbd", "lidar", "000001.npz")
    shared_data("sunrgbd_demo", "000017.bin")
    from experiments import bench_eval_gen as B

    if B.data_missing(SHARED_DATA):
        pytest.skip(B.data_missing(SHARED_DATA))
    out = tmp_path_factory.mktemp("bench_eval_gen")
    info = B.build_workload(out, tasks=3, worlds=2, points=500, seed=0, data=SHARED_DATA)
    return B, out, info


def _raw_boxes_000001():
    """(class, centre, full sizes along/across/up, yaw) per line of label/000001.txt, parsed here."""
    rows = []
    for line in shared_data("sunrgbd", "label", "000001.txt").read_text().splitlines():
        f = line.split()
        if not f:
            continue
        cx, cy, cz, w, l, h, ox, oy = (float(x) for x in f[5:13])
        rows.append((f[0], (cx, cy, cz), (2 * l, 2 * w, 2 * h), math.atan2(oy, ox)))
    return rows


def _inside(p, centre, size, yaw):
    dx, dy, dz = p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]
    u = dx * math.cos(yaw) + dy * math.sin(yaw)
    v = -dx * math.sin(yaw) + dy * math.cos(yaw)
    return abs(u) <= size[0] / 2 and abs(v) <= size[1] / 2 and abs(dz) <= size[2] / 2


def test_files_are_what_eval_gen_reads(tiny):
    B, out, info = tiny
    from mdjax.io import load_worlds
    from mdjax.tasks import read_tasks

    tasks = read_tasks(out / "tasks.jsonl")
    worlds, ids, visible = load_worlds(out / "worlds.npz", fuse_visible=True)
    assert [t.task_id for t in tasks] == ids == [m["task_id"] for m in info["tasks"]]
    assert worlds.points.shape == (3, 2, 500, 4) and visible is None
    # frame 000001 has four objects with a vocabulary class: bed, night_stand, ottoman, dresser
    assert [t.object for t in tasks] == ["bed", "cabinet", "chair"]
    for t in tasks:
        assert t.gt_points.shape == (500, 4) and t.search_volume is not None and t.room == "bedroom"
    # the night stand's task also lists the dresser (the other cabinet of the frame) after its own box
    assert tasks[1].gt_boxes.shape == (2, 6)


def test_gt_labels_match_a_brute_force_box_loop(tiny):
    B, out, info = tiny
    from mdjax.vocab import DEFAULT_VOCAB as V

    raw = _raw_boxes_000001()
    gt = np.load(out / info["tasks"][0]["gt_points"])
    floor_z = info["frames"]["sunrgbd000001"]["floor_z"]
    scan = np.load(shared_data("sunrgbd", "lidar", "000001.npz"))["pc"][:, :3]
    rows = {tuple(r) for r in scan}
    boxed = 0
    for p in gt:
        assert tuple(p[:3]) in rows                      # GT points are real scan points, unperturbed
        best = None
        for cls, c, s, yaw in raw:
            name = B.CLASS_MAP[cls]
            if name is not None and _inside(p, c, s, yaw):
                vol = s[0] * s[1] * s[2]
                if best is None or vol < best[0]:
                    best = (vol, V.label_of(name))
        if best is not None:
            boxed += 1
            assert p[3] == best[1]
        else:
            assert p[3] in (V.other, V.floor)
            assert (p[3] == V.floor) == (abs(float(p[2]) - floor_z) <= B.FLOOR_BAND)
    assert boxed > 50                                    # the boxes hold a good part of the scan


def test_worlds_are_perturbed_scan_points(tiny):
    B, out, info = tiny
    from scipy.spatial import cKDTree

    pts = np.load(out / "worlds.npz")["points"]
    scan = np.load(shared_data("sunrgbd", "lidar", "000001.npz"))["pc"][:, :3].astype(np.float64)
    d, _ = cKDTree(scan).query(pts[..., :3].reshape(-1, 3).astype(np.float64))
    assert d.max() < 0.5 and np.median(d) > 1e-4      # moved, but only by a small rigid shift and jitter
    assert not np.array_equal(pts[0, 0], pts[0, 1])


def test_chamfer_oracle_zero_and_brute_force(tiny):
    B, out, info = tiny
    import jax.numpy as jnp

    from mdjax_kernels import chamfer as C

    gt = np.load(out / info["tasks"][0]["gt_points"])
    pts = np.load(out / "worlds.npz")["points"][0]
    # mdjax eval gen's defaults: exact mode, diff form
    oracle = np.asarray(C.chamfer_batch(jnp.asarray(gt[None]), jnp.asarray(gt), mode="exact", form="diff"))
    assert oracle.tolist() == [0.0]
    cd = np.asarray(C.chamfer_batch(jnp.asarray(pts), jnp.asarray(gt), mode="exact", form="diff"))
    a, b = pts[0, :, :3].astype(np.float64), gt[:, :3].astype(np.float64)
    dist = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1))
    ref = dist.min(1).mean() + dist.min(0).mean()
    assert ref > 0.01 and abs(float(cd[0]) - ref) < 1e-5


def test_build_is_deterministic(tiny, tmp_path):
    B, out, info = tiny
    again = B.build_workload(tmp_path, tasks=3, worlds=2, points=500, seed=0, data=SHARED_DATA)
    assert np.array_equal(np.load(out / "worlds.npz")["points"], np.load(tmp_path / "worlds.npz")["points"])
    assert (out / "tasks.jsonl").read_text() == (tmp_path / "tasks.jsonl").read_text()
    assert [json.loads(x)["context"] for x in (tmp_path / "tasks.jsonl").read_text().splitlines()] == \
        ["sunrgbd000001_c0"] * 3
    assert again["objects"] == 14
