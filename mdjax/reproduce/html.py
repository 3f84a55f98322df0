"""``OUT/index.html`` of a reproduce run: the checks, every table (from its CSV), every figure and the 3D
recordings (listed in ``OUT/recordings/recordings.json``, :mod:`mdjax.reproduce.recordings`)."""

from __future__ import annotations

import csv
import html
import json
from pathlib import Path
from typing import Sequence

from mdjax.io import atomic_write_text


def write_index(out: Path, summary: dict, tables: Sequence[Path], figures: Sequence[Path]) -> Path:
    """``OUT/index.html``: the checks, every table (from its CSV), every figure and, when
    ``OUT/recordings/recordings.json`` exists, a "3D recordings" section (:func:`recordings_html`)."""

    def table_html(path: Path) -> str:
        rows = list(csv.reader(path.read_text().splitlines()))
        if not rows:
            return ""
        head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c) if c else '&ndash;'}</td>" for c in r) + "</tr>"
                       for r in rows[1:])
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"

    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>mdjax reproduce</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 8px;"
             "text-align:right}th{background:#eee}img{max-width:100%;border:1px solid #ddd;margin:.5em 0}"
             ".ok{color:#070}.bad{color:#b00}</style></head><body>",
             "<h1>mdjax reproduce — SynthDoor</h1>",
             f"<p>Configuration: <code>{html.escape(json.dumps(summary['config']))}</code></p>", "<h2>Checks</h2><ul>"]
    for c in summary["checks"]:
        holds = c.get("holds")
        cls, word = ("ok", "holds") if holds else ("bad", "DOES NOT HOLD") if holds is False else ("", "not run")
        detail = c["detail"] if "detail" in c else {k: v for k, v in c.items() if k not in ("check", "holds")}
        parts.append(f"<li class='{cls}'><b>{word}</b>: "
                     f"{html.escape(str(c['check']))} <code>{html.escape(json.dumps(detail))}</code></li>")
    parts.append("</ul><h2>Tables</h2>")
    for t in sorted(p for p in tables if p.suffix == ".csv"):
        stem = t.with_suffix("")
        links = " ".join(f"<a href='{html.escape(str(stem.with_suffix(s).relative_to(out)))}'>{s[1:]}</a>"
                         for s in (".md", ".csv", ".tex") if stem.with_suffix(s).is_file())
        parts.append(f"<h3>{html.escape(t.stem)}</h3><p>{links}</p>{table_html(t)}")
    parts.append("<h2>Figures</h2>")
    for f in sorted(p for p in figures if p.suffix == ".png"):
        parts.append(f"<h3>{html.escape(f.stem)}</h3><img src='{html.escape(str(f.relative_to(out)))}'>")
    parts.append(recordings_html(out))
    parts.append(f"<h2>Runtime</h2><pre>{html.escape(json.dumps(summary['runtime'], indent=1))}</pre></body></html>")
    path = out / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n / 2**10:.0f} KiB"


def recordings_html(out: Path) -> str:
    """The "3D recordings" section: per recording its task, whether the plan figure shows it, what it
    contains, its size on disk (now) and the command that opens it; empty without a manifest."""
    man = Path(out) / "recordings" / "recordings.json"
    if not man.is_file():
        return ""
    m = json.loads(man.read_text())
    rows = []
    for r in m.get("recordings", []):
        f = Path(out) / r["file"]
        size = _size(f.stat().st_size) if f.is_file() else "missing"
        cmd = r.get("command") or f"rerun {r['file']}"
        rows.append(f"<tr><td><a href='{html.escape(r['file'])}'>{html.escape(r['task_id'])}</a></td>"
                    f"<td>{'yes' if r.get('in_plan_figure') else 'no'}</td>"
                    f"<td style='text-align:left'>{html.escape(r.get('contains', ''))}</td><td>{size}</td>"
                    f"<td style='text-align:left'><code>{html.escape(cmd)}</code></td></tr>")
    cap = m.get("max_points_per_cloud")
    note = (f"One rerun recording per qualitative task (worlds of <code>{html.escape(str(m.get('source')))}</code>, "
            f"at most {m.get('max_worlds')} on the <code>sample</code> timeline; every cloud capped at "
            f"{cap if cap is not None else 'no'} points, target points kept whole). Open one with "
            "<code>rerun FILE.rrd</code> (rerun-sdk, the <code>viz</code> extra), from this folder; a picture of the "
            "same entities: <code>python -m mdjax.reproduce.recordings --run . --task TASK --png TASK.png</code>.")
    return ("<h2>3D recordings</h2>" f"<p>{note}</p>"
            "<table><thead><tr><th>task</th><th>in plan figure</th><th>contains</th><th>size</th>"
            f"<th>open with</th></tr></thead><tbody>{''.join(rows)}</tbody></table>")
