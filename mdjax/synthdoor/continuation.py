"""A continuation sampler: extends the objects cut by the doorway view into the hidden part.

What an outpainting model does with doorway evidence: an object whose visible
part ends at the edge of the view continues beyond it. Per context:

1. the visible observed cloud's points of the ten classes are split into
   instances (connected components of occupied :data:`VOXEL` cells, 26-neighbour);
   components under :data:`mdjax.synthdoor.sampler.MIN_SEEN` points are noise;
2. per sample, every instance is *continued*: its box keeps the visible faces
   and grows towards the completion side (x) and away from the door (y) to a
   size drawn from the class's size ranges (:data:`.layout.SIZES`, footprint
   axes in either order), never shrinking what was seen; its height is
   ``max(seen top, drawn height)`` from the floor;
3. the rest is filled from the room prior (:func:`.sampler.room_prior_sample`),
   target-conditioned only when no continued instance has the queried class;
   prior objects whose footprint meets a continued box are dropped.

The continued boxes are rendered like every hypothesised part (surface points,
:data:`.sampler.OBJECT_DENSITY`). Registered in :data:`mdjax.sources.SOURCES`
as ``continuation``.
"""

from __future__ import annotations

import numpy as np

from mdjax.sources import SOURCES
from mdjax.vocab import DEFAULT_VOCAB

VOXEL = 0.10
"""Voxel (m) of the connected components that split the visible cloud into instances."""


def visible_instances(visible: np.ndarray, *, voxel: float = VOXEL, min_points: int | None = None) -> list:
    """``[(label, f64[6] AABB of its visible points)]``: instances of the ten classes in a visible cloud."""
    from scipy import ndimage

    from mdjax.synthdoor.sampler import MIN_SEEN

    min_points = MIN_SEEN if min_points is None else min_points
    v = np.asarray(visible, np.float64)
    out = []
    for lab in DEFAULT_VOCAB.object_labels:
        pts = v[v[:, 3] == lab, :3]
        if len(pts) < min_points:
            continue
        key = np.floor(pts / voxel).astype(np.int64)
        lo = key.min(0)
        k = key - lo
        grid = np.zeros(k.max(0) + 1, bool)
        grid[tuple(k.T)] = True
        comp, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
        ids = comp[tuple(k.T)]
        for c in np.unique(ids):
            p = pts[ids == c]
            if len(p) >= min_points:
                out.append((int(lab), np.r_[p.min(0), p.max(0)]))
    return out


def continue_box(box, label: int, side: str, rng: np.random.Generator) -> np.ndarray:
    """f64[6] the box grown towards the completion side and away from the door to a drawn class size."""
    from mdjax.synthdoor import layout as L

    name = DEFAULT_VOCAB.name_of(label)
    (w0, w1), (d0, d1), (h0, h1) = L.SIZES[name]
    a, b, h = rng.uniform(w0, w1), rng.uniform(d0, d1), rng.uniform(h0, h1)
    sx, sy = (a, b) if rng.uniform() < 0.5 else (b, a)
    out = np.array(box, np.float64)
    sx, sy = max(sx, out[3] - out[0]), max(sy, out[4] - out[1])
    if side == "right":
        out[3] = out[0] + sx
    else:
        out[0] = out[3] - sx
    out[4] = out[1] + sy
    out[2] = 0.0 if out[2] < 0.3 else out[2]  # standing objects reach the floor
    out[5] = max(out[5], out[2] + h) if out[2] == 0.0 else out[5]
    return out


def continuation_sample(rec, target: str | None, rng: np.random.Generator, *, posterior=None, seen=None):
    """One continuation hypothesis: ``(points f32[P 4] without the visible cloud, instances in world frame)``."""
    from mdjax.synthdoor import layout as L
    from mdjax.synthdoor.sampler import instances_points, room_prior_sample

    seen = visible_instances(rec["visible_points"]) if seen is None else seen
    cont = [L.Instance(DEFAULT_VOCAB.name_of(lab), lab, continue_box(b, lab, rec["side"], rng)[None])
            for lab, b in seen]
    has_target = target is not None and any(i.name == target for i in cont)
    pts, inst, shift, _ = room_prior_sample(rec, target, rng, posterior=posterior, conditioned=not has_target)
    world_inst = [L.Instance(i.name, i.label, i.parts + np.array([shift, 0, 0, shift, 0, 0]), i.wall) for i in inst]
    fps = np.array([L.footprint(c.parts) for c in cont]).reshape(-1, 4)

    def clear(i):
        f = L.footprint(i.parts)
        return not np.any((f[0] < fps[:, 2]) & (fps[:, 0] < f[2]) & (f[1] < fps[:, 3]) & (fps[:, 1] < f[3]))

    kept = [i for i in world_inst if clear(i)]
    # the prior's structure points stay; its object points (on or inside any of its instance boxes,
    # clutter included) are dropped and the kept and continued instances re-rendered
    struct = pts
    for i in world_inst:
        b = i.box
        struct = struct[~((struct[:, :3] >= b[:3] - 1e-6) & (struct[:, :3] <= b[3:] + 1e-6)).all(1)]
    objs = instances_points(kept + cont, rng)
    return np.concatenate([struct, objs]).astype(np.float32), kept + cont


def continuation_hypotheses(rec, target: str, num_samples: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``num_samples`` continuation hypotheses (f32[P_i 4], without the visible cloud)."""
    from mdjax.synthdoor.prior import room_posterior
    from mdjax.synthdoor.sampler import seen_classes

    post = room_posterior(seen_classes(rec["visible_points"]))
    seen = visible_instances(rec["visible_points"])
    return [continuation_sample(rec, target, rng, posterior=post, seen=seen)[0] for _ in range(num_samples)]


@SOURCES.register("continuation", scene=True, fuse_visible=True)
def continuation(task, context, num_worlds, rng):
    """Objects cut by the view continued into the hidden part, the rest from the room prior
    (:mod:`mdjax.synthdoor.continuation`)."""
    return continuation_hypotheses(context, task.object, num_worlds, rng)
