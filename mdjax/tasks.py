"""Tasks: the JSON Lines contract (issue 2 §6) and its validated in-memory form.

One object per line::

    {"task_id": "t0", "room": "bedroom", "object": "bed",
     "gt_boxes": [[xmin, ymin, zmin, xmax, ymax, zmax], ...],
     "gt_points": "gt/t0.npy",            # optional, relative to the tasks file
     "score_region": [xmin, ymin, zmin, xmax, ymax, zmax],   # optional
     "search_volume": {"polygon": [[x, y], ...], "z": [zmin, zmax]},  # optional
     "split": "not_in_crop",             # optional
     "start": [x, y, theta],             # optional
     "hidden_polygon": [[x, y], ...],    # optional: convex, the hidden floor region
     "context": "c0007"}                 # optional: the context (view) the task belongs to

``search_volume``, ``split``, ``start`` and ``hidden_polygon`` are needed only
by the computations that use them (coverage, baselines, planning); those call
:meth:`Task.require`. ``hidden_polygon`` is the floor part of the search region
the observation does not see (x, y in metres, validated like
``search_volume.polygon``: at least 3 vertices, convex, non-zero area; stored
counter-clockwise); the uniform baselines draw their targets in it.
``context`` names the group of tasks sharing a room, GT and start (SynthDoor:
one context per doorway view); cluster-level intervals resample it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from mdjax import validate
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary

ROOMS = ("bathroom", "bedroom", "kitchen", "living_room", "office")


@dataclasses.dataclass(frozen=True)
class SearchVolume:
    """A convex floor polygon (counter-clockwise) times a z range.

    Attributes:
      polygon: f32[P 2] vertices in metres, counter-clockwise, convex.
      z: f32[2] ``(zmin, zmax)`` in metres.
    """

    polygon: np.ndarray
    z: np.ndarray

    @classmethod
    def parse(cls, obj, *, field: str = "search_volume") -> "SearchVolume":
        if not isinstance(obj, dict) or "polygon" not in obj or "z" not in obj:
            validate.fail(field, '{"polygon": [[x, y], ...], "z": [zmin, zmax]}', obj)
        return cls(validate.as_polygon(obj["polygon"], field=f"{field}.polygon"),
                   validate.as_z_range(obj["z"], field=f"{field}.z"))

    def to_json(self) -> dict:
        return {"polygon": self.polygon.tolist(), "z": self.z.tolist()}

    @property
    def bounds(self) -> np.ndarray:
        """f32[6] the AABB of the volume."""
        lo, hi = self.polygon.min(0), self.polygon.max(0)
        return np.array([lo[0], lo[1], self.z[0], hi[0], hi[1], self.z[1]], np.float32)

    @property
    def centroid(self) -> np.ndarray:
        """f32[3] area centroid of the polygon at mid height."""
        p, q = self.polygon, np.roll(self.polygon, -1, axis=0)
        cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        area = cross.sum() / 2
        cx = ((p[:, 0] + q[:, 0]) * cross).sum() / (6 * area)
        cy = ((p[:, 1] + q[:, 1]) * cross).sum() / (6 * area)
        return np.array([cx, cy, self.z.mean()], np.float32)


@dataclasses.dataclass(frozen=True)
class Task:
    """One evaluation task (one GT target instance).

    Attributes:
      task_id: unique id, matches ``task_ids`` in the worlds file.
      room: target room type.
      object: queried class name (in the vocabulary).
      label: the queried class's label id.
      gt_boxes: f32[G 6] GT target AABBs; box 0 is the task's instance (its
        centre is the energy's c_gt), all boxes count for ``d``.
      gt_points: f32[P 4] or None; GT room cloud (label 0 where unknown).
      score_region: f32[6] or None; AABB restricting Chamfer.
      search_volume: SearchVolume or None.
      split: visibility split or None.
      start: f32[3] robot start (x, y, θ) or None.
      hidden_polygon: f32[Q 2] convex CCW hidden floor region, or None.
      context: the task's context id, or None.
    """

    task_id: str
    room: str
    object: str
    label: int
    gt_boxes: np.ndarray
    gt_points: np.ndarray | None = None
    score_region: np.ndarray | None = None
    search_volume: SearchVolume | None = None
    split: str | None = None
    start: np.ndarray | None = None
    gt_points_path: str | None = None
    hidden_polygon: np.ndarray | None = None
    context: str | None = None

    def require(self, *fields: str) -> None:
        """Raises ``ValueError`` if any of ``fields`` is missing for this task."""
        for f in fields:
            if getattr(self, f) is None:
                validate.fail(f"task {self.task_id!r}.{f}", f"a {f} (required by this computation)", "none")

    def to_json(self) -> dict:
        obj = {"task_id": self.task_id, "room": self.room, "object": self.object,
               "gt_boxes": self.gt_boxes.tolist()}
        if self.gt_points_path is not None:
            obj["gt_points"] = self.gt_points_path
        if self.score_region is not None:
            obj["score_region"] = self.score_region.tolist()
        if self.search_volume is not None:
            obj["search_volume"] = self.search_volume.to_json()
        if self.split is not None:
            obj["split"] = self.split
        if self.start is not None:
            obj["start"] = self.start.tolist()
        if self.hidden_polygon is not None:
            obj["hidden_polygon"] = self.hidden_polygon.tolist()
        if self.context is not None:
            obj["context"] = self.context
        return obj


def resolve_gt_path(value, base_dir, *, field: str, allow_outside: bool = False) -> Path:
    """``base_dir / value``; refused unless a string path inside ``base_dir`` (the tasks file's
    folder, symlinks resolved) or ``allow_outside``."""
    if not isinstance(value, str) or not value.strip():
        validate.fail(field, "a path string relative to the tasks file's folder", repr(value))
    base = Path(base_dir).resolve()
    path = (base / value).resolve()
    if not allow_outside and not path.is_relative_to(base):
        validate.fail(field, f"a path inside the tasks file's folder {base} (or pass --allow-path-outside)",
                      f"{value!r} -> {path}")
    return path


def parse_task(obj: dict, *, base_dir: str | os.PathLike = ".", vocab: Vocabulary = DEFAULT_VOCAB,
               where: str = "task", load_points: bool = True, allow_path_outside: bool = False) -> Task:
    """Validates one JSON object into a :class:`Task`.

    ``room`` must be one of :data:`ROOMS`; ``gt_points`` is resolved inside
    ``base_dir`` (see :func:`resolve_gt_path`) unless ``allow_path_outside``.
    """
    if not isinstance(obj, dict):
        validate.fail(where, "a JSON object", type(obj).__name__)
    for key in ("task_id", "room", "object", "gt_boxes"):
        if key not in obj:
            validate.fail(f"{where}.{key}", "a value (required field)", "missing")
    unknown = set(obj) - {"task_id", "room", "object", "gt_boxes", "gt_points", "score_region",
                          "search_volume", "split", "start", "hidden_polygon", "context"}
    if unknown:
        validate.fail(where, "only known fields", f"unknown fields {sorted(unknown)}")
    tid = str(obj["task_id"])
    where = f"task {tid!r}"
    if obj["room"] not in ROOMS:
        validate.fail(f"{where}.room", f"one of {ROOMS}", repr(obj["room"]))
    try:
        label = vocab.label_of(str(obj["object"]))
    except ValueError as e:
        raise ValueError(f"{where}.object: {e}") from None
    if label in (vocab.other, vocab.floor):
        validate.fail(f"{where}.object", f"one of {vocab.object_names}", obj["object"])
    boxes = validate.as_boxes(obj["gt_boxes"], field=f"{where}.gt_boxes")
    gt_points = None
    gt_path = obj.get("gt_points")
    if gt_path is not None:
        full = resolve_gt_path(gt_path, base_dir, field=f"{where}.gt_points", allow_outside=allow_path_outside)
        if load_points:
            gt_points = load_gt_points(full, field=f"{where}.gt_points", vocab=vocab)
    region = None
    if obj.get("score_region") is not None:
        region = validate.as_boxes(obj["score_region"], field=f"{where}.score_region")
        if region.shape[0] != 1:
            validate.fail(f"{where}.score_region", "one AABB", region.tolist())
        region = region[0]
    volume = None
    if obj.get("search_volume") is not None:
        volume = SearchVolume.parse(obj["search_volume"], field=f"{where}.search_volume")
    start = None
    if obj.get("start") is not None:
        try:
            start = np.asarray(obj["start"], dtype=np.float64)
        except (TypeError, ValueError):
            validate.fail(f"{where}.start", "[x, y, theta] numbers", obj["start"])
        if start.shape != (3,) or not np.isfinite(start).all():
            validate.fail(f"{where}.start", "[x, y, theta] finite", obj["start"])
        if np.abs(start[:2]).max() > validate.COORD_LIMIT:
            validate.fail(f"{where}.start", f"x, y within +-{validate.COORD_LIMIT:g} m", obj["start"])
        start = start.astype(np.float32)
    hidden = None
    if obj.get("hidden_polygon") is not None:
        hidden = validate.as_polygon(obj["hidden_polygon"], field=f"{where}.hidden_polygon")
    context = obj.get("context")
    if context is not None and not isinstance(context, (str, int)):
        validate.fail(f"{where}.context", "a string id", context)
    return Task(task_id=tid, room=str(obj["room"]), object=vocab.names[label], label=label,
                gt_boxes=boxes, gt_points=gt_points, score_region=region, search_volume=volume,
                split=None if obj.get("split") is None else str(obj["split"]), start=start,
                gt_points_path=gt_path, hidden_polygon=hidden,
                context=None if context is None else str(context))


def load_gt_points(path: Path, *, field: str, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Loads an ``.npy`` ``[P 3]`` (label 0 added) or ``[P 4]`` GT cloud."""
    if not path.is_file():
        validate.fail(field, "an existing .npy file", str(path))
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as e:  # corrupt or wrong format
        raise ValueError(f"{field}: could not read {path}: {e}") from None
    if arr.ndim != 2 or arr.shape[-1] not in (3, 4):
        validate.fail(field, "an array [P, 3] or [P, 4]", f"shape {arr.shape} in {path}")
    if arr.shape[-1] == 3:
        arr = np.concatenate([arr, np.zeros((arr.shape[0], 1), arr.dtype)], axis=1)
    return validate.as_points(arr, field=field, ranks=(2,), vocab=vocab)


