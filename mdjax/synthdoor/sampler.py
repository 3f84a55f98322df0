"""The SynthDoor samplers' hypotheses and the benchmark reader.

The samplers are registered world sources (:mod:`mdjax.sources`: ``room_prior``,
``noisy_oracle``); the registry fuses the context's visible observed cloud
(re-deduplicated on a :data:`VISIBLE_VOXEL` grid) into every world (SPEC §2).
The functions here return the hypothesised geometry, rendered
hypothesised geometry as labelled surface points: object parts at
:data:`OBJECT_DENSITY` points per m² (mean spacing ≈ 0.11 m, so a part can
split into a few instances under the 0.10 m instance voxel; their AABBs stay
inside the part's), room structure (floor, walls; no
ceiling) at :data:`STRUCTURE_DENSITY` per m².

* :func:`room_prior_hypotheses` — an honest, non-learned generative prior. It
  sees only what a robot at the door has: the visible cloud, the doorway
  (its jambs and lintel are in view: ``shell.door``), the wall height and
  thickness (the ceiling and the door reveal are in view), the camera pose
  and the task's completion side — never the GT room extent or layout. Per task it (1) marks the
  classes seen in the visible cloud (≥ :data:`MIN_SEEN` points), (2) forms
  the Bayesian room posterior under the room–object prior
  (:func:`.prior.room_posterior`), and per sample (3) draws a room type from
  it, (4) the room's extent: the far wall from the visible wall points when
  seen, else from the type's size range; the wall on the non-completion side
  likewise; the completion side's extent from the type's size range
  (:func:`.layout.sample_room_dims`), at least covering what was seen, (5) a
  furniture layout from the prior (:func:`.layout.sample_layout`) restricted
  to the hidden part (the visible part is already the fused observation),
  with the queried object forced into the hidden part when
  ``conditioned=True``.
* :func:`noisy_oracle_hypotheses` — the GT layout with known noise: each GT
  instance kept with probability ``1 − miss``, its parts translated together
  by ``N(0, jitter² I₂)`` in the floor plane (clipped to stay in the room),
  on the GT room structure. A sanity check, not a method.

A whole benchmark through any source into a worlds file: :mod:`mdjax.synthdoor.sample`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mdjax.synthdoor import layout as L
from mdjax.synthdoor.generator import hidden_polygon
from mdjax.synthdoor.prior import prior_matrix, room_posterior
from mdjax.tasks import ROOMS, read_tasks
from mdjax.vocab import DEFAULT_VOCAB

OBJECT_DENSITY = 80.0
STRUCTURE_DENSITY = 12.0
VISIBLE_VOXEL = 0.10
MIN_SEEN = 10


# -- rendering --------------------------------------------------------------
def box_surface_points(boxes, labels, density: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform random points on all faces of many boxes at once.

    Args:
      boxes: f[B 6] AABBs (m); labels: int[B]; density: points per m² (each
        face gets at least 2 points).

    Returns:
      f32[P 4] rows (x, y, z, label).
    """
    b = np.asarray(boxes, np.float64).reshape(-1, 6)
    if len(b) == 0:
        return np.zeros((0, 4), np.float32)
    size = b[:, 3:] - b[:, :3]
    # faces: (fixed axis, side); area = product of the other two extents
    axis = np.repeat(np.arange(3), 2)[None].repeat(len(b), 0)            # [B 6]
    side = np.tile([0, 1], 3)[None].repeat(len(b), 0)
    area = np.stack([size[:, 1] * size[:, 2]] * 2 + [size[:, 0] * size[:, 2]] * 2 + [size[:, 0] * size[:, 1]] * 2, 1)
    count = np.maximum(2, np.ceil(area * density)).astype(np.int64).ravel()
    box_idx = np.repeat(np.repeat(np.arange(len(b)), 6), count)
    ax = np.repeat(axis.ravel(), count)
    sd = np.repeat(side.ravel(), count)
    u = rng.uniform(size=(len(box_idx), 3))
    pts = b[box_idx, :3] + u * size[box_idx]
    rows = np.arange(len(box_idx))
    pts[rows, ax] = np.where(sd == 1, b[box_idx, 3 + ax], b[box_idx, ax])
    return np.column_stack((pts, np.asarray(labels, np.float64)[box_idx])).astype(np.float32)


def structure_boxes(shell: L.Shell) -> tuple[np.ndarray, np.ndarray]:
    """Floor and walls of a shell, no ceiling, no corridor: ``(boxes f[B 6], labels int[B])``."""
    sb = [(b, lab) for b, lab, role in L.shell_boxes(shell, corridor=False) if role == "room"]
    sb = [(b, lab) for b, lab in sb if not (b[2] >= shell.height - 1e-9)]  # drop the ceiling slab
    return np.array([b for b, _ in sb]), np.array([lab for _, lab in sb])


