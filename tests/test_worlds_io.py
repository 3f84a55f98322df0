"""World model constructors, validation, fusion and the file contracts."""

from __future__ import annotations

import json

import jax
import numpy as np
import open3d as o3d
import pytest
import torch
import trimesh

from mdjax import Worlds, bucket_size
from mdjax.io import load_worlds, save_worlds
from mdjax.tasks import read_tasks
from mdjax.vocab import Vocabulary
from tests.conftest import random_world, shared_data


def test_bucket_sizes_bound_recompiles():
    sizes = {bucket_size(m) for m in range(1, 100_000, 37)}
    assert len(sizes) <= 2 * 17 + 1
    for m in (1, 255, 256, 257, 1000, 20000, 65537):
        b = bucket_size(m)
        assert b >= m and (m <= 256 or b <= 1.5 * m + 1)


def test_from_clouds_pads_and_masks():
    rng = np.random.default_rng(0)
    clouds = [random_world(rng, 10), random_world(rng, 300)]
    w = Worlds.from_clouds(clouds)
    assert w.points.shape == (2, bucket_size(300), 4)
    np.testing.assert_array_equal(np.asarray(w.valid_mask().sum(-1)), [10, 300])
    assert np.all(np.asarray(w.points)[0, 10:] == [0, 0, 0, -1])
    exact = Worlds.from_clouds(clouds, bucket=False)
    assert exact.num_points == 300
    with pytest.raises(ValueError, match="num_points"):
        Worlds.from_clouds(clouds, num_points=100)


def test_pytree_roundtrip_and_jit():
    w = Worlds.from_clouds([np.array([[0, 0, 0, 1], [1, 1, 1, 11]], np.float32)])
    leaves, tree = jax.tree_util.tree_flatten(w)
    assert len(leaves) == 1
    w2 = jax.tree_util.tree_unflatten(tree, leaves)
    assert w2.vocab == w.vocab
    assert int(jax.jit(lambda x: x.valid_mask().sum())(w)) == 2


def test_open3d_trimesh_and_torch_constructors():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(size=(50, 3))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    w = Worlds.from_open3d([pc, pc], [3, np.full(50, 11)])
    np.testing.assert_allclose(np.asarray(w.points)[0, :50, :3], xyz, atol=1e-6)
    assert set(np.asarray(w.points)[1, :50, 3]) == {11.0}
    box = trimesh.creation.box(extents=(1, 2, 3))
    tw = Worlds.from_trimesh([box, box.copy().apply_translation((5, 0, 0))], [9, 0], count=400, num_worlds=2)
    pts = np.asarray(tw.points)
    assert pts.shape[0] == 2 and (pts[..., 3] >= 0).sum() == 800
    assert np.all(np.abs(pts[0, pts[0, :, 3] == 9, :3]) <= np.array([0.5, 1, 1.5]) + 1e-6)
    t = torch.tensor(pts[:, : bucket_size(400)].copy())
    tt = Worlds.from_torch(t)
    np.testing.assert_array_equal(np.asarray(tt.points), t.numpy())


def test_fuse_appends_visible_to_every_world():
    rng = np.random.default_rng(2)
    w = Worlds.from_numpy(np.stack([random_world(rng, 20) for _ in range(3)]))
    vis = random_world(rng, 5)
    f = w.fuse(vis)
    assert f.points.shape == (3, 25, 4)
    for i in range(3):
        np.testing.assert_array_equal(np.asarray(f.points)[i, 20:], vis)


@pytest.mark.parametrize("bad,match", [
    (np.full((2, 3, 4), np.nan, np.float32), "finite"),
    (np.zeros((2, 3, 3), np.float32), "last axis"),
    (np.zeros((3, 4), np.float32), "rank"),
    (np.zeros((2, 0, 4), np.float32), "M"),
    (np.zeros((0, 3, 4), np.float32), "N"),
    (np.array([[[0, 0, 0, 12]]], np.float32), "label"),
    (np.array([[[0, 0, 0, 1.5]]], np.float32), "integer labels"),
    (np.array([[["a", "b", "c", "d"]]]), "dtype"),
])
def test_bad_points_raise_naming_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        Worlds.from_numpy(bad)


def test_custom_vocabulary_is_static_and_checked():
    vocab = Vocabulary(names=("other", "mug", "floor"), floor=2)
    w = Worlds.from_numpy(np.array([[[0, 0, 0, 1], [0, 0, 0, 2]]], np.float32), vocab=vocab)
    assert w.vocab.label_of("mug") == 1
    with pytest.raises(ValueError, match="label"):
        Worlds.from_numpy(np.array([[[0, 0, 0, 3]]], np.float32), vocab=vocab)


