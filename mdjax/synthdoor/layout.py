"""Room shells and furniture layouts as axis-aligned boxes (no meshes, no I/O).

Frame (every SynthDoor quantity): metres, z up, floor at z = 0; the target
room's interior is ``[0, W] × [0, D] × [0, H]``; the doorway is in the wall at
y = 0 (the wall occupies ``y ∈ [−t, 0]``), the camera stands outside at y < −t
looking +y. A part is a box ``f[6] (xmin, ymin, zmin, xmax, ymax, zmax)``.

Where the numbers come from (``P`` = ../shared/data/procthor_house
``procthor_train_1_compact.json``, ProcTHOR-10k house 1 with its asset
bounding boxes; ``R`` = ../shared/data/rent3dpp_plan2scene
``sample_scene_stripped.json``, a real Rent3D++ apartment; ``N`` = Neufert,
*Architects' Data*, 4th ed., typical furniture and room sizes; ``B`` =
ANSI/BIFMA X5.1 office seating, seat height 0.41–0.52 m):

* wall thickness 0.10 m (R: every wall ``depth`` 0.1); wall height
  2.5–2.8 m (P: 2.61 m; R: 2.8 m);
* doorway 0.8–1.0 m wide (issue 4; P single doorways 1.04 m, R 0.60–0.73 m),
  2.05–2.20 m high (P holes 2.07–2.13 m, R 2.10–2.21 m);
* room floor areas (:data:`ROOM_AREA`, ``synthdoor-3``): the floor polygons
  of P (bathrooms 9.2 / 12.3 / 12.3 m², bedrooms 27.7 m² ×3, kitchen
  33.8 m², living rooms 18.4 / 24.6 / 40.0 m²) and R (bathroom 3.0 m²,
  kitchen/reception 13.8 m²), each type's range spanning its P and R rooms
  (office: no P/R room, N's 8–16 m² widened to 20 m²); MatterDoor's search
  volumes are whole Matterport regions, so the ranges are not narrowed
  towards what one doorway view covers (``synthdoor-2`` used 4–30 m² boxes);
* aspect ratio of the room's bounding rectangle 1.0–2.5 (:data:`ASPECT`; P
  1.0–2.0 and one 3.0 bathroom of 1.75 m width, R 1.37 and 2.66), the longer
  side along x or y with equal probability, no side below :data:`MIN_SIDE`;
* non-rectangular rooms (:data:`L_SHAPE`): 5 of the 13 P and R rooms are not
  rectangles (polygon area / bounding-rectangle area 0.60, 0.75, 0.85, 0.87,
  0.92), so with probability 5/13 a room is an L: a solid full-height block
  (a closet, a stair core: label other) fills one corner of the wall
  opposite the door, leaving a floor fill ratio drawn from 0.60–0.92; the
  convex search volume is still the bounding rectangle (as a Matterport
  region's convex floor hull includes such notches);
* furniture sizes (:data:`SIZES`): see the comment on each entry.

Placement: classes that stand against a wall (bed headboard, cabinet,
refrigerator, shelf, sink, tv, toilet, sofa) touch one of the three walls
without the doorway or the door wall beside the opening (P: beds, fridges,
dressers, sinks, TV stands all sit at a wall); tables, chairs, plants and
most clutter stand free (chairs preferably around a table, as in P's dining
groups). Footprints never overlap (clearance :data:`CLEARANCE`; instances
of the same class :data:`SAME_CLASS_CLEARANCE`, so that each GT instance is
its own connected component under the 0.10 m instance voxel), nothing
stands in the door's swing zone, a microwave stands on a cabinet (or on an
"other" counter when the room has no cabinet), a tv on an "other" stand or on
the wall (P: televisions on TV stands or at 1.35–1.58 m on a wall).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mdjax.vocab import DEFAULT_VOCAB

WALL_THICKNESS = 0.10          # R: wall depth 0.1 m
WALL_HEIGHT = (2.5, 2.8)       # P: 2.61 m, R: 2.8 m
DOOR_WIDTH = (0.8, 1.0)        # issue 4
DOOR_HEIGHT = (2.05, 2.20)     # P: 2.07–2.13 m, R: 2.10–2.21 m
DOOR_MARGIN = (0.25, 0.9)      # door jamb to the side wall on the non-hidden side (R: 0.18 m; P: 0.24–0.36 m)
CLEARANCE = 0.05               # minimal gap between footprints (m)
SAME_CLASS_CLEARANCE = 0.25    # same-class instances: > 2 instance voxels (SPEC §4, 0.10 m) so each is its own component
DOOR_ZONE_DEPTH = 1.0          # keep-out in front of the doorway (door leaf swing, N: ≥ door width)

#: Floor area range (m²) per room type (module docstring; ``synthdoor-3``).
ROOM_AREA = {
    "bathroom": (3.0, 12.5),     # R 3.0; P 9.2, 12.3, 12.3
    "bedroom": (10.0, 28.0),     # N 10–20; P 27.7 ×3
    "kitchen": (13.0, 34.0),     # R 13.8; P 33.8
    "living_room": (18.0, 40.0),  # P 18.4, 24.6, 40.0
    "office": (8.0, 20.0),       # N 8–16 (no P/R office)
}
ASPECT = (1.0, 2.5)              # bounding-rectangle long/short side (P 1.0–2.0, 3.0; R 1.37, 2.66)
MIN_SIDE = 2.0                   # m: a doorway (≤ 1.0 m) plus its margins fits on the door wall
L_SHAPE = {"probability": 5 / 13, "fill": (0.60, 0.92), "max_side_fraction": 0.65}  # P, R (module docstring)


def _size_ranges(area, aspect=ASPECT, min_side=MIN_SIDE, fill_min=L_SHAPE["fill"][0]):
    hi = float(np.sqrt(area[1] / fill_min * aspect[1]))
    return ((min_side, hi), (min_side, hi))


#: (width range, depth range) of the room's bounding rectangle (m): the extremes
#: :func:`sample_room_dims` can reach (samplers that draw room extents use that function).
ROOM_SIZES = {room: _size_ranges(a) for room, a in ROOM_AREA.items()}

#: Class sizes: (width along the wall, depth from the wall, height) ranges, metres.
SIZES = {
    "bed": ((0.9, 1.8), (1.9, 2.1), (0.45, 0.60)),          # P Bed_13 1.33×2.07, Bed_9 2.07×2.41; N 0.9/1.4/1.8 × 2.0
    "cabinet": ((0.6, 1.6), (0.40, 0.60), (0.70, 1.20)),    # P dressers 0.75–1.67 × 0.27–0.70 × 0.67–1.15
    "chair": ((0.42, 0.60), (0.45, 0.60), (0.80, 1.05)),    # P chairs 0.39–0.63 × 0.46–0.87 × 0.80–1.07; B seat 0.41–0.52
    "microwave": ((0.45, 0.55), (0.35, 0.42), (0.26, 0.32)),  # N / manufacturer 0.45–0.55 × 0.35–0.42 × 0.26–0.32
    "plant": ((0.30, 0.55), (0.30, 0.55), (0.60, 1.40)),    # P houseplants 0.23–0.31 wide, 0.72–0.85 high
    "refrigerator": ((0.60, 0.90), (0.65, 0.75), (1.60, 1.90)),  # P Fridge_5 0.85×0.71×1.69
    "shelf": ((0.60, 1.20), (0.28, 0.40), (1.00, 2.00)),    # N bookcases 0.3–0.4 deep, up to 2.0 high
    "sink": ((0.50, 0.90), (0.45, 0.60), (0.80, 0.92)),     # P Sink_26 0.83×0.64×0.99, Sink_20 0.72×0.56×0.98
    "table": ((0.80, 1.80), (0.60, 1.00), (0.70, 0.78)),    # P dining tables 1.20×0.77×0.74, 1.77×1.00×0.78
    "tv": ((0.80, 1.30), (0.06, 0.12), (0.50, 0.80)),       # P televisions 1.08–1.31 × 0.07–0.37 × 0.65–0.80
}

#: Clutter of class "other" per room: (name, size ranges, against a wall).
CLUTTER = {
    "bathroom": (("toilet", ((0.40, 0.55), (0.65, 0.86), (0.75, 0.95)), True),    # P Toilet_2 0.54×0.86×0.95
                 ("bin", ((0.25, 0.40), (0.25, 0.40), (0.30, 0.60)), False)),    # P bins 0.37–0.54 × 0.58–0.66
    "bedroom": (("nightstand", ((0.40, 0.55), (0.35, 0.45), (0.45, 0.60)), True),
                ("lamp", ((0.30, 0.55), (0.30, 0.55), (1.50, 1.90)), False)),     # P floor lamps 0.52–0.57 × 1.86–1.94
    "kitchen": (("bin", ((0.30, 0.45), (0.30, 0.45), (0.55, 0.70)), False),
                ("stool", ((0.35, 0.45), (0.35, 0.45), (0.60, 0.75)), False)),
    "living_room": (("sofa", ((1.60, 2.20), (0.70, 0.95), (0.80, 0.95)), True),   # P Sofa_221_1 1.68×0.68×0.90
                    ("lamp", ((0.30, 0.55), (0.30, 0.55), (1.50, 1.90)), False)),
    "office": (("bin", ((0.25, 0.40), (0.25, 0.40), (0.30, 0.60)), False),
               ("lamp", ((0.30, 0.55), (0.30, 0.55), (1.50, 1.90)), False)),
}

#: Classes placed against a wall (module docstring).
WALL_CLASSES = frozenset({"bed", "cabinet", "refrigerator", "shelf", "sink", "tv"})
#: Placement order: large wall-standing objects first.
ORDER = ("bed", "refrigerator", "sink", "cabinet", "shelf", "tv", "table", "microwave", "chair", "plant")

WALLS = ("south", "north", "west", "east")  # south: the door wall (y = 0)


@dataclasses.dataclass(frozen=True)
class Shell:
    """The target room's shell.

    Attributes:
      width: W, interior extent along x (m).
      depth: D, interior extent along y (m).
      height: H, wall height (m).
      thickness: t, wall thickness (m).
      door: f[3] ``(x0, x1, height)`` of the doorway opening in the wall y = 0.
    """

    width: float
    depth: float
    height: float
    thickness: float
    door: tuple
    notch: tuple | None = None  # (x0, y0, x1, y1) of the solid corner block of an L-shaped room

    @property
    def floor_area(self) -> float:
        """m² of free floor (the bounding rectangle less the notch)."""
        a = self.width * self.depth
        if self.notch is not None:
            x0, y0, x1, y1 = self.notch
            a -= (x1 - x0) * (y1 - y0)
        return float(a)


@dataclasses.dataclass(frozen=True)
class Instance:
    """One object instance.

    Attributes:
      name: class name (a vocabulary class, or the clutter name for label 0).
      label: vocabulary label.
      parts: f64[K 6] world boxes of the parts (m).
      wall: the wall it stands against, or None.
    """

    name: str
    label: int
    parts: np.ndarray
    wall: str | None = None

    @property
    def box(self) -> np.ndarray:
        """f64[6] the AABB of all parts."""
        return np.concatenate((self.parts[:, :3].min(0), self.parts[:, 3:].max(0)))


def sample_shell(room: str, side: str, rng: np.random.Generator) -> Shell:
    """Draws a room shell; the doorway sits near the wall opposite ``side``.

    Args:
      room: one of :data:`ROOM_SIZES`.
      side: ``"left"`` or ``"right"``: the completion side, where most of the
        room lies beyond the doorway (hidden from the camera).
      rng: numpy Generator.
    """
    if room not in ROOM_AREA:
        raise ValueError(f"room: expected one of {tuple(ROOM_AREA)}, got {room!r}")
    if side not in ("left", "right"):
        raise ValueError(f"side: expected 'left' or 'right', got {side!r}")
    _, w, d, fill = sample_room_dims(room, rng)
    h = rng.uniform(*WALL_HEIGHT)
    dw = rng.uniform(*DOOR_WIDTH)
    dh = rng.uniform(*DOOR_HEIGHT)
    margin = rng.uniform(*DOOR_MARGIN)
    x0 = margin if side == "right" else w - margin - dw
    notch = None
    if fill < 1.0:  # an L: a corner block on the far wall (y = D), off the door's keep-out zone
        cut = (1.0 - fill) * w * d
        fmax = L_SHAPE["max_side_fraction"]
        lo, hi = cut / (fmax * d), fmax * w  # block width along x, so that its depth cut / width <= fmax · D
        nw = float(rng.uniform(lo, hi)) if hi > lo else None
        west = bool(rng.integers(2))
        if nw is not None and d - cut / nw >= DOOR_ZONE_DEPTH + 0.3:
            nx0, nx1 = (0.0, nw) if west else (w - nw, w)
            notch = (float(nx0), float(d - cut / nw), float(nx1), float(d))
    return Shell(float(w), float(d), float(h), WALL_THICKNESS, (float(x0), float(x0 + dw), float(dh)), notch)


def sample_room_dims(room: str, rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Draws a room's floor area, bounding-rectangle width (x) and depth (y), and fill ratio.

    Area ~ U(:data:`ROOM_AREA`), aspect ~ U(:data:`ASPECT`), the long side along
    x or y with probability 1/2; with probability ``L_SHAPE["probability"]`` the
    room is an L with floor fill ratio ~ U(``L_SHAPE["fill"]``) (else 1), and the
    bounding rectangle has area ``area / fill``; sides are at least :data:`MIN_SIDE`.

    Returns:
      ``(area m², width m, depth m, fill)``.
    """
    if room not in ROOM_AREA:
        raise ValueError(f"room: expected one of {tuple(ROOM_AREA)}, got {room!r}")
    area = float(rng.uniform(*ROOM_AREA[room]))
    aspect = float(rng.uniform(*ASPECT))
    long_x = bool(rng.integers(2))
    fill = float(rng.uniform(*L_SHAPE["fill"])) if rng.uniform() < L_SHAPE["probability"] else 1.0
    rect = area / fill
    long_side, short_side = np.sqrt(rect * aspect), np.sqrt(rect / aspect)
    if short_side < MIN_SIDE:
        short_side = MIN_SIDE
        long_side = max(rect / MIN_SIDE, MIN_SIDE)
    w, d = (long_side, short_side) if long_x else (short_side, long_side)
    return area, float(w), float(d), fill


