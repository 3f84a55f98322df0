"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_readme_python_blocks_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    from mdjax.registry import METRICS

    before = set(METRICS.names())
    try:
        for code in blocks:
            exec(compile(code, "README.md", "exec"), {})
        assert "target_high" in METRICS.names()
    finally:
        for name in set(METRICS.names()) - before:
            METRICS.remove(name)
