"""Optional task fields: ``hidden_polygon`` (validated like the search polygon) and ``context``."""

from __future__ import annotations

import numpy as np
import pytest

from mdjax.tasks import parse_task

BASE = {"task_id": "a", "room": "bedroom", "object": "bed", "gt_boxes": [[0, 0, 0, 1, 1, 1]]}


def test_hidden_polygon_and_context_round_trip():
    cw = [[0, 0], [0, 1], [1, 1], [1, 0]]  # clockwise: stored counter-clockwise
    t = parse_task({**BASE, "hidden_polygon": cw, "context": "c0003"})
    p = t.hidden_polygon
    area2 = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    assert p.dtype == np.float32 and p.shape == (4, 2) and area2 > 0
    assert sorted(map(tuple, p.tolist())) == sorted(map(tuple, np.asarray(cw, float).tolist()))
    assert t.context == "c0003"
    again = parse_task(t.to_json())
    np.testing.assert_array_equal(again.hidden_polygon, p)
    assert again.context == "c0003"
    bare = parse_task(BASE)
    assert bare.hidden_polygon is None and bare.context is None
    assert "hidden_polygon" not in bare.to_json() and "context" not in bare.to_json()


@pytest.mark.parametrize("bad, why", [
    ([[0, 0], [1, 1]], "at least 3"),
    ([[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], "convex"),
    ([[0, 0], [1, 0], [float("nan"), 1]], "finite"),
    ([[0, 0], [1, 1], [2, 2]], "non-zero area"),
])
def test_hidden_polygon_errors_name_the_field(bad, why):
    with pytest.raises(ValueError, match=rf"hidden_polygon.*{why}"):
        parse_task({**BASE, "hidden_polygon": bad})


def test_context_must_be_an_id():
    with pytest.raises(ValueError, match="context"):
        parse_task({**BASE, "context": [1, 2]})


def test_synthdoor_tasks_carry_hidden_polygon_and_context():
    pytest.importorskip("trimesh")
    from mdjax.synthdoor import generator as G

    ctx = G.generate_context(2, seed=5, room="bedroom", config=G.GeneratorConfig(width=160, height=128))
    tasks = G.context_tasks(ctx)
    assert tasks
    for t in tasks:
        assert t.context == ctx.context_id and t.task_id.startswith(ctx.context_id + "_")
        back = parse_task(t.to_json(), load_points=False)
        np.testing.assert_allclose(back.hidden_polygon, np.asarray(ctx.hidden_polygon, np.float32), atol=1e-6)
        assert back.context == ctx.context_id