def shell_boxes(shell: Shell, *, corridor: bool = True) -> list[tuple[np.ndarray, int, str]]:
    """Boxes of the shell: ``(box f64[6], label, role)``; role ``room`` or ``outside``.

    The floor slab (label floor) is z ∈ [−0.05, 0], the ceiling slab
    z ∈ [H, H + 0.05]; the door wall extends 4 m past the room on both sides
    and a corridor floor and ceiling lie outside (``corridor``) so that the
    camera's whole view hits something.
    """
    w, d, h, t = shell.width, shell.depth, shell.height, shell.thickness
    x0, x1, dh = shell.door
    fl, other = DEFAULT_VOCAB.floor, DEFAULT_VOCAB.other
    ext = 4.0 if corridor else t
    boxes = [
        (np.array([-t, -t, -0.05, w + t, d + t, 0.0]), fl, "room"),
        (np.array([-t, -t, h, w + t, d + t, h + 0.05]), other, "room"),
        (np.array([-t, -t, 0.0, 0.0, d + t, h]), other, "room"),          # west
        (np.array([w, -t, 0.0, w + t, d + t, h]), other, "room"),         # east
        (np.array([-t, d, 0.0, w + t, d + t, h]), other, "room"),         # north
        (np.array([-ext, -t, 0.0, x0, 0.0, h]), other, "room"),           # south, left of the door
        (np.array([x1, -t, 0.0, w + ext, 0.0, h]), other, "room"),        # south, right of the door
        (np.array([x0, -t, dh, x1, 0.0, h]), other, "room"),              # lintel
    ]
    if shell.notch is not None:  # the solid corner block of an L-shaped room
        nx0, ny0, nx1, ny1 = shell.notch
        boxes.append((np.array([nx0, ny0, 0.0, nx1, ny1, h]), other, "room"))
    if corridor:
        boxes += [(np.array([-ext, -t - 6.0, -0.05, w + ext, -t, 0.0]), fl, "outside"),
                  (np.array([-ext, -t - 6.0, h, w + ext, -t, h + 0.05]), other, "outside")]
    return boxes