def read_tasks(path: str | os.PathLike, *, vocab: Vocabulary = DEFAULT_VOCAB, load_points: bool = True,
               allow_path_outside: bool = False) -> list[Task]:
    """Reads a tasks ``.jsonl`` file (UTF-8); ids must be unique."""
    path = Path(path)
    if not path.is_file():
        validate.fail("tasks", "an existing JSON Lines file", str(path))
    tasks, seen = [], set()
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        validate.fail("tasks", "a UTF-8 JSON Lines file", f"a binary file {path} (byte {e.start} is not UTF-8)")
    for lineno, line in enumerate(text.split("\n"), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"tasks line {lineno}: invalid JSON ({e.msg}) in {path}") from None
        task = parse_task(obj, base_dir=path.parent, vocab=vocab, where=f"tasks line {lineno}",
                          load_points=load_points, allow_path_outside=allow_path_outside)
        if task.task_id in seen:
            validate.fail(f"tasks line {lineno}.task_id", "unique ids", task.task_id)
        seen.add(task.task_id)
        tasks.append(task)
    if not tasks:
        validate.fail("tasks", "at least one task", f"an empty file {path}")
    return tasks


def write_tasks(path: str | os.PathLike, tasks: Sequence[Task]) -> None:
    """Writes tasks atomically as JSON Lines (GT point files are not written)."""
    from mdjax.io import atomic_write_text

    atomic_write_text(path, "".join(json.dumps(t.to_json()) + "\n" for t in tasks))


def gt_box_arrays(tasks: Sequence[Task]) -> tuple[np.ndarray, np.ndarray]:
    """Stacks GT boxes into ``f32[T G 6]`` and a ``bool[T G]`` validity mask."""
    g = max(t.gt_boxes.shape[0] for t in tasks)
    boxes = np.zeros((len(tasks), g, 6), np.float32)
    mask = np.zeros((len(tasks), g), bool)
    for i, t in enumerate(tasks):
        boxes[i, : len(t.gt_boxes)] = t.gt_boxes
        mask[i, : len(t.gt_boxes)] = True
    return boxes, mask


def score_region_array(tasks: Sequence[Task]) -> np.ndarray:
    """``f32[T 6]``; tasks without a score region get an infinite box."""
    inf = np.array([-math.inf] * 3 + [math.inf] * 3, np.float32)
    return np.stack([t.score_region if t.score_region is not None else inf for t in tasks])
