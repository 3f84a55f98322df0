"""The speed-ups of the lifting chain give the results of the plain stage functions (issue 5, Performance).

* lift_samples trims on the pixel grid before gathering the cloud; the
  result must be the stage functions run one after another
  (back-project, to_world, Cloud.from_grid, trim_near_floor, pack).
* fit_floor compacts the floor candidates before the RANSAC; a masked fit
  must equal the fit on the candidates alone (the sampling draws the r-th
  candidate either way), and recover a planted camera height.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mdjax.vocab import DEFAULT_VOCAB
from perception.camera import Intrinsics
from perception.chain import LiftSettings, lift_samples
from perception.filter import trim_near_floor
from perception.floor import fit_floor, to_world
from perception.lift import backproject
from perception.pack import Cloud, pack
from perception.synthetic import room_depth

FLOOR = DEFAULT_VOCAB.floor


def _scene(h=120, w=160, batch=3, seed=0):
    k = Intrinsics.from_fov(w, h, 70.0)
    depth, labels = room_depth(h, w, k, cam_height=1.4, pitch_deg=20.0)
    rng = np.random.default_rng(seed)
    d = np.stack([depth + rng.normal(0, 0.005, depth.shape) for _ in range(batch)]).astype(np.float32)
    lab = np.broadcast_to(labels, d.shape).copy()
    lab[:, :5, :7] = -1  # some unlabelled pixels
    d[:, -3:, :4] = np.nan  # some missing depth
    return k, torch.tensor(d), torch.tensor(lab)


def test_grid_trim_equals_the_stage_functions():
    k, d, lab = _scene()
    st = LiftSettings(pixel_stride=2, voxel_size=0.0, outlier_neighbors=0)
    res = lift_samples(d, lab, k, settings=st, seed=3)
    xyz, valid = backproject(d, k, stride=2)
    world = to_world(xyz, res.rotation, res.translation)
    cloud = trim_near_floor(Cloud.from_grid(world, lab[:, ::2, ::2].long(), valid), height=st.trim_height,
                            floor_label=FLOOR)
    ref = pack(cloud, vocab=DEFAULT_VOCAB)
    assert torch.equal(res.counts, cloud.counts())
    assert torch.equal(res.points, ref)
    # the trim did remove something (both floor-band furniture and off-plane floor exist here)
    assert int(res.counts.sum()) < int((valid & (lab[:, ::2, ::2] >= 0)).sum())


def test_masked_floor_fit_equals_fit_on_the_candidates():
    k, d, lab = _scene(h=240, w=320, batch=2)
    xyz, valid = backproject(d, k)
    m = (valid & (lab == FLOOR)).reshape(2, -1)
    x = xyz.reshape(2, -1, 3)
    n = m.sum(1)
    assert int(n.min()) > 8192  # both fits take the same (subset-refinement) branch
    # candidates alone: rows of equal length, so cut both to the shorter row's candidates
    keep = torch.zeros_like(m)
    for b in range(2):
        keep[b, torch.nonzero(m[b])[: int(n.min()), 0]] = True
    compact = torch.stack([x[b][keep[b]] for b in range(2)])
    a = fit_floor(x, keep, seed=5)
    c = fit_floor(compact, seed=5)
    assert torch.equal(a.num_inliers, c.num_inliers)
    assert torch.allclose(a.normal, c.normal, atol=1e-6)
    assert torch.allclose(a.height, c.height, atol=1e-6)
    assert torch.allclose(a.height, torch.full((2,), 1.4), atol=3e-3)
    t = math.radians(20.0)
    assert torch.allclose(a.normal, torch.tensor([0.0, -math.cos(t), -math.sin(t)]).expand(2, 3), atol=3e-3)


def test_cpu_timings_cover_the_stages():
    k, d, lab = _scene(batch=2)
    wall, cpu = {}, {}
    lift_samples(d, lab, k, timings=wall, cpu_timings=cpu)
    assert set(cpu) == set(wall) == {"check", "align", "backproject", "floor", "transform", "trim", "voxel",
                                     "outliers", "pack"}
    assert all(v >= 0 for v in cpu.values())
