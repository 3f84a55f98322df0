"""Furniture density: SynthDoor's generator against the real ProcTHOR house (issue 10 §1).

Two numbers per room, computed the same way for both sources:

* ``objects_per_10m2``: floor-standing objects per 10 m² of floor. Floor-standing means the object's
  box starts within :data:`FLOOR_EPS` of the floor (a television on its stand, a lamp on a table
  are not counted; both are counted by ``all_per_10m2``).
* ``footprint_fraction``: the floor-standing objects' footprint (sum of box areas in plan) over the
  floor area.

ProcTHOR (``../shared/data/procthor_house/procthor_train_1_compact.json``, y up): an object belongs to
the room whose floor polygon contains its plan position; its footprint is the asset bounding box's
``x × z`` (a rotation about the vertical axis does not change the area). SynthDoor: the layouts :func:`mdjax.synthdoor.generator.generate_context` draws, replayed
from the same seeds without rendering (:func:`synthdoor_rooms`; the draws are bit-identical because
the shell and layout come first in the context's random stream), floor area
:attr:`~mdjax.synthdoor.layout.Shell.floor_area`.

This is a comparison, not a calibration: ``synthdoor-3`` is frozen (scored since 13:56 UTC on
2026-12-17); a density change would be a new generator version, frozen before any sampler is scored.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: An object whose box bottom is within this of the floor stands on the floor (m).
FLOOR_EPS = 0.05
#: ProcTHOR room types -> SynthDoor room types (ProcTHOR has no office).
PROCTHOR_ROOMS = {"Kitchen": "kitchen", "LivingRoom": "living_room", "Bedroom": "bedroom", "Bathroom": "bathroom"}


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a simple polygon ``[P 2]`` (m²)."""
    x, y = np.asarray(poly, float).T
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def inside_polygon(p, poly: np.ndarray) -> bool:
    """Even-odd point-in-polygon test (any simple polygon)."""
    x, y = float(p[0]), float(p[1])
    poly = np.asarray(poly, float)
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0)):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def _row(room: str, area: float, floor_fp: list[float], n_all: int) -> dict:
    return {"room": room, "area_m2": area, "floor_objects": len(floor_fp), "all_objects": n_all,
            "objects_per_10m2": 10.0 * len(floor_fp) / area, "all_per_10m2": 10.0 * n_all / area,
            "footprint_fraction": float(np.sum(floor_fp)) / area}


def procthor_rooms(path) -> list[dict]:
    """One row per ProcTHOR room of a mapped type (:data:`PROCTHOR_ROOMS`)."""
    house = json.loads(Path(path).read_text())
    rooms = [(r["roomType"], np.array([[q["x"], q["z"]] for q in r["floorPolygon"]])) for r in house["rooms"]]
    members: list[list[dict]] = [[] for _ in rooms]
    for o in house["objects"]:
        xy = (o["position"]["x"], o["position"]["z"])
        for i, (_, poly) in enumerate(rooms):
            if inside_polygon(xy, poly):
                members[i].append(o)
                break
    rows = []
    for (kind, poly), objs in zip(rooms, members):
        if kind not in PROCTHOR_ROOMS:
            continue
        fps = []
        for o in objs:
            b = o["assetBoundingBox"]
            if o["position"]["y"] - 0.5 * b["y"] <= FLOOR_EPS:
                fps.append(b["x"] * b["z"])
        rows.append(_row(PROCTHOR_ROOMS[kind], polygon_area(poly), fps, len(objs)))
    return rows


def replay_layout(index: int, *, seed: int, room: str):
    """``(shell, instances)`` of context ``index``: the first draws of
    :func:`~mdjax.synthdoor.generator.generate_context`, in its order (side, shell, layout), without the
    camera and the render that follow."""
    from mdjax.synthdoor import layout as L
    from mdjax.synthdoor.prior import prior_matrix

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    side = ("left", "right")[int(rng.integers(2))]
    shell = L.sample_shell(room, side, rng)
    return shell, L.sample_layout(shell, room, rng, prior=prior_matrix())


def synthdoor_rooms(num_contexts: int = 100, seed: int = 0) -> list[dict]:
    """One row per SynthDoor context (``synthdoor-3``'s room schedule and layouts, not rendered)."""
    from mdjax.synthdoor.generator import room_schedule

    rows = []
    for index, room in enumerate(room_schedule(num_contexts, seed)):
        shell, insts = replay_layout(index, seed=seed, room=room)
        boxes = [inst.box for inst in insts]
        fps = [(b[3] - b[0]) * (b[4] - b[1]) for b in boxes if b[2] <= FLOOR_EPS]
        rows.append(_row(room, shell.floor_area, fps, len(insts)))
    return rows


def summarize(rows: list[dict], rooms) -> dict:
    """Per room: number of rooms, and the mean / min / max of each density number."""
    out = {}
    for r in rooms:
        sub = [x for x in rows if x["room"] == r]
        if not sub:
            out[r] = None
            continue
        out[r] = {"rooms": len(sub), **{k: {"mean": float(np.mean([x[k] for x in sub])),
                                              "min": float(np.min([x[k] for x in sub])),
                                              "max": float(np.max([x[k] for x in sub]))}
                                          for k in ("area_m2", "objects_per_10m2", "all_per_10m2",
                                                    "footprint_fraction")}}
    return out


def compare(procthor_path, *, num_contexts: int = 100, seed: int = 0) -> dict:
    """``{"procthor": summary, "synthdoor": summary, "rows": ...}`` by SynthDoor room type."""
    from mdjax.tasks import ROOMS

    pt, sd = procthor_rooms(procthor_path), synthdoor_rooms(num_contexts, seed)
    return {"procthor": summarize(pt, ROOMS), "synthdoor": summarize(sd, ROOMS),
            "procthor_rows": pt, "synthdoor_contexts": num_contexts, "seed": seed, "floor_eps_m": FLOOR_EPS}


def markdown(cmp: dict) -> str:
    """The comparison as a Markdown table (mean [min–max] per room type)."""
    def cell(s, k, fmt):
        if s is None:
            return "—"
        v = s[k]
        return f"{fmt.format(v['mean'])} [{fmt.format(v['min'])}–{fmt.format(v['max'])}]"

    lines = ["| room | source | rooms | area m² | floor objects / 10 m² | all objects / 10 m² | footprint % |",
             "|---|---|---|---|---|---|---|"]
    for r in cmp["synthdoor"]:
        for name in ("procthor", "synthdoor"):
            s = cmp[name][r]
            if s is None:
                lines.append(f"| {r} | {name} | 0 | — | — | — | — |")
                continue
            fp = {q: 100 * v for q, v in s["footprint_fraction"].items()}
            lines.append(f"| {r} | {name} | {s['rooms']} | {cell(s, 'area_m2', '{:.1f}')} | "
                         f"{cell(s, 'objects_per_10m2', '{:.2f}')} | {cell(s, 'all_per_10m2', '{:.2f}')} | "
                         f"{fp['mean']:.1f} [{fp['min']:.1f}–{fp['max']:.1f}] |")
    return "\n".join(lines) + "\n"
