"""Matterport3D categories onto the mdjax label vocabulary (mpcat40 + raw names).

The Matterport3D ``category_mapping.tsv`` maps every raw annotator category
(column ``index``, 1-based; the id stored per face in region ``.ply`` meshes
and as ``category_mapping_index`` in ``.house`` ``C`` records) to the 40
``mpcat40`` classes. Our vocabulary (``mdjax.vocab``) is ``other`` (0), ten
target classes (1..10) and ``floor`` (11). The rule, applied to one category:

* mpcat40 ``bed, cabinet, chair, plant, shelving, sink, table, tv_monitor,
  floor`` → ``bed, cabinet, chair, plant, shelf, sink, table, tv, floor``;
* mpcat40 ``appliances`` lumps refrigerators, microwaves, stoves, washers…:
  the raw name decides — a word ``refrigerator``/``fridge``/``frige`` →
  ``refrigerator``, a word ``microwave`` → ``microwave``, anything else →
  ``other``;
* every other mpcat40 class (and void/unlabeled, and ids not in the table) →
  ``other``.

Nothing else is merged (``counter``, ``chest_of_drawers``, ``stool``,
``seating`` stay ``other``), so the mapping is mpcat40's own grouping.

Two sources: :func:`load_category_mapping` reads the real ``category_mapping.tsv``
at runtime; :data:`EMBEDDED_LABELS` (``_mpcat40_table.py``) is the same rule
applied once to that file (Matterport3D metadata, MIT licence, Chang et al.
2017, https://github.com/niessner/Matterport ``metadata/category_mapping.tsv``)
and shipped with the package so that no download is needed.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mdjax.vocab import DEFAULT_VOCAB, Vocabulary

MPCAT40_TO_CLASS = {
    "bed": "bed", "cabinet": "cabinet", "chair": "chair", "plant": "plant", "shelving": "shelf",
    "sink": "sink", "table": "table", "tv_monitor": "tv", "floor": "floor",
}
"""mpcat40 name → our class name, for the mpcat40 classes that map one to one."""

_REFRIGERATOR = re.compile(r"\b(refrigerator|fridge|frige)s?\b")
_MICROWAVE = re.compile(r"\bmicrowave\b")


def class_name_of(raw_name: str, mpcat40_name: str) -> str:
    """Our class name (or ``"other"``) for one Matterport category (the rule above)."""
    mp = mpcat40_name.strip().lower().replace(" ", "_")
    raw = raw_name.strip().lower().replace("#", " ")
    if mp == "appliances":
        if _REFRIGERATOR.search(raw):
            return "refrigerator"
        if _MICROWAVE.search(raw):
            return "microwave"
        return "other"
    return MPCAT40_TO_CLASS.get(mp, "other")


def label_of(raw_name: str, mpcat40_name: str, *, vocab: Vocabulary = DEFAULT_VOCAB) -> int:
    """Our label id for one Matterport category (``vocab.other`` when unmapped)."""
    name = class_name_of(raw_name, mpcat40_name)
    if name == "other":
        return vocab.other
    return vocab.label_of(name)


@dataclasses.dataclass(frozen=True)
class CategoryMapping:
    """Rows of ``category_mapping.tsv`` needed for labelling.

    Attributes:
      index: i64[C] the ``index`` column (raw category ids, 1-based).
      raw_category: C raw annotator names.
      category: C cleaned names.
      mpcat40index: i64[C].
      mpcat40: C mpcat40 names.
    """

    index: np.ndarray
    raw_category: tuple[str, ...]
    category: tuple[str, ...]
    mpcat40index: np.ndarray
    mpcat40: tuple[str, ...]

    def labels(self, *, vocab: Vocabulary = DEFAULT_VOCAB) -> dict[int, int]:
        """``{raw category id: our label}`` for every row."""
        return {int(i): label_of(r, m, vocab=vocab) for i, r, m in zip(self.index, self.raw_category, self.mpcat40)}


def load_category_mapping(path: str | os.PathLike) -> CategoryMapping:
    """Reads Matterport3D ``category_mapping.tsv`` (tab separated, header row).

    Raises:
      ValueError: naming the file, line and column for a missing column, a
        non-integer id or a duplicate index.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"category mapping: expected an existing .tsv file, got {path}")
    need = ("index", "raw_category", "category", "mpcat40index", "mpcat40")
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh, delimiter="\t")
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}: line 1: expected a header row, got an empty file") from None
        missing = [c for c in need if c not in header]
        if missing:
            raise ValueError(f"{path}: line 1: expected columns {list(need)}, missing {missing}")
        col = {c: header.index(c) for c in need}
        rows = {c: [] for c in need}
        seen = set()
        for lineno, row in enumerate(reader, 2):
            if not row or not any(row):
                continue
            if len(row) < len(header):
                row = row + [""] * (len(header) - len(row))
            for c in ("index", "mpcat40index"):
                try:
                    int(row[col[c]])
                except ValueError:
                    raise ValueError(f"{path}: line {lineno}: column {c!r}: expected an integer, "
                                     f"got {row[col[c]]!r}") from None
            idx = int(row[col["index"]])
            if idx in seen:
                raise ValueError(f"{path}: line {lineno}: column 'index': duplicate id {idx}")
            seen.add(idx)
            for c in need:
                rows[c].append(row[col[c]])
    return CategoryMapping(index=np.asarray(rows["index"], np.int64), raw_category=tuple(rows["raw_category"]),
                           category=tuple(rows["category"]), mpcat40index=np.asarray(rows["mpcat40index"], np.int64),
                           mpcat40=tuple(rows["mpcat40"]))


def embedded_labels(*, vocab: Vocabulary = DEFAULT_VOCAB) -> dict[int, int]:
    """``{raw category id: our label}`` from the shipped table (ids not listed are ``other``)."""
    from mdjax.matterport._mpcat40_table import ROWS

    return {idx: label_of(raw, mp, vocab=vocab) for idx, raw, mp in ROWS}


def label_lookup(mapping: Mapping[int, int] | None = None, *, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """A dense ``i32[K]`` table ``lut[raw id] = label``; unmapped ids get ``vocab.other``.

    Args:
      mapping: ``{raw category id: label}``; default :func:`embedded_labels`.
    """
    mapping = embedded_labels(vocab=vocab) if mapping is None else mapping
    size = max([0, *mapping.keys()]) + 1
    lut = np.full(size, vocab.other, np.int32)
    for k, v in mapping.items():
        if k >= 0:
            lut[k] = v
    return lut


def map_ids(ids: np.ndarray, lut: np.ndarray, *, other: int = 0) -> np.ndarray:
    """``i32[...]`` labels for raw category ids (negative or out-of-table ids → ``other``)."""
    ids = np.asarray(ids, np.int64)
    ok = (ids >= 0) & (ids < len(lut))
    out = np.full(ids.shape, other, np.int32)
    out[ok] = lut[ids[ok]]
    return out
