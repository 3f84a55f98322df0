"""A small, seeded, procedural example dataset (the README's default data).

Rooms are boxes with a floor (label ``floor``) and walls (``other``);
furniture are axis-aligned boxes of the ten classes, sampled as surface
points. Each task queries one furniture instance; its sampled worlds are a
*noisy oracle*: every GT object kept with probability ``keep``, its centre
jittered by ``N(0, jitter²)`` per horizontal axis, plus one distractor of a
random class, all resampled. The numbers below are illustrative room and
furniture sizes (metres), not calibrated to any dataset; the SynthDoor
benchmark replaces this with a real generator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mdjax.io import atomic_path, save_worlds
from mdjax.tasks import ROOMS, SearchVolume, Task, write_tasks
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import pad_clouds

#: (width, depth, height) of a class's box in metres.
CLASS_SIZES = {
    "bed": (2.0, 1.6, 0.55), "cabinet": (0.9, 0.5, 0.9), "chair": (0.5, 0.5, 0.9),
    "microwave": (0.5, 0.4, 0.3), "plant": (0.4, 0.4, 1.0), "refrigerator": (0.8, 0.7, 1.8),
    "shelf": (1.0, 0.35, 1.8), "sink": (0.6, 0.5, 0.9), "table": (1.4, 0.8, 0.75), "tv": (1.1, 0.1, 0.65),
}
ROOM_OBJECTS = {
    "bathroom": ("sink", "cabinet", "plant", "shelf"),
    "bedroom": ("bed", "cabinet", "chair", "tv", "shelf", "plant"),
    "kitchen": ("refrigerator", "microwave", "sink", "cabinet", "table", "chair"),
    "living_room": ("tv", "table", "chair", "shelf", "plant", "cabinet"),
    "office": ("table", "chair", "shelf", "cabinet", "plant", "tv"),
}


def box_surface_points(box: np.ndarray, density: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform points on the 5 visible faces of an AABB (no bottom face), ``[P 3]``."""
    lo, hi = box[:3], box[3:]
    size = hi - lo
    faces = [(0, 1, hi[2]), (0, 2, lo[1]), (0, 2, hi[1]), (1, 2, lo[0]), (1, 2, hi[0])]
    out = []
    for a, b, c in faces:
        area = size[a] * size[b]
        k = max(4, int(area * density))
        p = np.empty((k, 3))
        p[:, a] = rng.uniform(lo[a], hi[a], k)
        p[:, b] = rng.uniform(lo[b], hi[b], k)
        other = 3 - a - b
        p[:, other] = c
        out.append(p)
    return np.concatenate(out)


def _room_cloud(w: float, d: float, h: float, objects, rng, vocab: Vocabulary, density: float) -> np.ndarray:
    nf = int(w * d * density)
    floor = np.stack([rng.uniform(0, w, nf), rng.uniform(0, d, nf), np.zeros(nf)], 1)
    walls = []
    for (x0, y0, x1, y1) in ((0, 0, w, 0), (0, d, w, d), (0, 0, 0, d), (w, 0, w, d)):
        length = np.hypot(x1 - x0, y1 - y0)
        k = int(length * h * density * 0.5)
        s = rng.uniform(0, 1, k)
        walls.append(np.stack([x0 + s * (x1 - x0), y0 + s * (y1 - y0), rng.uniform(0, h, k)], 1))
    parts = [np.c_[floor, np.full(nf, vocab.floor)], np.c_[np.concatenate(walls), np.zeros(sum(map(len, walls)))]]
    for name, box in objects:
        pts = box_surface_points(box, density, rng)
        parts.append(np.c_[pts, np.full(len(pts), vocab.label_of(name))])
    return np.concatenate(parts).astype(np.float32)


def _place(names, w, d, rng):
    """Non-overlapping boxes on the floor (rejection sampling)."""
    placed = []
    for name in names:
        sx, sy, sz = CLASS_SIZES[name]
        for _ in range(200):
            x, y = rng.uniform(0.2 + sx / 2, w - 0.2 - sx / 2), rng.uniform(0.2 + sy / 2, d - 0.2 - sy / 2)
            box = np.array([x - sx / 2, y - sy / 2, 0.0, x + sx / 2, y + sy / 2, sz])
            if all(np.any(box[:3] > b[3:] + 0.1) or np.any(b[:3] > box[3:] + 0.1) for _, b in placed):
                placed.append((name, box))
                break
    return placed


#: Clearance (m) between the example's robot start and any furniture box (> the default footprint's circumradius).
START_CLEARANCE = 0.45