# -- object templates (local frame: x along the wall, y away from it, z up) -----
def _u(rng, lo_hi):
    return float(rng.uniform(*lo_hi))


def template(name: str, rng: np.random.Generator, *, size=None) -> np.ndarray:
    """Parts of one object in its local frame.

    Local frame: x ∈ [−w/2, w/2] along the wall, y ∈ [0, d] away from the
    wall (back at y = 0), z ∈ [0, h]. Multi-box shapes: bed (base +
    headboard), chair (seat, back, 4 legs), table (top, 4 legs), shelf (2
    sides, back, boards), sink (vanity + basin rim), plant (pot + foliage);
    other classes one box.

    Returns:
      f64[K 6] part boxes.
    """
    if size is None:
        rng_sizes = SIZES[name]
        w, d, h = (_u(rng, r) for r in rng_sizes)
    else:
        w, d, h = size
    hw = w / 2
    B = lambda x0, y0, z0, x1, y1, z1: [x0, y0, z0, x1, y1, z1]  # noqa: E731
    if name == "bed":
        head = min(h + 0.45, 1.15)
        parts = [B(-hw, 0.06, 0.0, hw, d, h), B(-hw, 0.0, 0.0, hw, 0.06, head)]
    elif name == "chair":
        seat = min(0.47, h - 0.3)   # B: seat height 0.41–0.52 m
        leg = 0.04
        parts = [B(-hw, 0.0, seat - 0.05, hw, d, seat), B(-hw, 0.0, seat, hw, 0.05, h)]
        for lx in (-hw, hw - leg):
            for ly in (0.0, d - leg):
                parts.append(B(lx, ly, 0.0, lx + leg, ly + leg, seat - 0.05))
    elif name == "table":
        top, leg = 0.04, 0.06
        parts = [B(-hw, 0.0, h - top, hw, d, h)]
        for lx in (-hw + 0.03, hw - 0.03 - leg):
            for ly in (0.03, d - 0.03 - leg):
                parts.append(B(lx, ly, 0.0, lx + leg, ly + leg, h - top))
    elif name == "shelf":
        s = 0.03
        parts = [B(-hw, 0.0, 0.0, -hw + s, d, h), B(hw - s, 0.0, 0.0, hw, d, h), B(-hw + s, 0.0, 0.0, hw - s, 0.02, h)]
        n = max(2, int(h / 0.38))
        for k in range(n + 1):
            z = k * (h - s) / n
            parts.append(B(-hw + s, 0.02, z, hw - s, d, z + s))
    elif name == "sink":
        parts = [B(-hw, 0.0, 0.0, hw, d, h - 0.05), B(-hw, 0.0, h - 0.05, hw, d, h)]
    elif name == "plant":
        pot_w, pot_h = 0.55 * w, min(0.35, 0.3 * h)
        parts = [B(-pot_w / 2, (d - pot_w) / 2, 0.0, pot_w / 2, (d + pot_w) / 2, pot_h), B(-hw, 0.0, pot_h, hw, d, h)]
    else:
        parts = [B(-hw, 0.0, 0.0, hw, d, h)]
    return np.array(parts, np.float64)


