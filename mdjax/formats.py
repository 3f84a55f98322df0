"""Small value formats shared by every writer: a finite float or ``None`` for JSON (NaN and ±inf
are not JSON; an undefined value is ``null``), and LaTeX escaping of plain text."""

from __future__ import annotations

import math

#: LaTeX specials and their escapes, backslash first (it is in the others' escapes).
LATEX_SPECIALS = (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("#", r"\#"))


def finite_or_none(x) -> float | None:
    """``float(x)`` when it is finite; ``None`` for None, NaN, ±inf or a value with no float."""
    if x is None:
        return None
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def latex_escape(s: str) -> str:
    """Escapes the LaTeX specials of plain text (:data:`LATEX_SPECIALS`)."""
    for a, b in LATEX_SPECIALS:
        s = s.replace(a, b)
    return s


__all__ = ["finite_or_none", "latex_escape", "LATEX_SPECIALS"]
