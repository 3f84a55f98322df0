"""Region segmentation side files: ``region<k>.fsegs.json`` and ``region<k>.semseg.json``.

``fsegs.json`` holds ``segIndices``: one segment id per face of ``region<k>.ply``
(in face order). ``semseg.json`` holds ``segGroups``: object instances, each
with a raw annotator ``label`` (the ``raw_category`` column of
``category_mapping.tsv``) and the ``segments`` it is made of. Together they
label faces without the per-face ``category_id``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from mdjax.matterport.labels import CategoryMapping, label_of
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary


@dataclasses.dataclass(frozen=True)
class SegGroup:
    """One object instance of a ``semseg.json``."""

    id: int
    label: str
    segments: tuple[int, ...]


def _load_json(path: Path, what: str):
    if not path.is_file():
        raise ValueError(f"{what}: expected an existing .json file, got {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: line {e.lineno}: invalid JSON ({e.msg})") from None


def read_fsegs(path: str | os.PathLike) -> np.ndarray:
    """i64[F] the segment id of each face (``segIndices``)."""
    path = Path(path)
    obj = _load_json(path, "fsegs")
    if not isinstance(obj, dict) or not isinstance(obj.get("segIndices"), list):
        raise ValueError(f"{path}: field 'segIndices': expected a list of integers, got "  # noqa: TRY004
                         f"{type(obj.get('segIndices') if isinstance(obj, dict) else obj).__name__}")
    seg = obj["segIndices"]
    bad = next((i for i, s in enumerate(seg) if not isinstance(s, int) or isinstance(s, bool)), None)
    if bad is not None:
        raise ValueError(f"{path}: field 'segIndices[{bad}]': expected an integer, got {seg[bad]!r}")
    return np.asarray(seg, np.int64)


def read_semseg(path: str | os.PathLike) -> list[SegGroup]:
    """The ``segGroups`` of a ``semseg.json`` (``id`` defaults to the position)."""
    path = Path(path)
    obj = _load_json(path, "semseg")
    groups = obj.get("segGroups") if isinstance(obj, dict) else None
    if not isinstance(groups, list):
        raise ValueError(f"{path}: field 'segGroups': expected a list of objects, got "  # noqa: TRY004
                         f"{type(groups).__name__}")
    out = []
    for i, g in enumerate(groups):
        where = f"{path}: field 'segGroups[{i}]"
        if not isinstance(g, dict) or "label" not in g or "segments" not in g:
            raise ValueError(f"{where}': expected an object with 'label' and 'segments', got {g!r:.80}")
        segs = g["segments"]
        if not isinstance(segs, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in segs):
            raise ValueError(f"{where}.segments': expected a list of integers, got {segs!r:.80}")
        gid = g.get("id", g.get("objectId", i))
        out.append(SegGroup(id=int(gid), label=str(g["label"]), segments=tuple(segs)))
    return out


def face_labels_from_semseg(seg_indices: np.ndarray, groups: list[SegGroup], mapping: CategoryMapping, *,
                            vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """i32[F] our label per face via segment → group raw label → tsv ``raw_category`` → mpcat40.

    Raw labels not in the tsv (and faces of no group) are ``other``.
    """
    mp40 = {r.strip().lower(): m for r, m in zip(mapping.raw_category, mapping.mpcat40)}
    seg_label: dict[int, int] = {}
    for g in groups:
        m = mp40.get(g.label.strip().lower())
        lab = vocab.other if m is None else label_of(g.label, m, vocab=vocab)
        for s in g.segments:
            seg_label[s] = lab
    return np.array([seg_label.get(int(s), vocab.other) for s in np.asarray(seg_indices)], np.int32)
