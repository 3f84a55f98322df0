"""Synthetic labelled rooms for the planner tests and benchmark (seeded).

A room is a floor grid (label 11 at z = 0), four walls (label 0, up to
2.5 m) and random axis-aligned or rotated boxes sampled on their surfaces
(labels 1..10, heights 0.3-1.2 m). Point counts are exact.
"""

from __future__ import annotations

import math

import numpy as np

FLOOR = 11


def _box_surface(rng, centre, size, yaw, count):
    """Points on the 5 visible faces (no bottom) of a yawed box."""
    sx, sy, sz = size
    areas = np.array([sx * sy, sx * sz, sx * sz, sy * sz, sy * sz])
    face = rng.choice(5, size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    p = np.zeros((count, 3))
    # top
    m = face == 0
    p[m] = np.stack([(u[m] - .5) * sx, (v[m] - .5) * sy, np.full(m.sum(), sz)], 1)
    for f, sign in ((1, -1), (2, 1)):
        m = face == f
        p[m] = np.stack([(u[m] - .5) * sx, np.full(m.sum(), sign * sy / 2), v[m] * sz], 1)
    for f, sign in ((3, -1), (4, 1)):
        m = face == f
        p[m] = np.stack([np.full(m.sum(), sign * sx / 2), (u[m] - .5) * sy, v[m] * sz], 1)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = p[:, :2] @ np.array([[c, s], [-s, c]])
    return np.concatenate([xy + centre[None], p[:, 2:]], 1)


def room(seed, *, size=(5.0, 4.0), num_points=20000, num_boxes=6, floor_frac=0.35, wall_frac=0.25,
         target_label=7, door=None, rotated=True):
    """One labelled room ``f32[num_points 4]``.

    Args:
      seed: RNG seed.
      size: (X, Y) room extent in metres, corner at the origin.
      num_boxes: random boxes; box 0 carries ``target_label``.
      door: optional (y_gap_lo, y_gap_hi): a dividing wall at x = X/2 with a gap.
    """
    rng = np.random.default_rng(seed)
    X, Y = size
    nf = int(num_points * floor_frac)
    nw = int(num_points * wall_frac)
    nb = num_points - nf - nw
    floor = np.stack([rng.random(nf) * X, rng.random(nf) * Y, rng.normal(0, 0.005, nf)], 1)
    parts = [np.concatenate([floor, np.full((nf, 1), FLOOR)], 1)]
    per = rng.random(nw) * 2 * (X + Y)
    wx = np.where(per < X, per, np.where(per < X + Y, X, np.where(per < 2 * X + Y, 2 * X + Y - per, 0.0)))
    wy = np.where(per < X, 0.0, np.where(per < X + Y, per - X, np.where(per < 2 * X + Y, Y, 2 * (X + Y) - per)))
    walls = np.stack([wx, wy, rng.random(nw) * 2.5], 1)
    parts.append(np.concatenate([walls, np.zeros((nw, 1))], 1))
    counts = np.full(num_boxes + (1 if door else 0), nb // (num_boxes + (1 if door else 0)))
    counts[0] += nb - counts.sum()
    for b in range(num_boxes):
        sz = np.array([rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.2)])
        c = np.array([rng.uniform(0.4, X - 0.4), rng.uniform(0.4, Y - 0.4)])
        yaw = rng.uniform(0, np.pi) if rotated else 0.0
        pts = _box_surface(rng, c, sz, yaw, counts[b])
        lab = target_label if b == 0 else int(rng.choice([1, 2, 3, 5, 6, 8, 9, 10, 0]))
        parts.append(np.concatenate([pts, np.full((len(pts), 1), lab)], 1))
    if door:
        lo, hi = door
        cnt = counts[-1]
        ys = rng.random(cnt) * (Y - (hi - lo))
        ys = np.where(ys < lo, ys, ys + (hi - lo))
        wall = np.stack([np.full(cnt, X / 2) + rng.normal(0, 0.005, cnt), ys, rng.random(cnt) * 2.0], 1)
        parts.append(np.concatenate([wall, np.zeros((cnt, 1))], 1))
    return np.concatenate(parts, 0).astype(np.float32)


def worlds(seed, num_worlds, **kw):
    """``f32[N M 4]``: N rooms sharing the walls and floor, boxes re-drawn per world."""
    return np.stack([room(seed * 1000 + n, **kw) for n in range(num_worlds)])


# -- python-fcl references on the same voxels ----------------------------------------

def voxels_3d(points, cs):
    """Centres f64[Q 3] of the occupied band voxels of one world (3D kernel)."""
    import jax.numpy as jnp

    from mdjax_kernels import occupancy as ko

    v = cs.grid.voxel
    lo = int(math.floor(cs.robot.clearance / v))
    hi = int(math.floor(cs.robot.height / v))
    shape = cs.shape + (hi - lo + 1,)
    origin = jnp.asarray(np.r_[np.asarray(cs.origin), lo].astype(np.int32))
    grid = ko.occupancy_3d(jnp.asarray(points), origin, shape=shape, voxel=v, floor_label=11,
                           z_lo=cs.robot.clearance, z_hi=cs.robot.height)
    idx = np.argwhere(np.asarray(grid)) + np.asarray(origin)[None]
    return (idx + 0.5) * v, np.asarray(grid)


class FclWorld:
    """One world as FCL voxel boxes plus the robot box."""

    def __init__(self, centres, cs):
        import fcl

        self.fcl = fcl
        v = cs.grid.voxel
        self.objs = [fcl.CollisionObject(fcl.Box(v, v, v), fcl.Transform(np.eye(3), c)) for c in centres]
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.manager.registerObjects(self.objs)
        self.manager.setup()
        # robot spans the band's voxel layers with positive overlap, touching no other layer
        z0 = math.floor(cs.robot.clearance / v) * v
        z1 = (math.floor(cs.robot.height / v) + 1) * v
        self.zc, hz = 0.5 * (z0 + z1), (z1 - z0) - 0.5 * v
        self.robot = fcl.CollisionObject(fcl.Box(cs.robot.length, cs.robot.width, hz), fcl.Transform())

    def collides(self, pose):
        fcl = self.fcl
        x, y, th = (float(p) for p in pose)
        c, s = math.cos(th), math.sin(th)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        self.robot.setTransform(fcl.Transform(rot, np.array([x, y, self.zc])))
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        self.manager.collide(self.robot, data, fcl.defaultCollisionCallback)
        return data.result.is_collision




class FclColumns:
    """The band occupancy as ONE ``fcl.BVHModel``: a closed box mesh per occupied 2D column.

    Equivalent to the 3D voxels for a robot box spanning the band (each
    column is the union of its voxels' xy square times the band, and no
    column fits inside the robot box in z, so triangle tests see every
    contact). The fastest python-fcl representation we found (one
    narrow-phase call per pose, BVH traversal in C++).
    """

    FACES = ((0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3))

    def __init__(self, occupied, cs):
        import fcl

        self.fcl = fcl
        v = cs.grid.voxel
        idx = np.argwhere(occupied) + np.asarray(cs.origin)[None]
        z0 = math.floor(cs.robot.clearance / v) * v
        z1 = (math.floor(cs.robot.height / v) + 1) * v
        self.zc = 0.5 * (z0 + z1)
        corner = np.array([[dx, dy, dz] for dx in (0, v) for dy in (0, v) for dz in (z0, z1)])
        lo = np.concatenate([idx * v, np.zeros((len(idx), 1))], 1)
        verts = (lo[:, None, :] + corner[None]).reshape(-1, 3)
        tris = (np.arange(len(idx))[:, None, None] * 8 + np.array(self.FACES)[None]).reshape(-1, 3)
        model = fcl.BVHModel()
        model.beginModel(len(verts), len(tris))
        model.addSubModel(verts.astype(np.float64), tris.astype(np.int64))
        model.endModel()
        self.world = fcl.CollisionObject(model, fcl.Transform())
        hz = (z1 - z0) - 0.5 * v
        self.robot = fcl.CollisionObject(fcl.Box(cs.robot.length, cs.robot.width, hz), fcl.Transform())
        self.empty = len(idx) == 0

    def collides(self, pose):
        if self.empty:
            return False
        fcl = self.fcl
        x, y, th = (float(p) for p in pose)
        c, s = math.cos(th), math.sin(th)
        self.robot.setTransform(fcl.Transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]),
                                              np.array([x, y, self.zc])))
        return fcl.collide(self.robot, self.world, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