def in_polygon(xy: np.ndarray, poly: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
    """bool[P]: points inside a convex CCW polygon grown by ``margin`` (m)."""
    e0, e1 = poly, np.roll(poly, -1, 0)
    ed = e1 - e0
    ln = np.linalg.norm(ed, axis=1)
    cross = (ed[None, :, 0] * (xy[:, None, 1] - e0[None, :, 1]) - ed[None, :, 1] * (xy[:, None, 0] - e0[None, :, 0]))
    return (cross / ln[None] >= -margin).all(1)


def instances_points(instances, rng, *, density: float = OBJECT_DENSITY) -> np.ndarray:
    """f32[P 4] surface points of instances (every part, its label)."""
    if not instances:
        return np.zeros((0, 4), np.float32)
    parts = np.concatenate([i.parts for i in instances])
    labels = np.concatenate([[i.label] * len(i.parts) for i in instances])
    return box_surface_points(parts, labels, density, rng)


# -- benchmark access ---------------------------------------------------------
def load_benchmark(bench_dir):
    """Reads a SynthDoor benchmark directory.

    Returns:
      ``(tasks, contexts)``: the tasks (GT clouds loaded) and a dict
      context id -> record (``contexts.jsonl``) with ``visible`` loaded as f32[V 4]
      (``visible_points``) and ``bench_dir`` the directory it was read from.
    """
    d = Path(bench_dir)
    for f in ("tasks.jsonl", "contexts.jsonl"):
        if not (d / f).is_file():
            raise ValueError(f"bench: expected a SynthDoor directory with {f}, missing in {d}")
    tasks = read_tasks(d / "tasks.jsonl")
    contexts = {}
    with open(d / "contexts.jsonl") as fh:
        for line in fh:
            if line.strip():
                rec = json.loads(line)
                rec["visible_points"] = np.load(d / rec["visible"]).astype(np.float32)
                rec["bench_dir"] = str(d)
                contexts[rec["context"]] = rec
    return tasks, contexts


def shell_of(rec) -> L.Shell:
    """The GT room shell of a context record."""
    s = rec["shell"]
    return L.Shell(s["width"], s["depth"], s["height"], s["thickness"], tuple(s["door"]),
                   None if s.get("notch") is None else tuple(s["notch"]))


def _context_of(task_id: str) -> str:
    return task_id.split("_", 1)[0]


def seen_classes(visible: np.ndarray, *, min_points: int = MIN_SEEN) -> np.ndarray:
    """bool[10]: classes (vocabulary order) with at least ``min_points`` visible points."""
    labels = visible[:, 3].astype(np.int64)
    counts = np.bincount(labels[labels >= 0], minlength=DEFAULT_VOCAB.num_labels)
    return counts[list(DEFAULT_VOCAB.object_labels)] >= min_points


# -- room-prior sampler ---------------------------------------------------------
def _observed_extent(rec, visible: np.ndarray):
    """Far-wall y and non-completion-side wall x estimated from visible wall points (None when unseen)."""
    s = rec["shell"]
    wall = visible[(visible[:, 3] == DEFAULT_VOCAB.other) & (visible[:, 2] > 0.3) & (visible[:, 2] < 2.0)
                   & (visible[:, 1] > 0.3)]
    far = None
    if len(wall) >= 20:
        y = np.quantile(wall[:, 1], 0.95)
        if np.sum(np.abs(wall[:, 1] - y) < 0.05) >= 10:
            far = float(y)
    near = None
    x0, x1 = s["door"][0], s["door"][1]
    if rec["side"] == "right":
        cand = wall[wall[:, 0] < x0 - 0.05]
        if len(cand) >= 10:
            near = float(np.quantile(cand[:, 0], 0.05))
    else:
        cand = wall[wall[:, 0] > x1 + 0.05]
        if len(cand) >= 10:
            near = float(np.quantile(cand[:, 0], 0.95))
    return far, near


def room_prior_sample(rec, target: str | None, rng: np.random.Generator, *, posterior=None,
                      conditioned: bool = True, prior=None, wall_prob: float = 1.0):
    """One room-prior hypothesis for a context (module docstring, steps 3–5).

    Returns:
      ``(world f32[P 4] hypothesis points without the visible cloud, instances, shift_x, shell)``;
      instances are in the sample's room frame, which is the world frame shifted by ``shift_x`` along x.
    """
    visible = rec["visible_points"]
    if posterior is None:
        posterior = room_posterior(seen_classes(visible), prior=prior)
    room = ROOMS[int(rng.choice(len(ROOMS), p=posterior))]
    _, w_draw, d_draw, _ = L.sample_room_dims(room, rng)  # the generator's room-size law
    s = rec["shell"]
    x0, x1 = s["door"][0], s["door"][1]
    dw = x1 - x0
    far, near = _observed_extent(rec, visible)
    vis_in = visible[visible[:, 1] > 0.02]
    vmax_y = float(vis_in[:, 1].max()) if len(vis_in) else 0.5
    depth = far if far is not None else max(d_draw, vmax_y + 0.05)
    margin = None
    if near is not None:
        margin = (x0 - near) if rec["side"] == "right" else (near - x1)
    if margin is None or margin <= 0:
        margin = rng.uniform(*L.DOOR_MARGIN)
    width = w_draw
    if len(vis_in):
        seen_span = (vis_in[:, 0].max() - (x0 - margin)) if rec["side"] == "right" else ((x1 + margin) - vis_in[:, 0].min())
        width = max(width, float(seen_span) + 0.05)
    width = max(width, margin + dw + 0.6)
    west = x0 - margin if rec["side"] == "right" else x1 + margin - width
    shell = L.Shell(float(width), float(depth), float(s["height"]), float(s["thickness"]),
                    (float(x0 - west), float(x1 - west), float(s["door"][2])))
    cam = np.asarray(rec["camera"]["cam_to_world"])[:2, 3] - [west, 0.0]
    hidden = hidden_polygon(shell, rec["side"], cam)
    force = target if conditioned else None
    instances = L.sample_layout(shell, room, rng, prior=prior_matrix() if prior is None else prior, force=force,
                                force_region=hidden, wall_prob=wall_prob,
                                region=hidden)
    sb, sl = structure_boxes(shell)
    struct = box_surface_points(sb, sl, STRUCTURE_DENSITY, rng)
    struct = struct[in_polygon(struct[:, :2].astype(np.float64), hidden, margin=shell.thickness + 0.02)]
    pts = np.concatenate([struct, instances_points(instances, rng)])
    pts[:, 0] += west
    return pts, instances, west, shell


def room_prior_hypotheses(rec, target: str, num_samples: int, rng: np.random.Generator, *,
                          conditioned: bool = True, prior=None, wall_prob: float = 1.0) -> list[np.ndarray]:
    """``num_samples`` room-prior hypotheses (each f32[P_i 4], without the visible cloud) for one task;
    ``prior`` (f[10 5], default π) and ``wall_prob`` (:func:`.layout.sample_layout`) let a
    misspecified sampler (:mod:`.misspecified`) reuse every other step."""
    post = room_posterior(seen_classes(rec["visible_points"]), prior=prior)
    return [room_prior_sample(rec, target, rng, posterior=post, conditioned=conditioned, prior=prior,
                              wall_prob=wall_prob)[0]
            for _ in range(num_samples)]


# -- noisy oracle ---------------------------------------------------------------
def gt_instances(rec) -> list[L.Instance]:
    """The context's GT instances (vocabulary classes and clutter)."""
    return [L.Instance(i["name"], int(i["label"]), np.asarray(i["parts"], np.float64), i["wall"])
            for i in rec["instances"]]


def noisy_oracle_layouts(instances, shell: L.Shell, num_samples: int, rng: np.random.Generator, *,
                         miss: float = 0.2, jitter: float = 0.3):
    """Noisy copies of a GT layout (vectorised over samples).

    Args:
      instances: GT instances (I of them).
      shell: GT shell (offsets are clipped so footprints stay in ``[0, W] × [0, D]``).
      num_samples: N.
      miss: probability in [0, 1) that an instance is dropped.
      jitter: standard deviation (m, >= 0) of the horizontal offset.

    Returns:
      ``(keep bool[N I], offset f64[N I 2], layouts)``: the draws (before
      clipping) and, per sample, the kept, shifted instances.
    """
    if not 0 <= miss < 1:
        raise ValueError(f"miss: expected in [0, 1), got {miss}")
    if not jitter >= 0:
        raise ValueError(f"jitter: expected >= 0 m, got {jitter}")
    n, k = int(num_samples), len(instances)
    keep = rng.uniform(size=(n, k)) >= miss
    offset = rng.normal(0.0, jitter, size=(n, k, 2))
    fps = np.array([L.footprint(i.parts) for i in instances]).reshape(k, 4)
    lo = -fps[None, :, :2]
    hi = np.array([shell.width, shell.depth])[None, None] - fps[None, :, 2:]
    clipped = np.clip(offset, lo, np.maximum(lo, hi))
    layouts = []
    for s in range(n):
        cur = []
        for j, inst in enumerate(instances):
            if keep[s, j]:
                dx, dy = clipped[s, j]
                cur.append(L.Instance(inst.name, inst.label, inst.parts + [dx, dy, 0.0, dx, dy, 0.0], inst.wall))
        layouts.append(cur)
    return keep, offset, layouts


def noisy_oracle_hypotheses(rec, num_samples: int, rng: np.random.Generator, *, miss: float = 0.2,
                            jitter: float = 0.3) -> list[np.ndarray]:
    """``num_samples`` noisy-oracle hypotheses (each f32[P_i 4], without the visible cloud)."""
    shell = shell_of(rec)
    sb, sl = structure_boxes(shell)
    _, _, layouts = noisy_oracle_layouts(gt_instances(rec), shell, num_samples, rng, miss=miss, jitter=jitter)
    return [np.concatenate([box_surface_points(sb, sl, STRUCTURE_DENSITY, rng), instances_points(lay, rng)])
            for lay in layouts]


__all__ = ["box_surface_points", "load_benchmark", "seen_classes", "shell_of", "room_prior_sample",
           "room_prior_hypotheses", "noisy_oracle_layouts", "noisy_oracle_hypotheses"]
