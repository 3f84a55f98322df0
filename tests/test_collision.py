"""Collision verdicts against python-fcl on the same voxels (issue 3 §2 tests).

Reference: one ``fcl.Box`` per occupied 3D voxel of the height band (from
:func:`kernels.occupancy.occupancy_3d`, independent of the 2D path), in a
``DynamicAABBTreeCollisionManager``; the robot is an ``fcl.Box`` of the
footprint spanning the band. Soundness is absolute (zero poses judged free
that FCL finds colliding); the false-collision rate is reported and bounded.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import planner_worlds as pw  # noqa: E402
from planner_worlds import FclWorld, voxels_3d  # noqa: E402

from mdjax_kernels import collision as kc  # noqa: E402
from mdjax_kernels import occupancy as ko  # noqa: E402
from mdjax import collide as C  # noqa: E402
from mdjax.tasks import SearchVolume  # noqa: E402

fcl = pytest.importorskip("fcl")

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
#: false collisions among FCL-free poses, exact method (measured < 0.1 %: 1e-4 m rounding guard).
FALSE_COLLISION_BOUND = 0.01
#: the same for the per-bin C-space method (measured about 5 % at subdiv 2, 64 bins).
FALSE_COLLISION_BOUND_CSPACE = 0.10


def _volume(x0, y0, x1, y1, z=(0.0, 2.0)):
    return SearchVolume(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32), np.array(z, np.float32))


def random_poses(rng, cs, count, near=None):
    """Uniform poses in the polygon's box (all inside: volumes here are boxes)."""
    poly = np.asarray(cs.polygon)
    lo, hi = poly.min(0), poly.max(0)
    xy = lo + rng.random((count, 2)) * (hi - lo)
    th = rng.uniform(-math.pi, math.pi, count)
    return np.concatenate([xy, th[:, None]], 1).astype(np.float32)


def compare_with_fcl(points, cs, poses, world=0):
    centres, _ = voxels_3d(points, cs)
    ref = FclWorld(centres, cs)
    truth = np.array([ref.collides(p) for p in poses])
    ours = C.collides(poses, cs)[:, world]
    return truth, ours


def _report(name, truth, ours):
    unsound = int(np.sum(truth & ~ours))
    false = int(np.sum(~truth & ours))
    free = int(np.sum(~truth))
    rate_free = false / max(free, 1)
    rate_all = false / len(truth)
    print(f"\n[{name}] poses={len(truth)} fcl_collide={int(truth.sum())} unsound={unsound} "
          f"false_collisions={false} rate_among_fcl_free={rate_free:.4f} rate_among_all={rate_all:.4f}")
    return unsound, rate_free, rate_all


# -- unit-level checks ---------------------------------------------------------

def test_pack_unpack_roundtrip():
    rng = np.random.default_rng(0)
    for n in (1, 31, 32, 33, 100):
        m = rng.random((n, 3, 5)) < 0.5
        w = ko.pack_worlds(jnp.asarray(m))
        assert w.shape == (3, 5, ko.num_words(n)) and w.dtype == jnp.uint32
        np.testing.assert_array_equal(np.asarray(ko.unpack_worlds(w, num_worlds=n)), np.moveaxis(m, 0, -1))
        assert int(ko.popcount(ko.world_mask_words(num_worlds=n))) == n


