"""The label vocabulary (SPEC §2), carried as static, hashable data."""

from __future__ import annotations

import dataclasses

DEFAULT_CLASSES = (
    "bed", "cabinet", "chair", "microwave", "plant",
    "refrigerator", "shelf", "sink", "table", "tv",
)


@dataclasses.dataclass(frozen=True)
class Vocabulary:
    """Label ids and names. Hashable, so it can be static jit metadata.

    Attributes:
      names: tuple of names; ``names[i]`` is the name of label ``i`` for
        ``i >= 0``. Default: ``other`` (0), the ten classes (1..10), ``floor`` (11).
      pad: the padding label (-1); rows with it are invalid.
      other: label of unclassified structure (walls, clutter).
      floor: label of floor points.
    """

    names: tuple[str, ...] = ("other",) + DEFAULT_CLASSES + ("floor",)
    pad: int = -1
    other: int = 0
    floor: int = 11

    def __post_init__(self):
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"vocabulary names must be unique, got {self.names}")
        for field in ("other", "floor"):
            value = getattr(self, field)
            if not 0 <= value < len(self.names):
                raise ValueError(f"vocabulary.{field}={value} is outside 0..{len(self.names) - 1}")
        if self.pad >= 0:
            raise ValueError(f"vocabulary.pad must be negative, got {self.pad}")

    @property
    def num_labels(self) -> int:
        return len(self.names)

    @property
    def object_labels(self) -> tuple[int, ...]:
        """Target-class labels: everything but ``other`` and ``floor``."""
        return tuple(i for i in range(len(self.names)) if i not in (self.other, self.floor))

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(self.names[i] for i in self.object_labels)

    def label_of(self, name: str) -> int:
        """Label id of a class name; ``ValueError`` naming the options otherwise."""
        key = name.strip().lower()
        aliases = {"fridge": "refrigerator", "television": "tv", "living": "living_room"}
        key = aliases.get(key, key)
        try:
            return self.names.index(key)
        except ValueError:
            raise ValueError(f"object {name!r} is not in the vocabulary {self.names}") from None

    def name_of(self, label: int) -> str:
        if label == self.pad:
            return "<pad>"
        return self.names[label]


DEFAULT_VOCAB = Vocabulary()
