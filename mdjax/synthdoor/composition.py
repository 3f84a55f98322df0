"""Task composition of a SynthDoor benchmark, in the layout of the paper's appendix tables.

:func:`composition` counts, by target room and by queried object (appendix
``tab:app_room_generation_accounting`` / ``tab:app_object_generation_accounting``):
queries, GT-present queries, 3D instances (tasks), instances dropped by the
> 50 %-inside-the-crop rule, and the visibility split of the tasks; beside each
room row, MatterDoor's own numbers (:data:`.prior.MATTERDOOR_ROOMS`).
:func:`write_composition` writes it as JSON and Markdown (atomically).
"""

from __future__ import annotations

import json
from pathlib import Path

from mdjax.synthdoor.prior import MATTERDOOR_ROOMS, MATTERDOOR_SOURCE
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES


def read_queries(bench_dir) -> list[dict]:
    """The ``queries.jsonl`` records of a benchmark directory."""
    p = Path(bench_dir) / "queries.jsonl"
    if not p.is_file():
        raise ValueError(f"bench: expected a SynthDoor directory with queries.jsonl, missing in {bench_dir}")
    return [json.loads(line) for line in open(p) if line.strip()]


def _row(qs: list[dict]) -> dict:
    splits = [s for q in qs for s in q.get("splits", [])]
    return {"queries": len(qs), "gt_queries": sum(bool(q["gt_present"]) for q in qs),
            "instances": sum(int(q["num_instances"]) for q in qs),
            "visible_dropped": sum(int(q.get("visible_instances", 0)) for q in qs),
            "partially_in_crop": splits.count("partially_in_crop"), "not_in_crop": splits.count("not_in_crop")}


def composition(queries: list[dict]) -> dict:
    """``{"by_room": {room: row}, "by_object": {class: row}, "total": row, "matterdoor": ...}``."""
    by_room = {r: _row([q for q in queries if q["room"] == r]) for r in ROOMS}
    by_obj = {o: _row([q for q in queries if q["object"] == o]) for o in DEFAULT_CLASSES}
    md = {r: {"contexts": c, "queries": 10 * c, "gt_queries": g, "instances": i}
          for r, (c, g, i) in MATTERDOOR_ROOMS.items()}
    return {"by_room": by_room, "by_object": by_obj, "total": _row(queries), "matterdoor": md,
            "matterdoor_source": MATTERDOOR_SOURCE}


def write_composition(bench_dir, out_dir) -> dict:
    """Writes ``composition.json`` and ``composition.md`` under ``out_dir``; returns the paths."""
    from mdjax.io import atomic_write_text, write_json

    comp = composition(read_queries(bench_dir))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "composition.json", comp)
    cols = ("queries", "gt_queries", "instances", "visible_dropped", "partially_in_crop", "not_in_crop")
    head = "| {} | " + " | ".join(cols) + " |"
    lines = ["Task composition by target room (MatterDoor in brackets: queries, GT queries, 3D instances; "
             + comp["matterdoor_source"] + ")", "", head.format("room"), "|---" * (len(cols) + 1) + "|"]
    for r, row in comp["by_room"].items():
        m = comp["matterdoor"][r]
        lines.append(f"| {r} | " + " | ".join(str(row[c]) for c in cols)
                     + f" | [{m['queries']}, {m['gt_queries']}, {m['instances']}]")
    lines += ["", head.format("object"), "|---" * (len(cols) + 1) + "|"]
    for o, row in comp["by_object"].items():
        lines.append(f"| {o} | " + " | ".join(str(row[c]) for c in cols) + " |")
    t = comp["total"]
    lines += ["", "| total | " + " | ".join(str(t[c]) for c in cols) + " |"]
    atomic_write_text(out / "composition.md", "\n".join(lines) + "\n")
    return {"json": str(out / "composition.json"), "table": str(out / "composition.md")}