def to_world(parts: np.ndarray, wall: str | None, along: float, shell_w: float, shell_d: float, *,
             rot: int = 0, anchor=(0.0, 0.0), gap: float = 0.02, z0: float = 0.0) -> np.ndarray:
    """Maps local parts to world boxes: against ``wall`` at coordinate ``along``, or
    free-standing at ``anchor`` rotated by ``rot`` quarter turns (``wall=None``).

    Returns:
      f64[K 6] world boxes.
    """
    lx0, ly0, lx1, ly1 = parts[:, 0], parts[:, 1], parts[:, 3], parts[:, 4]
    if wall is not None:
        rot = {"south": 0, "north": 2, "west": 3, "east": 1}[wall]
        anchor = {"south": (along, gap), "north": (along, shell_d - gap), "west": (gap, along),
                  "east": (shell_w - gap, along)}[wall]
    # rotations by quarter turns: local (x, y) -> world
    if rot % 4 == 0:
        xs, ys = (lx0, lx1), (ly0, ly1)
    elif rot % 4 == 2:
        xs, ys = (-lx1, -lx0), (-ly1, -ly0)
    elif rot % 4 == 3:  # local +y -> world +x, local +x -> world -y
        xs, ys = (ly0, ly1), (-lx1, -lx0)
    else:               # local +y -> world -x, local +x -> world +y
        xs, ys = (-ly1, -ly0), (lx0, lx1)
    out = np.empty_like(parts)
    out[:, 0], out[:, 3] = xs[0] + anchor[0], xs[1] + anchor[0]
    out[:, 1], out[:, 4] = ys[0] + anchor[1], ys[1] + anchor[1]
    out[:, 2], out[:, 5] = parts[:, 2] + z0, parts[:, 5] + z0
    return out