def free_start(objects, w: float, d: float, clearance: float = START_CLEARANCE) -> np.ndarray:
    """A start ``(x, y, θ = π/2)`` inside the search polygon, near the ``y = 0`` wall (the door side),
    at least ``clearance`` from every furniture box and wall (deterministic: no random draw)."""
    xs = sorted(np.arange(clearance, w - clearance + 1e-9, 0.05), key=lambda x: (abs(x - w / 2), x))
    for y in np.arange(clearance, d - clearance + 1e-9, 0.05):
        for x in xs:
            if all(np.hypot(max(b[0] - x, 0.0, x - b[3]), max(b[1] - y, 0.0, y - b[4])) >= clearance
                   for _, b in objects):
                return np.array([x, y, np.pi / 2], np.float32)
    return np.array([w / 2, d / 2, np.pi / 2], np.float32)


def make_example(num_tasks: int = 6, num_worlds: int = 16, *, seed: int = 0, density: float = 100.0,
                 keep: float = 0.85, jitter: float = 0.6, vocab: Vocabulary = DEFAULT_VOCAB):
    """Builds ``(tasks, points f32[T N M 4], task_ids)``; GT clouds are in ``task.gt_points``.

    Each task's robot start lies inside its search polygon, clear of the GT furniture
    (:func:`free_start`), so every command (``eval gen``, ``eval plan``, ``collide``,
    ``baseline``) runs on the example.
    """
    for name, value, lo in (("tasks", num_tasks, 1), ("worlds", num_worlds, 1)):
        if isinstance(value, bool) or int(value) != value or value < lo:
            raise ValueError(f"--{name}: expected an integer >= {lo}, got {value!r}")
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density: expected a positive number, got {density!r}")
    rng = np.random.default_rng(seed)
    tasks, worlds = [], []
    for t in range(num_tasks):
        room = ROOMS[t % len(ROOMS)]
        w, d, h = rng.uniform(3.5, 6.0), rng.uniform(3.0, 5.0), 2.6
        names = list(rng.choice(ROOM_OBJECTS[room], size=min(4, len(ROOM_OBJECTS[room])), replace=False))
        objects = _place(names, w, d, rng)
        target_name, target_box = objects[0]
        gt = _room_cloud(w, d, h, objects, rng, vocab, density)
        # the GT box is the AABB of the target's GT points (its only instance of the class here)
        tgt = gt[np.round(gt[:, 3]) == vocab.label_of(target_name), :3]
        target_box = np.r_[tgt.min(0), tgt.max(0)]
        samples = []
        for _ in range(num_worlds):
            objs = []
            for name, box in objects:
                if rng.uniform() > keep:
                    continue
                shift = np.r_[rng.normal(0, jitter, 2), 0.0]
                objs.append((name, box + np.r_[shift, shift]))
            extra = vocab.object_names[rng.integers(len(vocab.object_names))]
            objs += _place([extra], w, d, rng)
            samples.append(_room_cloud(w, d, h, objs, rng, vocab, density))
        worlds.append(samples)
        poly = np.array([[0.1, 0.1], [w - 0.1, 0.1], [w - 0.1, d - 0.1], [0.1, d - 0.1]], np.float32)
        tasks.append(Task(task_id=f"ex{t:03d}", room=room, object=target_name, label=vocab.label_of(target_name),
                          gt_boxes=target_box[None].astype(np.float32), gt_points=gt,
                          search_volume=SearchVolume(poly, np.array([0.0, 2.5], np.float32)),
                          split=("partially_in_crop", "not_in_crop")[t % 2],
                          start=free_start(objects, w, d),
                          gt_points_path=f"gt/ex{t:03d}.npy"))
    m = max(len(c) for s in worlds for c in s)
    from mdjax.worlds import bucket_size

    m = bucket_size(m)
    points = np.stack([pad_clouds(s, m, vocab) for s in worlds])
    return tasks, points, [t.task_id for t in tasks]


def write_example(out_dir, **kwargs) -> dict:
    """Writes ``tasks.jsonl``, ``worlds.npz`` and ``gt/*.npy`` under ``out_dir``."""
    from mdjax.runlock import check_run_dir

    out = check_run_dir(out_dir, field="out")
    tasks, points, ids = make_example(**kwargs)
    (out / "gt").mkdir(parents=True, exist_ok=True)
    for t in tasks:
        with atomic_path(out / t.gt_points_path, suffix=".npy") as tmp:
            np.save(tmp, t.gt_points)
    write_tasks(out / "tasks.jsonl", tasks)
    save_worlds(out / "worlds.npz", points, task_ids=ids)
    return {"tasks": str(out / "tasks.jsonl"), "worlds": str(out / "worlds.npz"), "num_tasks": len(tasks),
            "shape": list(points.shape)}
