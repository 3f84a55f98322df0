"""Readable tables of results: plain text for the terminal, Markdown, CSV and LaTeX (booktabs)."""

from __future__ import annotations

import csv
import io
from typing import Sequence

from mdjax.formats import latex_escape


def fmt(x, digits: int = 3) -> str:
    """A number for a table; ``None`` (undefined) prints as an en dash."""
    if x is None:
        return "–"
    if isinstance(x, (int,)) and not isinstance(x, bool):
        return str(x)
    return f"{x:.{digits}f}"


def table(header: Sequence[str], rows: Sequence[Sequence], *, style: str = "text") -> str:
    """Renders rows of cells (numbers formatted with :func:`fmt`) as text, markdown, csv or latex."""
    cells = [[c if isinstance(c, str) else fmt(c) for c in r] for r in rows]
    if style == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        w.writerows([["" if c == "–" else c for c in r] for r in cells])
        return buf.getvalue()
    if style == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in cells]
        return "\n".join(lines) + "\n"
    if style == "latex":
        esc = lambda s: latex_escape(s).replace("–", "--")   # the undefined marker as a LaTeX dash
        spec = "l" + "r" * (len(header) - 1)
        lines = [rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(esc(h) for h in header) + r" \\",
                 r"\midrule"]
        lines += [" & ".join(esc(c) for c in r) + r" \\" for r in cells]
        lines += [r"\bottomrule", r"\end{tabular}"]
        return "\n".join(lines) + "\n"
    widths = [max(len(str(h)), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    out = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(out) + "\n"


def gen_table(result: dict, *, style: str = "text") -> str:
    """The K × τ OPR grid and the scalar generative metrics of an ``eval gen`` report."""
    agg = result["aggregate"]
    header = ["K"] + [f"mOPR@{t:g}" for t in result["tau"]] + [f"bOPR@{t:g}" for t in result["tau"]] + ["energy"]
    rows = [[k] + agg["mOPR"][i] + agg["bOPR"][i] + [agg["energy_by_K"][i]] for i, k in enumerate(result["K"])]
    head = table(header, rows, style=style)
    scal = [["tasks", agg["num_tasks"]], ["samples per task", agg["num_samples"]],
            ["p_det", agg["p_det"]],
            ["p_det interval (mc_worlds)", f"[{fmt(agg['p_det_interval']['lo'])}, {fmt(agg['p_det_interval']['hi'])}]"],
            ["energy (m)", agg["energy"]], [f"chamfer (m, {agg['chamfer_mode']})", agg["chamfer"]],
            ["chamfer_min (m)", agg["chamfer_min"]], ["D_sem", agg["D_sem"]], ["D_sem uniform", agg["D_sem_uniform"]]]
    cov = agg.get("coverage")
    if cov:
        scal += [[f"C_{k}", c] for k, c in zip(result["K"], cov["C_K"])]
        scal += [["median first hit", cov["median_first"]], ["P90 first hit", cov["p90_first"]],
                 ["mean hits", cov["mean_hits"]]]
    for name, m in (agg.get("metrics") or {}).items():
        if m is not None and name != "p_det":
            scal.append([f"metric {name}", m["value"]])
    return head + "\n" + table(["metric", "value"], scal, style=style)