def footprint(parts: np.ndarray) -> np.ndarray:
    """f64[4] ``(xmin, ymin, xmax, ymax)`` of all parts."""
    return np.concatenate((parts[:, :2].min(0), parts[:, 3:5].max(0)))  # (np.r_ was 1/6 of a world's sampling)


def _free(fps: np.ndarray, taken: np.ndarray, clearance) -> np.ndarray:
    """bool[C]: candidate footprints ``[C 4]`` clear of every ``taken [P 4]`` by
    ``clearance`` (m; a scalar or one per taken footprint)."""
    if len(taken) == 0:
        return np.ones(len(fps), bool)
    a, b = fps[:, None, :], taken[None, :, :]
    clearance = np.broadcast_to(np.asarray(clearance, np.float64), (len(taken),))[None, :]
    sep = ((a[..., 0] >= b[..., 2] + clearance) | (b[..., 0] >= a[..., 2] + clearance)
           | (a[..., 1] >= b[..., 3] + clearance) | (b[..., 1] >= a[..., 3] + clearance))
    return sep.all(1)


def _inside(fps: np.ndarray, region) -> np.ndarray:
    """bool[C]: footprints inside a convex CCW polygon ``region [P 2]`` (all 4 corners)."""
    if region is None:
        return np.ones(len(fps), bool)
    poly = np.asarray(region, np.float64)
    corners = np.stack([fps[:, [0, 1]], fps[:, [2, 1]], fps[:, [2, 3]], fps[:, [0, 3]]], 1)  # [C 4 2]
    e0, e1 = poly, np.roll(poly, -1, 0)
    ed = e1 - e0
    rel = corners[:, :, None, :] - e0[None, None]
    cross = ed[None, None, :, 0] * rel[..., 1] - ed[None, None, :, 1] * rel[..., 0]
    return (cross >= -1e-9).all((1, 2))