def test_swept_offsets_cover_every_sampled_pose():
    """Brute force: footprints at many poses of a cell x bin touch only masked voxels."""
    length, width, voxel, subdiv, bins = 0.34, 0.33, 0.05, 2, 16
    mask = kc.swept_offsets(length=length, width=width, voxel=voxel, subdiv=subdiv, bins=bins)
    ext = (mask.shape[-1] - 1) // 2
    rng = np.random.default_rng(1)
    c = voxel / subdiv
    for _ in range(300):
        k, a, b = rng.integers(bins // 2), rng.integers(subdiv), rng.integers(subdiv)
        th = k * 2 * math.pi / bins + rng.uniform(-1, 1) * math.pi / bins
        p = np.array([(a + rng.random()) * c, (b + rng.random()) * c])
        d = np.arange(-ext, ext + 1)
        boxes = np.stack(np.broadcast_arrays((d[:, None]) * voxel - p[0], d[None, :] * voxel - p[1],
                                             (d[:, None] + 1) * voxel - p[0], (d[None, :] + 1) * voxel - p[1]), -1)
        touch = kc._rect_box_distance(np.float64(th), length / 2, width / 2, boxes) <= 0
        assert not (touch & ~mask[k, a, b]).any()


def test_dilate_matches_direct_offset_or():
    """Sparse-table row intervals == OR over the row-filled offset mask."""
    rng = np.random.default_rng(2)
    occ = rng.random((40, 3, 24, 20)) < 0.03  # N=40 worlds -> 2 words
    table, levels, ext = kc.swept_rows(length=0.34, width=0.33, voxel=0.05, subdiv=2, bins=8)
    mask = kc.swept_offsets(length=0.34, width=0.33, voxel=0.05, subdiv=2, bins=8)
    words = ko.pack_worlds(jnp.asarray(occ[:, 0]))
    bits = np.asarray(kc.dilate(words, jnp.asarray(table), ext=ext, levels=levels, subdiv=2))
    got = np.asarray(ko.unpack_worlds(jnp.asarray(bits), num_worlds=40))  # [K Hc Wc N]
    o = np.pad(occ[:, 0], ((0, 0), (ext, ext), (ext, ext)))
    for k in range(mask.shape[0]):
        for a in range(2):
            for b in range(2):
                m = mask[k, a, b]
                filled = np.zeros_like(m)
                for r in range(m.shape[0]):
                    if m[r].any():
                        cols = np.flatnonzero(m[r])
                        filled[r, cols[0]: cols[-1] + 1] = True
                exp = np.zeros((40, 24, 20), bool)
                for dx, dy in np.argwhere(filled):
                    exp |= o[:, dx: dx + 24, dy: dy + 20]
                np.testing.assert_array_equal(got[k, a::2, b::2], np.moveaxis(exp, 0, -1))


def test_occupancy_band_and_floor_filters():
    pts = np.array([[0.02, 0.02, 0.0, 11],   # floor
                    [0.07, 0.02, 0.19, 0],   # below the band
                    [0.12, 0.02, 0.30, 0],   # in band
                    [0.17, 0.02, 1.50, 0],   # above the robot
                    [0.22, 0.02, 0.50, 11],  # floor label in band: not an obstacle
                    [0.02, 0.07, 0.80, -1]], np.float32)  # pad
    occ, flo, tgt = ko.world_grids(jnp.asarray(pts), jnp.zeros(2, jnp.int32), shape=(8, 8), voxel=0.05,
                                   floor_label=11, target_label=0, z_lo=0.2, z_hi=1.4)
    occ, flo = np.asarray(occ), np.asarray(flo)
    assert occ.sum() == 1 and occ[2, 0]
    assert flo[0, 0] and flo[4, 0] and flo.sum() == 2
    assert not occ[0, 1]


def test_padding_invariance():
    w = pw.worlds(3, 2, num_points=3000)
    vol = _volume(0.4, 0.4, 4.6, 3.6)
    a = C.build_cspace(w, vol)
    pad = np.tile(np.array([0, 0, 0, -1], np.float32), (2, 500, 1))
    b = C.build_cspace(np.concatenate([w, pad], 1), vol)
    np.testing.assert_array_equal(np.asarray(a.bits), np.asarray(b.bits))


def test_no_retrace_on_second_call():
    w = pw.worlds(4, 3, num_points=3000)
    vol = _volume(0.4, 0.4, 4.6, 3.6)
    cs = C.build_cspace(w, vol)
    C.collides(np.array([[2.0, 2.0, 0.1]]), cs)
    C.build_cspace(pw.worlds(6, 3, num_points=3000), vol)
    sizes = lambda: (C._build_cspace_jit._cache_size(), C._scatter_chunk_jit._cache_size(),
                     C._collision_words_jit._cache_size())
    before = sizes()
    w2 = pw.worlds(5, 3, num_points=3000)
    cs2 = C.build_cspace(w2, _volume(0.5, 0.5, 4.5, 3.5))
    C.collides(np.array([[2.0, 2.0, 0.1], [1.0, 1.0, 3.0]]), cs2)
    # another point count and another (similar) volume: the same executables (bucketed grid, chunked rows)
    C.build_cspace(pw.worlds(7, 3, num_points=5000), _volume(0.3, 0.6, 4.2, 3.7))
    assert sizes() == before


# -- soundness vs FCL ------------------------------------------------------------

@pytest.mark.slow
def test_sound_vs_fcl_synthetic_rooms():
    rng = np.random.default_rng(10)
    truths, ours_all, cspace_all = [], [], []
    for seed in range(3):
        w = pw.worlds(20 + seed, 2, num_points=12000, num_boxes=8)
        vol = _volume(0.05, 0.05, 4.95, 3.95)
        cs = C.build_cspace(w, vol, require_floor=False)
        cs_bins = C.build_cspace(w, vol, require_floor=False, grid=C.GridConfig(method="cspace"))
        for world in range(2):
            poses = random_poses(rng, cs, 1200)
            truth, ours = compare_with_fcl(w[world], cs, poses, world)
            truths.append(truth)
            ours_all.append(ours)
            cspace_all.append(C.collides(poses, cs_bins)[:, world])
    truth, ours, bins = np.concatenate(truths), np.concatenate(ours_all), np.concatenate(cspace_all)
    unsound, rate_free, _ = _report("synthetic exact", truth, ours)
    assert unsound == 0
    assert 0.05 < truth.mean() < 0.95  # the sample mixes free and colliding poses
    assert rate_free < FALSE_COLLISION_BOUND
    unsound, rate_free, _ = _report("synthetic cspace", truth, bins)
    assert unsound == 0
    assert rate_free < FALSE_COLLISION_BOUND_CSPACE
    assert not (bins < ours).any()  # the C-space is coarser than the exact test


def test_sound_vs_fcl_near_obstacles():
    """Poses concentrated within 0.3 m of obstacles (the hard cases)."""
    rng = np.random.default_rng(11)
    w = pw.worlds(30, 1, num_points=8000, num_boxes=6)
    cs = C.build_cspace(w, _volume(0.05, 0.05, 4.95, 3.95), require_floor=False)
    centres, _ = voxels_3d(w[0], cs)
    pick = centres[rng.integers(len(centres), size=1500), :2]
    r = rng.uniform(0.15, 0.3, 1500)
    a = rng.uniform(0, 2 * math.pi, 1500)
    xy = np.clip(pick + np.stack([r * np.cos(a), r * np.sin(a)], 1), 0.06, 3.94)
    poses = np.concatenate([xy, rng.uniform(-math.pi, math.pi, (1500, 1))], 1).astype(np.float32)
    truth, ours = compare_with_fcl(w[0], cs, poses)
    unsound, rate_free, _ = _report("near-obstacles exact", truth, ours)
    assert unsound == 0
    # every false collision of the exact test is within its float guard (1e-4 m) of a voxel
    for b in np.flatnonzero(~truth & ours):
        p = poses[b].astype(np.float64)
        boxes = np.concatenate([centres[:, :2] - 0.025 - p[:2], centres[:, :2] + 0.025 - p[:2]], 1)
        assert kc._rect_box_distance(p[2], 0.17, 0.165, boxes).min() <= kc.POS_EPS * 1.01
    bins = C.collides(poses, C.build_cspace(w, _volume(0.05, 0.05, 4.95, 3.95), require_floor=False,
                                            grid=C.GridConfig(method="cspace")))[:, 0]
    assert _report("near-obstacles cspace", truth, bins)[0] == 0


def _sunrgbd_world(path):
    pc = np.load(path)["pc"].astype(np.float64)
    z = pc[:, 2]
    floor_z = np.percentile(z, 1.0)
    z = z - floor_z
    lab = np.where(z < 0.05, 11, 0)
    return np.concatenate([pc[:, :2], z[:, None], lab[:, None]], 1).astype(np.float32)


@pytest.mark.slow
def test_sound_vs_fcl_real_capture():
    files = sorted((DATA / "sunrgbd" / "lidar").glob("*.npz")) if (DATA / "sunrgbd" / "lidar").is_dir() else []
    if not files:
        pytest.skip(f"SUN RGB-D upright clouds not found under {DATA / 'sunrgbd' / 'lidar'}")
    rng = np.random.default_rng(12)
    truths, ours_all = [], []
    for f in files[:2]:
        w = _sunrgbd_world(f)[None]
        cs = C.build_cspace(w, None, require_floor=False)
        poses = random_poses(rng, cs, 1500)
        truth, ours = compare_with_fcl(w[0], cs, poses)
        truths.append(truth)
        ours_all.append(ours)
    truth, ours = np.concatenate(truths), np.concatenate(ours_all)
    unsound, rate_free, _ = _report("sunrgbd", truth, ours)
    assert unsound == 0
    assert rate_free < FALSE_COLLISION_BOUND


def test_occupancy_3d_projects_to_2d():
    w = pw.worlds(31, 1, num_points=6000)
    cs = C.build_cspace(w, _volume(0.4, 0.4, 4.6, 3.6))
    _, grid = voxels_3d(w[0], cs)
    np.testing.assert_array_equal(grid.any(-1), cs.occupied_mask()[0])


# -- host API: p_coll and bad input -----------------------------------------------

def test_p_coll_matches_mean_and_hoeffding():
    w = pw.worlds(40, 20, num_points=4000)
    cs = C.build_cspace(w, _volume(0.4, 0.4, 4.6, 3.6))
    poses = random_poses(np.random.default_rng(0), cs, 50)
    p, lo, hi = C.p_coll(poses, cs, delta=0.1)
    hit = C.collides(poses, cs)
    np.testing.assert_allclose(p, hit.mean(1))
    eps = math.sqrt(math.log(2 / 0.1) / (2 * 20))
    np.testing.assert_allclose(lo, np.clip(p - eps, 0, 1), atol=1e-12)
    np.testing.assert_allclose(hi, np.clip(p + eps, 0, 1), atol=1e-12)
    # per-world verdicts equal a one-world C-space of that world
    one = C.build_cspace(w[3:4], _volume(0.4, 0.4, 4.6, 3.6))
    np.testing.assert_array_equal(C.collides(poses, one)[:, 0], hit[:, 3])


@pytest.mark.parametrize("bad, match", [
    (dict(configs=[[np.nan, 1.0, 0.0]]), r"configs\[0\]: expected finite"),
    (dict(configs=[[50.0, 1.0, 0.0]]), r"configs\[0\]: expected a position inside the search polygon"),
    (dict(configs=[[1.0, 1.0]]), r"configs: expected an array \[B, 3\]"),
    (dict(configs=np.zeros((0, 3))), r"configs.shape\[0\] \(B\)"),
])
def test_collides_bad_input(bad, match):
    w = pw.worlds(41, 2, num_points=3000)
    cs = C.build_cspace(w, _volume(0.4, 0.4, 4.6, 3.6))
    with pytest.raises(ValueError, match=match):
        C.collides(bad["configs"], cs)


def test_build_cspace_bad_input():
    w = pw.worlds(42, 2, num_points=3000)
    vol = _volume(0.4, 0.4, 4.6, 3.6)
    with pytest.raises(ValueError, match=r"N\)"):
        C.build_cspace(np.zeros((0, 10, 4), np.float32), vol)
    with pytest.raises(ValueError, match="convex"):
        C.build_cspace(w, {"polygon": [[0, 0], [2, 0], [1, 0.5], [2, 2], [0, 2]], "z": [0, 2]})
    with pytest.raises(ValueError, match="robot.length"):
        C.RobotConfig(length=0.0)
    with pytest.raises(ValueError, match="robot.width"):
        C.RobotConfig(width=-0.3)
    with pytest.raises(ValueError, match="grid.bins"):
        C.GridConfig(bins=7)
    nofloor = w.copy()
    nofloor[..., 3] = np.where(nofloor[..., 3] == 11, 0, nofloor[..., 3])
    with pytest.raises(ValueError, match="C_F"):
        C.build_cspace(nofloor, vol)
    with pytest.raises(ValueError, match="one task"):
        from mdjax.worlds import Worlds
        C.build_cspace(Worlds.from_numpy(w[None]), vol)


def test_cli_collide(tmp_path):
    from typer.testing import CliRunner

    from mdjax.cli import app
    from mdjax.io import save_worlds

    w = pw.worlds(43, 3, num_points=3000)
    save_worlds(tmp_path / "w.npz", w)
    cfg = np.array([[1.0, 1.0, 0.0], [2.5, 2.0, 1.0]], np.float32)
    np.save(tmp_path / "c.npy", cfg)
    res = CliRunner().invoke(app, ["collide", "--worlds", str(tmp_path / "w.npz"), "--configs",
                                   str(tmp_path / "c.npy"), "--out", str(tmp_path / "o.npy")])
    assert res.exit_code == 0, res.output
    out = np.load(tmp_path / "o.npy")
    assert out.shape == (2, 3) and out.dtype == bool
    np.testing.assert_array_equal(out, C.collides(cfg, C.build_cspace(w, None, require_floor=False)))
    np.save(tmp_path / "bad.npy", np.array([[np.nan, 0, 0]], np.float32))
    res = CliRunner().invoke(app, ["collide", "--worlds", str(tmp_path / "w.npz"), "--configs",
                                   str(tmp_path / "bad.npy"), "--out", str(tmp_path / "o2.npy")])
    assert res.exit_code == 2 and not (tmp_path / "o2.npy").exists()
