"""Matterport3D ``.house`` files (``house_segmentations/<id>.house``).

Format (Matterport3D ``data_organization.md``; record order and field counts
as read by Matterport's own ``mpview`` reader): an optional first line
``ASCII 1.1``, then one record per line, fields separated by white space::

    H name label #images #panoramas #vertices #surfaces #segments #objects #categories #regions #portals #levels 0 0 0 0 0 xlo ylo zlo xhi yhi zhi 0 0 0 0 0
    L level_index #regions label px py pz xlo ylo zlo xhi yhi zhi 0 0 0 0 0
    R region_index level_index 0 0 label px py pz xlo ylo zlo xhi yhi zhi height 0 0 0 0
    P portal_index region0_index region1_index label xlo ylo zlo xhi yhi zhi 0 0 0 0
    S surface_index region_index 0 label px py pz nx ny nz xlo ylo zlo xhi yhi zhi 0 0 0 0 0
    V vertex_index surface_index label px py pz nx ny nz 0 0 0
    P name panorama_index region_index 0 px py pz 0 0 0 0 0
    I image_index panorama_index name camera_index yaw_index e00..e33 i00..i22 width height px py pz 0 0 0 0 0
    C category_index category_mapping_index category_mapping_name mpcat40_index mpcat40_name 0 0 0 0 0
    O object_index region_index category_index px py pz a0x a0y a0z a1x a1y a1z r0 r1 r2 0 0 0 0 0 0 0 0
    E segment_index object_index id area px py pz xlo ylo zlo xhi yhi zhi 0 0 0 0 0

The sections come in that order with the counts the ``H`` record announces
(``P`` is used twice: the portals follow the regions, the panoramas follow the
vertices). Cross references (``level_index``, ``region_index``…) are positions
in their section, ``-1`` meaning none. Names use ``#`` for spaces; ``-`` is an
empty label. Units are metres, z up. Every error is a ``ValueError`` naming the
file, the line and the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from pathlib import Path

import numpy as np

REGION_LABELS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway/foyer/lobby",
    "f": "familyroom", "g": "garage", "h": "hallway", "i": "library", "j": "laundryroom/mudroom",
    "k": "kitchen", "l": "living room", "m": "meetingroom/conferenceroom", "n": "lounge", "o": "office",
    "p": "porch/terrace/deck/driveway", "r": "rec/game", "s": "stairs", "t": "toilet",
    "u": "utilityroom/toolroom", "v": "tv", "w": "workout/gym/exercise", "x": "outdoor", "y": "balcony",
    "z": "other room", "B": "bar", "C": "classroom", "D": "dining booth", "S": "spa/sauna", "Z": "junk",
    "-": "no label",
}
"""Matterport region label codes (``data_organization.md``)."""

ROOM_BINS = {"a": "bathroom", "t": "bathroom", "b": "bedroom", "k": "kitchen", "l": "living_room",
             "n": "living_room", "r": "living_room", "v": "living_room", "o": "office", "m": "office"}
"""Region label code → the benchmark's five room types (paper, appendix
"Taxonomy": bathroom = bathroom/toilet, living room = living room, lounge, rec
room, TV room, office = office, meeting room); other codes are out of scope."""


@dataclasses.dataclass(frozen=True)
class Level:
    index: int
    num_regions: int
    label: str
    position: np.ndarray  # f64[3]
    bbox: np.ndarray  # f64[6] xlo ylo zlo xhi yhi zhi


@dataclasses.dataclass(frozen=True)
class Region:
    index: int
    level: int
    label: str  # one-letter code, see REGION_LABELS
    position: np.ndarray  # f64[3]; z is the floor height
    bbox: np.ndarray  # f64[6]
    height: float  # metres above the floor

    @property
    def room_type(self) -> str | None:
        """One of ``mdjax.tasks.ROOMS`` or None (:data:`ROOM_BINS`)."""
        return ROOM_BINS.get(self.label)


@dataclasses.dataclass(frozen=True)
class Portal:
    index: int
    region0: int
    region1: int
    label: str
    bbox: np.ndarray  # f64[6]; the doc's xlo..zhi (mpview reads it as the span p0, p1)


@dataclasses.dataclass(frozen=True)
class Surface:
    index: int
    region: int
    label: str
    position: np.ndarray  # f64[3]
    normal: np.ndarray  # f64[3]
    bbox: np.ndarray  # f64[6]


@dataclasses.dataclass(frozen=True)
class Vertex:
    index: int
    surface: int
    label: str
    position: np.ndarray  # f64[3]
    normal: np.ndarray  # f64[3]


@dataclasses.dataclass(frozen=True)
class Panorama:
    name: str
    index: int
    region: int
    position: np.ndarray  # f64[3]


@dataclasses.dataclass(frozen=True)
class Image:
    index: int
    panorama: int
    name: str
    camera_index: int
    yaw_index: int
    extrinsics: np.ndarray  # f64[4 4], e00..e33 row-major, as stored (world-to-camera; see camera_to_world)
    intrinsics: np.ndarray  # f64[3 3], i00..i22 row-major
    width: int
    height: int
    position: np.ndarray  # f64[3]

    @property
    def camera_to_world(self) -> np.ndarray:
        """f64[4 4] the inverse of the stored extrinsics, OpenGL camera axes (−z look, +y up).

        Matterport's ``mpview`` (``niessner/Matterport`` ``code/gaps/apps/mpview/mp.cpp``) hands the
        ``I`` record's 16 values to ``RGBDImage::SetExtrinsics`` and, in ``MPImage::DrawCamera`` (a
        disabled ``#if 0`` branch), takes ``extrinsics.Inverse()`` as camera-to-world with the view
        along its −z axis and up along +y; ``data_organization.md`` calls the ``.conf`` matrix
        camera-to-world, "the inverse of a typical extrinsics matrix". So the ``I`` record is read as
        world-to-camera (an assumption no released file has checked here).
        """
        return np.linalg.inv(self.extrinsics)


SEGMENT_ID_STRIDE = 1_000_000
"""``E`` record ids of a house encode ``region index * 1e6 + segment id within the region``
(habitat-sim ``src/esp/scene/Mp3dSemanticScene.cpp``, ``loadMp3dHouse``: "segmentId =
regionIndex * 1000000 + segmentId"). The house mesh's per-face ``material_id`` uses these ids
(``mpview`` ``MPHouse::ReadMeshFile`` matches ``FaceMaterial`` to the segment ``id``; habitat-sim
``Mp3dInstanceMeshData::saveSemMeshPLY``: "The materialId corresponds to the segmentId from the
.house file"); a region mesh may carry either the house id or the region-local one
(:func:`mdjax.matterport.dataset.face_objects` tells them apart)."""


@dataclasses.dataclass(frozen=True)
class Category:
    index: int
    mapping_index: int  # the category_mapping.tsv "index" (raw category id)
    mapping_name: str  # raw category name, '#' → ' '
    mpcat40_index: int
    mpcat40_name: str


@dataclasses.dataclass(frozen=True)
class Object:
    index: int
    region: int
    category: int  # index into House.categories, -1 none
    center: np.ndarray  # f64[3]
    axis0: np.ndarray  # f64[3]
    axis1: np.ndarray  # f64[3]
    radii: np.ndarray  # f64[3] half extents along axis0, axis1, axis0 × axis1

    def axes(self) -> np.ndarray:
        """f64[3 3] rows: unit axis0, unit axis1 (made orthogonal to axis0), their cross product."""
        return obb_axes(self.axis0, self.axis1)

    def corners(self) -> np.ndarray:
        """f64[8 3] corners of the oriented box."""
        return obb_corners(self.center, self.axes(), self.radii)

    def aabb(self) -> np.ndarray:
        """f64[6] the axis-aligned box of the oriented box."""
        return obb_aabb(self.center, self.axes(), self.radii)


@dataclasses.dataclass(frozen=True)
class Segment:
    index: int
    object: int
    id: int  # matches the per-face segment id (material_id) of the house .ply; see SEGMENT_ID_STRIDE
    area: float
    position: np.ndarray  # f64[3]
    bbox: np.ndarray  # f64[6]

    @property
    def region_of_id(self) -> int:
        """The region index the id encodes (``id // SEGMENT_ID_STRIDE``)."""
        return self.id // SEGMENT_ID_STRIDE

    @property
    def local_id(self) -> int:
        """The segment id within its region (``id % SEGMENT_ID_STRIDE``)."""
        return self.id % SEGMENT_ID_STRIDE


@dataclasses.dataclass(frozen=True)
class House:
    """A parsed ``.house`` file; lists are in file order (= index order)."""

    path: str
    name: str
    label: str
    bbox: np.ndarray  # f64[6]
    levels: tuple[Level, ...]
    regions: tuple[Region, ...]
    portals: tuple[Portal, ...]
    surfaces: tuple[Surface, ...]
    vertices: tuple[Vertex, ...]
    panoramas: tuple[Panorama, ...]
    images: tuple[Image, ...]
    categories: tuple[Category, ...]
    objects: tuple[Object, ...]
    segments: tuple[Segment, ...]

    def region_objects(self, region: int) -> list[Object]:
        return [o for o in self.objects if o.region == region]

    def region_portals(self, region: int) -> list[Portal]:
        return [p for p in self.portals if region in (p.region0, p.region1)]

    @functools.cached_property
    def _vertices_by_region(self) -> dict[int, list[np.ndarray]]:
        out: dict[int, list[np.ndarray]] = {}
        for v in self.vertices:
            if v.surface >= 0:
                out.setdefault(self.surfaces[v.surface].region, []).append(v.position)
        return out

    def floor_polygon(self, region: int) -> np.ndarray:
        """f64[P 3] vertices of the region's surfaces (counter-clockwise per surface), in file order."""
        return np.asarray(self._vertices_by_region.get(region, []), np.float64).reshape(-1, 3)

    @functools.cached_property
    def segment_objects(self) -> dict[int, int]:
        """``{E record id: object index}`` (-1 for a segment of no object)."""
        return {s.id: s.object for s in self.segments}

    def object_category(self, obj: Object) -> Category | None:
        return self.categories[obj.category] if 0 <= obj.category < len(self.categories) else None


def obb_axes(axis0, axis1) -> np.ndarray:
    """f64[3 3] an orthonormal right-handed frame from two (roughly orthogonal) axes."""
    a0 = np.asarray(axis0, np.float64)
    a1 = np.asarray(axis1, np.float64)
    n0 = np.linalg.norm(a0)
    if n0 == 0:
        raise ValueError("object axis0: expected a non-zero vector, got [0, 0, 0]")
    a0 = a0 / n0
    a1 = a1 - a0 * (a0 @ a1)
    n1 = np.linalg.norm(a1)
    if n1 < 1e-12:
        raise ValueError(f"object axis1: expected a vector not parallel to axis0, got {np.asarray(axis1).tolist()}")
    a1 = a1 / n1
    return np.stack([a0, a1, np.cross(a0, a1)])


def obb_corners(center, axes, radii) -> np.ndarray:
    """f64[8 3] corners ``c + Σ ±r_i a_i`` of an oriented box (axes as rows)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    return np.asarray(center, np.float64) + (signs * np.asarray(radii, np.float64)) @ np.asarray(axes, np.float64)


def obb_aabb(center, axes, radii) -> np.ndarray:
    """f64[6] AABB ``c ± Σ_i r_i |a_i|`` of an oriented box (axes as rows)."""
    half = np.abs(np.asarray(axes, np.float64)).T @ np.abs(np.asarray(radii, np.float64))
    c = np.asarray(center, np.float64)
    return np.concatenate([c - half, c + half])


# --- parsing -----------------------------------------------------------------

_FIELDS = {
    "H": ("name", "label", "#images", "#panoramas", "#vertices", "#surfaces", "#segments", "#objects",
          "#categories", "#regions", "#portals", "#levels", *["0"] * 5, "xlo", "ylo", "zlo", "xhi", "yhi", "zhi",
          *["0"] * 5),
    "L": ("level_index", "#regions", "label", "px", "py", "pz", "xlo", "ylo", "zlo", "xhi", "yhi", "zhi", *["0"] * 5),
    "R": ("region_index", "level_index", "0", "0", "label", "px", "py", "pz", "xlo", "ylo", "zlo", "xhi", "yhi",
          "zhi", "height", *["0"] * 4),
    "portal": ("portal_index", "region0_index", "region1_index", "label", "xlo", "ylo", "zlo", "xhi", "yhi", "zhi",
               *["0"] * 4),
    "S": ("surface_index", "region_index", "0", "label", "px", "py", "pz", "nx", "ny", "nz", "xlo", "ylo", "zlo",
          "xhi", "yhi", "zhi", *["0"] * 5),
    "V": ("vertex_index", "surface_index", "label", "px", "py", "pz", "nx", "ny", "nz", *["0"] * 3),
    "panorama": ("name", "panorama_index", "region_index", "0", "px", "py", "pz", *["0"] * 5),
    "I": ("image_index", "panorama_index", "name", "camera_index", "yaw_index",
          *[f"e{r}{c}" for r in range(4) for c in range(4)], *[f"i{r}{c}" for r in range(3) for c in range(3)],
          "width", "height", "px", "py", "pz", *["0"] * 5),
    "C": ("category_index", "category_mapping_index", "category_mapping_name", "mpcat40_index", "mpcat40_name",
          *["0"] * 5),
    "O": ("object_index", "region_index", "category_index", "px", "py", "pz", "a0x", "a0y", "a0z", "a1x", "a1y",
          "a1z", "r0", "r1", "r2", *["0"] * 8),
    "E": ("segment_index", "object_index", "id", "area", "px", "py", "pz", "xlo", "ylo", "zlo", "xhi", "yhi", "zhi",
          *["0"] * 5),
}
RECORD_FIELDS = dict(_FIELDS)
_POSITIONS = {k: {n: i + 1 for i, n in reversed(list(enumerate(v)))} for k, v in _FIELDS.items()}
"""Field names per record (``portal`` and ``panorama`` are the two ``P`` records)."""

_SECTIONS = (("L", "L", "#levels", "level"), ("R", "R", "#regions", "region"), ("portal", "P", "#portals", "portal"),
             ("S", "S", "#surfaces", "surface"), ("V", "V", "#vertices", "vertex"),
             ("panorama", "P", "#panoramas", "panorama"), ("I", "I", "#images", "image"),
             ("C", "C", "#categories", "category"), ("O", "O", "#objects", "object"),
             ("E", "E", "#segments", "segment"))


class _Record:
    """Typed access to one record's fields with errors naming file, line and field."""

    def __init__(self, path, lineno, kind, tokens):
        self.path, self.lineno, self.kind, self.tokens = path, lineno, kind, tokens
        names = _FIELDS[kind]
        tag = tokens[0]
        if len(tokens) - 1 != len(names):
            raise ValueError(f"{path}: line {lineno}: {tag} record ({kind}): expected {len(names)} fields "
                             f"({' '.join(names)}), got {len(tokens) - 1}")
        self.pos = _POSITIONS[kind]

    def _err(self, name, expected, got):
        return ValueError(f"{self.path}: line {self.lineno}: {self.tokens[0]} record ({self.kind}) field "
                          f"{name!r}: expected {expected}, got {got!r}")

    def str(self, name):
        s = self.tokens[self.pos[name]]
        return "" if s == "-" else s.replace("#", " ")

    def int(self, name):
        s = self.tokens[self.pos[name]]
        try:
            return int(s)
        except ValueError:
            raise self._err(name, "an integer", s) from None

    def float(self, name):
        s = self.tokens[self.pos[name]]
        try:
            v = float(s)
        except ValueError:
            raise self._err(name, "a number", s) from None
        if not np.isfinite(v):
            raise self._err(name, "a finite number", s)
        return v

    def vec(self, *names):
        try:
            vals = [float(self.tokens[self.pos[n]]) for n in names]
        except ValueError:
            vals = [self.float(n) for n in names]  # raises, naming the field
        if not all(map(math.isfinite, vals)):
            vals = [self.float(n) for n in names]  # raises, naming the field
        return np.array(vals, np.float64)

    def ref(self, name, count, what):
        v = self.int(name)
        if not -1 <= v < count:
            raise self._err(name, f"-1 or a {what} index in 0..{count - 1}", v)
        return v


_BOX = ("xlo", "ylo", "zlo", "xhi", "yhi", "zhi")
_POS = ("px", "py", "pz")
_NRM = ("nx", "ny", "nz")


def _parse_header(rec: _Record) -> dict:
    counts = {}
    for n in ("#images", "#panoramas", "#vertices", "#surfaces", "#segments", "#objects", "#categories",
              "#regions", "#portals", "#levels"):
        v = rec.int(n)
        if v < 0:
            raise rec._err(n, "a count >= 0", v)
        counts[n] = v
    return counts


def read_house(path: str | os.PathLike) -> House:
    """Parses a Matterport3D ``.house`` file (module docstring for the format).

    Raises:
      ValueError: naming the file, line and field for a missing file, a
        truncated file (fewer records than the header announces), an unknown
        or misplaced record type, a wrong field count, a non-numeric value,
        an out-of-range cross reference, or trailing records.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"house: expected an existing .house file, got {path}")
    with open(path, encoding="utf-8", errors="replace") as fh:
        lines = [(i, ln.split()) for i, ln in enumerate(fh, 1)]
    lines = [(i, t) for i, t in lines if t]
    if not lines:
        raise ValueError(f"{path}: line 1: expected an 'ASCII 1.1' or 'H' record, got an empty file")
    pos = 0
    if lines[0][1][0] == "ASCII":
        version = lines[0][1][1] if len(lines[0][1]) > 1 else ""
        if version != "1.1":
            raise ValueError(f"{path}: line {lines[0][0]}: ASCII version: expected '1.1', got {version!r}")
        pos = 1
    if pos >= len(lines) or lines[pos][1][0] != "H":
        got = "end of file" if pos >= len(lines) else f"a {lines[pos][1][0]!r} record"
        ln = lines[pos][0] if pos < len(lines) else lines[-1][0] + 1
        raise ValueError(f"{path}: line {ln}: expected the 'H' header record, got {got}")
    hrec = _Record(path, lines[pos][0], "H", lines[pos][1])
    counts = _parse_header(hrec)
    pos += 1
    out = {}
    for kind, tag, count_name, what in _SECTIONS:
        n = counts[count_name]
        recs = []
        for k in range(n):
            if pos >= len(lines):
                last = lines[-1][0]
                raise ValueError(f"{path}: line {last + 1}: truncated file: expected {n} {tag} records ({what}s, "
                                 f"from the H record's {count_name}), got {k}")
            lineno, toks = lines[pos]
            if toks[0] != tag:
                if toks[0] not in {"H", "L", "R", "P", "S", "V", "I", "C", "O", "E"}:
                    raise ValueError(f"{path}: line {lineno}: unknown record type {toks[0]!r} "
                                     f"(expected one of H L R P S V I C O E)")
                raise ValueError(f"{path}: line {lineno}: expected {what} record {k} of {n} ({tag}, from the H "
                                 f"record's {count_name}), got a {toks[0]!r} record")
            recs.append(_Record(path, lineno, kind, toks))
            pos += 1
        out[kind] = recs
    if pos < len(lines):
        lineno, toks = lines[pos]
        if toks[0] not in {"H", "L", "R", "P", "S", "V", "I", "C", "O", "E"}:
            raise ValueError(f"{path}: line {lineno}: unknown record type {toks[0]!r} "
                             f"(expected one of H L R P S V I C O E)")
        raise ValueError(f"{path}: line {lineno}: unexpected {toks[0]!r} record after the last section "
                         f"(the H record's counts do not match the file)")

    nl, nr, ns, npano, nc, no = (counts[k] for k in ("#levels", "#regions", "#surfaces", "#panoramas",
                                                      "#categories", "#objects"))
    levels = tuple(Level(r.int("level_index"), r.int("#regions"), r.str("label"), r.vec(*_POS), r.vec(*_BOX))
                   for r in out["L"])
    regions = tuple(Region(r.int("region_index"), r.ref("level_index", nl, "level"), r.str("label") or "-",
                           r.vec(*_POS), r.vec(*_BOX), r.float("height")) for r in out["R"])
    portals = tuple(Portal(r.int("portal_index"), r.ref("region0_index", nr, "region"),
                           r.ref("region1_index", nr, "region"), r.str("label"), r.vec(*_BOX)) for r in out["portal"])
    surfaces = tuple(Surface(r.int("surface_index"), r.ref("region_index", nr, "region"), r.str("label"),
                             r.vec(*_POS), r.vec(*_NRM), r.vec(*_BOX)) for r in out["S"])
    vertices = tuple(Vertex(r.int("vertex_index"), r.ref("surface_index", ns, "surface"), r.str("label"),
                            r.vec(*_POS), r.vec(*_NRM)) for r in out["V"])
    panoramas = tuple(Panorama(r.str("name"), r.int("panorama_index"), r.ref("region_index", nr, "region"),
                               r.vec(*_POS)) for r in out["panorama"])
    e_names = [f"e{a}{b}" for a in range(4) for b in range(4)]
    i_names = [f"i{a}{b}" for a in range(3) for b in range(3)]
    images = tuple(Image(r.int("image_index"), r.ref("panorama_index", npano, "panorama"), r.str("name"),
                         r.int("camera_index"), r.int("yaw_index"), r.vec(*e_names).reshape(4, 4),
                         r.vec(*i_names).reshape(3, 3), r.int("width"), r.int("height"), r.vec(*_POS))
                   for r in out["I"])
    categories = tuple(Category(r.int("category_index"), r.int("category_mapping_index"),
                                r.str("category_mapping_name"), r.int("mpcat40_index"), r.str("mpcat40_name"))
                       for r in out["C"])
    objects = []
    for r in out["O"]:
        radii = r.vec("r0", "r1", "r2")
        if (radii < 0).any():
            bad = ("r0", "r1", "r2")[int(np.argmax(radii < 0))]
            raise r._err(bad, "a radius >= 0", r.tokens[r.pos[bad]])
        objects.append(Object(r.int("object_index"), r.ref("region_index", nr, "region"),
                              r.ref("category_index", nc, "category"), r.vec(*_POS), r.vec("a0x", "a0y", "a0z"),
                              r.vec("a1x", "a1y", "a1z"), radii))
    segments = tuple(Segment(r.int("segment_index"), r.ref("object_index", no, "object"), r.int("id"),
                             r.float("area"), r.vec(*_POS), r.vec(*_BOX)) for r in out["E"])
    return House(path=str(path), name=hrec.str("name"), label=hrec.str("label"), bbox=hrec.vec(*_BOX),
                 levels=levels, regions=regions, portals=portals, surfaces=surfaces, vertices=vertices,
                 panoramas=panoramas, images=images, categories=categories, objects=tuple(objects),
                 segments=segments)
