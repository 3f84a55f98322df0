"""Synthetic labelled rooms for the planner tests and benchmark (seeded).

A room is a floor grid (label 11 at z = 0), four walls (label 0, up to
2.5 m) and random axis-aligned or rotated boxes sampled on their surfaces
(labels 1..10, heights 0.3-1.2 m). Point counts are exact.
"""

from __future__ import annotations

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