def test_npz_roundtrip_one_and_many_tasks(tmp_path):
    rng = np.random.default_rng(3)
    pts = np.stack([np.stack([random_world(rng, 30, n_valid=20) for _ in range(4)]) for _ in range(2)])
    vis = random_world(rng, 6)
    save_worlds(tmp_path / "w.npz", pts, task_ids=["a", "b"], visible=vis)
    w, ids, v = load_worlds(tmp_path / "w.npz")
    np.testing.assert_array_equal(np.asarray(w.points), pts)
    assert ids == ["a", "b"] and np.array_equal(v, vis)
    fused, _, _ = load_worlds(tmp_path / "w.npz", fuse_visible=True)
    assert fused.points.shape == (2, 4, 36, 4)
    save_worlds(tmp_path / "one.npz", pts[0])
    w1, ids1, _ = load_worlds(tmp_path / "one.npz")
    assert w1.points.shape == (1, 4, 30, 4) and ids1 is None
    assert not list(tmp_path.glob(".*"))  # no temp files left behind


def test_truncated_or_corrupt_npz_is_a_clear_error(tmp_path):
    rng = np.random.default_rng(4)
    save_worlds(tmp_path / "w.npz", np.stack([random_world(rng, 30)]), task_ids=["a"])
    data = (tmp_path / "w.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="worlds"):
        load_worlds(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="worlds"):
        load_worlds(tmp_path / "junk.npz")
    np.savez(tmp_path / "nokey.npz", other=np.zeros(3))
    with pytest.raises(ValueError, match="points"):
        load_worlds(tmp_path / "nokey.npz")
    with pytest.raises(ValueError, match="task_ids"):
        save_worlds(tmp_path / "x.npz", np.zeros((2, 1, 3, 4), np.float32), task_ids=["a"])


def _write_tasks(path, objs):
    path.write_text("".join(json.dumps(o) + "\n" for o in objs))


BASE = {"task_id": "t0", "room": "bedroom", "object": "bed", "gt_boxes": [[0, 0, 0, 1, 1, 1]]}


@pytest.mark.parametrize("patch,match", [
    ({"gt_boxes": [[1, 0, 0, 0, 1, 1]]}, "min <= max"),
    ({"object": "unicorn"}, "object"),
    ({"object": "floor"}, "object"),
    ({"gt_points": "missing.npy"}, "gt_points"),
    ({"search_volume": {"polygon": [[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], "z": [0, 2]}}, "convex"),
    ({"search_volume": {"polygon": [], "z": [0, 2]}}, "polygon"),
    ({"search_volume": {"polygon": [[0, 0], [1, 0], [0, 1]], "z": [2, 0]}}, "z"),
    ({"start": [0, 0]}, "start"),
    ({"colour": "red"}, "unknown"),
])
def test_bad_tasks_raise_naming_the_field(tmp_path, patch, match):
    _write_tasks(tmp_path / "t.jsonl", [{**BASE, **patch}])
    with pytest.raises(ValueError, match=match):
        read_tasks(tmp_path / "t.jsonl")


def test_tasks_duplicates_empty_and_gt_points(tmp_path):
    _write_tasks(tmp_path / "d.jsonl", [BASE, BASE])
    with pytest.raises(ValueError, match="unique"):
        read_tasks(tmp_path / "d.jsonl")
    (tmp_path / "e.jsonl").write_text("\n")
    with pytest.raises(ValueError, match="at least one"):
        read_tasks(tmp_path / "e.jsonl")
    np.save(tmp_path / "g.npy", np.zeros((5, 3), np.float32))
    _write_tasks(tmp_path / "ok.jsonl", [{**BASE, "gt_points": "g.npy", "object": "fridge",
                                          "search_volume": {"polygon": [[0, 0], [0, 1], [1, 1], [1, 0]], "z": [0, 1]}}])
    (t,) = read_tasks(tmp_path / "ok.jsonl")
    assert t.gt_points.shape == (5, 4) and t.object == "refrigerator"
    p = t.search_volume.polygon  # given clockwise, stored counter-clockwise (positive signed area)
    assert np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) > 0


def test_real_capture_loads_as_world():
    """A real SUN RGB-D upright cloud packs into a world and survives a round trip."""
    path = shared_data("sunrgbd", "lidar", "000001.npz")
    pc = np.load(path)["pc"][:, :3].astype(np.float32)
    pc[:, 2] -= pc[:, 2].min()
    lab = np.where(pc[:, 2] < 0.05, 11, 0)
    w = Worlds.from_clouds([np.c_[pc, lab]])
    assert int(w.valid_mask().sum()) == len(pc)