class Placer:
    """Rejection placement of footprints in a room (vectorised over candidates).

    Args:
      shell: the room shell.
      rng: numpy Generator.
      candidates: candidates drawn per attempt.
    """

    def __init__(self, shell: Shell, rng: np.random.Generator, *, candidates: int = 64, attempts: int = 4):
        self.shell, self.rng, self.candidates, self.attempts = shell, rng, candidates, attempts
        x0, x1, _ = shell.door
        self.taken = [np.array([x0 - 0.15, -1.0, x1 + 0.15, DOOR_ZONE_DEPTH])]  # door swing zone
        self.taken_labels = [-2]
        if shell.notch is not None:  # the L's corner block
            self.taken.append(np.array(shell.notch, np.float64))
            self.taken_labels.append(-2)
        self.instances: list[Instance] = []

    def _walls(self):
        return ("north", "west", "east", "south")

    def place(self, name: str, label: int, parts_local: np.ndarray, *, wall_class: bool, region=None,
              near=None) -> Instance | None:
        """Places one object; returns the instance or None when no free spot was found.

        Args:
          region: optional convex CCW polygon ``[P 2]`` the footprint must lie in.
          near: optional footprint ``f[4]``: free-standing candidates are drawn in
            a 0.6 m ring around it (chairs around a table).
        """
        w, d = self.shell.width, self.shell.depth
        taken = np.array(self.taken)
        same = (np.array(self.taken_labels) == label) & (label != DEFAULT_VOCAB.other)
        clear = np.where(same, SAME_CLASS_CLEARANCE, CLEARANCE)
        rng = self.rng
        base = [to_world(parts_local, None, 0.0, w, d, rot=r) for r in range(4)]
        bfp = np.array([footprint(b) for b in base])                      # [4 4] at anchor (0, 0)
        g = 0.02
        names = self._walls()
        # per wall of ``names``: its rotation, whether it runs along x, and its fixed coordinate
        # (index lookups; a per-candidate dict lookup over the wall names was a third of the call)
        wall_rot = np.array([{"south": 0, "north": 2, "west": 3, "east": 1}[n] for n in names])
        wall_horiz = np.array([n in ("south", "north") for n in names])
        wall_fixed = np.array([{"south": g, "north": d - g, "west": g}.get(n, w - g) for n in names])
        walls = None
        for _ in range(self.attempts):
            c = self.candidates
            if wall_class:
                widx = rng.choice(4, size=c, p=(0.3, 0.3, 0.3, 0.1))
                walls = widx
                rot = wall_rot[widx]
                fp = bfp[rot]
                horiz = wall_horiz[widx]
                a0 = np.where(horiz, fp[:, 0], fp[:, 1])
                a1 = np.where(horiz, fp[:, 2], fp[:, 3])
                length = np.where(horiz, w, d)
                lo, hi = g - a0, length - g - a1
                ok = hi > lo
                along = lo + rng.uniform(size=c) * np.maximum(hi - lo, 0)
                fixed = wall_fixed[widx]
                ax = np.where(horiz, along, fixed)
                ay = np.where(horiz, fixed, along)
            else:
                rot = rng.integers(0, 4, size=c)
                walls = None
                fp = bfp[rot]
                sx, sy = fp[:, 2] - fp[:, 0], fp[:, 3] - fp[:, 1]
                if near is not None:
                    lo = np.maximum(np.full((c, 2), g), near[None, :2] - 0.6 - np.column_stack((sx, sy)))
                    hi = np.minimum(np.column_stack((w - g - sx, d - g - sy)), near[None, 2:] + 0.6)
                else:
                    lo, hi = np.full((c, 2), g), np.column_stack((w - g - sx, d - g - sy))
                ok = (hi > lo).all(1)
                pos = lo + rng.uniform(size=(c, 2)) * np.maximum(hi - lo, 0)
                ax, ay = pos[:, 0] - fp[:, 0], pos[:, 1] - fp[:, 1]
            fps = fp + np.column_stack((ax, ay, ax, ay))
            inroom = (fps[:, 0] >= -1e-9) & (fps[:, 1] >= -1e-9) & (fps[:, 2] <= w + 1e-9) & (fps[:, 3] <= d + 1e-9)
            good = ok & inroom & _free(fps, taken, clear) & _inside(fps, region)
            if good.any():
                k = int(np.argmax(good))
                parts = base[rot[k]] + np.array([ax[k], ay[k], 0.0, ax[k], ay[k], 0.0])
                inst = Instance(name, label, parts, None if walls is None else names[int(walls[k])])
                self.taken.append(footprint(parts))
                self.taken_labels.append(label)
                self.instances.append(inst)
                return inst
        return None

    def stack(self, name: str, label: int, parts_local: np.ndarray, support: Instance) -> Instance | None:
        """Places an object on top of ``support`` (same wall orientation, back at the wall)."""
        top = support.box
        fp = footprint(support.parts)
        base = to_world(parts_local, support.wall, 0.0, self.shell.width, self.shell.depth, z0=top[5])
        bfp = footprint(base)
        sx, sy = bfp[2] - bfp[0], bfp[3] - bfp[1]
        if sx > fp[2] - fp[0] or sy > fp[3] - fp[1]:
            return None
        lo, hi = fp[:2], fp[2:] - [sx, sy]
        pos = self.rng.uniform(lo, hi)
        # keep the back against the wall the support stands at
        if support.wall == "south":
            pos[1] = lo[1]
        elif support.wall == "north":
            pos[1] = hi[1]
        elif support.wall == "west":
            pos[0] = lo[0]
        elif support.wall == "east":
            pos[0] = hi[0]
        shift = pos - bfp[:2]
        inst = Instance(name, label, base + np.concatenate((shift, [0.0], shift, [0.0])), support.wall)
        self.instances.append(inst)
        return inst


