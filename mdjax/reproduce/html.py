"""``OUT/index.html`` of a reproduce run: the checks, every table (from its CSV) and every figure."""

from __future__ import annotations

import csv
import html
import json
from pathlib import Path
from typing import Sequence

from mdjax.io import atomic_write_text


def write_index(out: Path, summary: dict, tables: Sequence[Path], figures: Sequence[Path]) -> Path:
    """``OUT/index.html``: the checks, every table (from its CSV) and every figure."""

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
        cls = "ok" if c["holds"] else "bad"
        parts.append(f"<li class='{cls}'><b>{'holds' if c['holds'] else 'DOES NOT HOLD'}</b>: "
                     f"{html.escape(c['check'])} <code>{html.escape(json.dumps(c['detail']))}</code></li>")
    parts.append("</ul><h2>Tables</h2>")
    for t in sorted(p for p in tables if p.suffix == ".csv"):
        stem = t.with_suffix("")
        links = " ".join(f"<a href='{html.escape(str(stem.with_suffix(s).relative_to(out)))}'>{s[1:]}</a>"
                         for s in (".md", ".csv", ".tex") if stem.with_suffix(s).is_file())
        parts.append(f"<h3>{html.escape(t.stem)}</h3><p>{links}</p>{table_html(t)}")
    parts.append("<h2>Figures</h2>")
    for f in sorted(p for p in figures if p.suffix == ".png"):
        parts.append(f"<h3>{html.escape(f.stem)}</h3><img src='{html.escape(str(f.relative_to(out)))}'>")
    parts.append(f"<h2>Runtime</h2><pre>{html.escape(json.dumps(summary['runtime'], indent=1))}</pre></body></html>")
    path = out / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path