def sample_layout(shell: Shell, room: str, rng: np.random.Generator, *, prior: np.ndarray, force=None,
                  force_region=None, region=None, clutter: tuple = (1, 3), wall_prob: float = 1.0) -> list[Instance]:
    """Draws a furniture layout for a room of type ``room`` from the room–object prior.

    Each class is present with probability ``α_r π(o | r)``
    (:func:`.prior.presence_probabilities`: the room–object prior scaled to
    MatterDoor's GT-present queries per context); chairs
    come in 1–4 (2–4 around a present table), other classes once; then 1–3
    (``clutter``) items of class "other".

    Args:
      shell: the room shell.
      room: the room type (a column of ``prior``).
      rng: numpy Generator.
      prior: f[10 5] π(o | r).
      force: optional class name that is always present (target-conditioned sampling).
      force_region: optional convex CCW polygon ``[P 2]`` the forced object's footprint must lie in.
      region: optional convex polygon all *other* objects must lie in.
      clutter: inclusive range of the number of clutter items.
      wall_prob: probability that a wall-standing class (:data:`WALL_CLASSES`, wall tvs,
        stands, counters, wall clutter) is placed against a wall; otherwise it stands free
        at a random rotation (1: the generator; a misspecified layout model lowers it).

    Returns:
      the placed instances (a class whose placement failed is absent).
    """
    from mdjax.vocab import DEFAULT_CLASSES

    from mdjax.synthdoor.prior import presence_probabilities

    present = rng.uniform(size=len(DEFAULT_CLASSES)) < presence_probabilities(prior, room)
    if force is not None:
        present[DEFAULT_CLASSES.index(force)] = True
    if not 0.0 <= wall_prob <= 1.0:
        raise ValueError(f"wall_prob: expected a probability in [0, 1], got {wall_prob!r}")
    placer = Placer(shell, rng)
    vocab = DEFAULT_VOCAB

    def at_wall(flag: bool) -> bool:  # no draw at wall_prob = 1, so the generator's stream is unchanged
        return flag and (wall_prob >= 1.0 or rng.uniform() < wall_prob)
    by_name: dict[str, Instance] = {}
    for name in ORDER:
        if not present[DEFAULT_CLASSES.index(name)]:
            continue
        label = vocab.label_of(name)
        reg = force_region if name == force else region
        if name == "microwave":
            sup = by_name.get("cabinet")
            parts = template(name, rng)
            inst = placer.stack(name, label, parts, sup) if sup is not None and reg is None else None
            if inst is None:  # an "other" counter carries it
                counter = placer.place("counter", vocab.other, template("counter", rng, size=(0.6, 0.6, 0.9)),
                                       wall_class=at_wall(True), region=reg)
                inst = placer.stack(name, label, parts, counter) if counter is not None else None
        elif name == "tv":
            if rng.uniform() < 0.5:  # on a stand (P: TV_Stand 0.45–0.79 m high)
                stand = placer.place("tv_stand", vocab.other,
                                     template("tv_stand", rng, size=(_u(rng, (1.0, 1.5)), _u(rng, (0.35, 0.5)),
                                                                     _u(rng, (0.45, 0.75)))),
                                     wall_class=at_wall(True), region=reg)
                inst = placer.stack(name, label, template(name, rng), stand) if stand is not None else None
            else:  # on the wall, bottom at 0.95–1.25 m (P: wall TVs centred at 1.35–1.58 m)
                parts = template(name, rng)
                parts[:, [2, 5]] += _u(rng, (0.95, 1.25))
                inst = placer.place(name, label, parts, wall_class=at_wall(True), region=reg)
        elif name == "chair":
            table = by_name.get("table")
            n = int(rng.integers(2, 5)) if table is not None else int(rng.integers(1, 3))
            inst = None
            for k in range(n):
                near = footprint(table.parts) if table is not None else None
                got = placer.place(name, label, template(name, rng), wall_class=False, region=reg, near=near)
                if got is None and near is not None:
                    got = placer.place(name, label, template(name, rng), wall_class=False, region=reg)
                inst = inst or got
                if force == name:
                    reg = region  # only the first forced chair must be in the forced region
        else:
            inst = placer.place(name, label, template(name, rng), wall_class=at_wall(name in WALL_CLASSES),
                                region=reg)
        if inst is not None:
            by_name[name] = inst
    kinds = CLUTTER[room]
    for _ in range(int(rng.integers(clutter[0], clutter[1] + 1))):
        cname, sizes, wall_flag = kinds[int(rng.integers(len(kinds)))]
        size = tuple(_u(rng, r) for r in sizes)
        placer.place(cname, vocab.other, template(cname, rng, size=size), wall_class=at_wall(wall_flag),
                     region=region)
    return placer.instances
