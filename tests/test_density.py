"""Furniture density (mdjax.synthdoor.density): planted houses with known answers, the replayed
layouts equal to the generator's own contexts, and the real ProcTHOR house read as documented."""

import json
from pathlib import Path

import numpy as np
import pytest

from mdjax.synthdoor import density as D

PROCTHOR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "procthor_house" / "procthor_train_1_compact.json"


def _obj(oid, x, z, y_bottom, size):
    return {"id": oid, "objectType": oid, "parent": None, "rotation_y_deg": 37.0,
            "position": {"x": x, "y": y_bottom + 0.5 * size[1], "z": z},
            "assetBoundingBox": {"x": size[0], "y": size[1], "z": size[2]}}


def test_planted_house_closed_form(tmp_path):
    # an L-shaped 4x4 bedroom less a 2x2 corner (12 m²), a 3x3 office (unmapped type: skipped)
    house = {"rooms": [
        {"id": "a", "roomType": "Bedroom", "floorPolygon": [{"x": 0, "z": 0}, {"x": 4, "z": 0}, {"x": 4, "z": 2},
                                                            {"x": 2, "z": 2}, {"x": 2, "z": 4}, {"x": 0, "z": 4}]},
        {"id": "b", "roomType": "Office", "floorPolygon": [{"x": 10, "z": 0}, {"x": 13, "z": 0}, {"x": 13, "z": 3},
                                                           {"x": 10, "z": 3}]}],
        "objects": [_obj("bed", 1.0, 1.0, 0.0, (1.0, 0.5, 2.0)),        # floor, 2 m²
                    _obj("lamp", 1.0, 3.0, 0.7, (0.3, 0.4, 0.3)),       # on a table: not floor-standing
                    _obj("chair", 3.0, 3.0, 0.0, (0.5, 0.9, 0.5)),      # in the notch: no room
                    _obj("desk", 11.0, 1.0, 0.0, (1.0, 0.7, 1.0))]}     # office: skipped
    p = tmp_path / "house.json"
    p.write_text(json.dumps(house))
    rows = D.procthor_rooms(p)
    assert len(rows) == 1
    r = rows[0]
    assert r["room"] == "bedroom" and r["area_m2"] == pytest.approx(12.0)
    assert (r["floor_objects"], r["all_objects"]) == (1, 2)
    assert r["objects_per_10m2"] == pytest.approx(10 / 12)
    assert r["all_per_10m2"] == pytest.approx(20 / 12)
    assert r["footprint_fraction"] == pytest.approx(2.0 / 12)


def test_replayed_layouts_equal_the_generator():
    from mdjax.synthdoor.generator import GeneratorConfig, generate_context, room_schedule

    rooms = room_schedule(6, 3)
    for i in (0, 4):
        ctx = generate_context(i, seed=3, room=rooms[i], config=GeneratorConfig(width=48, height=32))
        shell, insts = D.replay_layout(i, seed=3, room=rooms[i])
        assert shell == ctx.shell
        assert [x.name for x in insts] == [x.name for x in ctx.instances]
        for a, b in zip(insts, ctx.instances):
            np.testing.assert_array_equal(a.parts, b.parts)


def test_real_procthor_house():
    if not PROCTHOR.is_file():
        pytest.skip(f"shared data not found: {PROCTHOR}")
    rows = D.procthor_rooms(PROCTHOR)
    house = json.loads(PROCTHOR.read_text())
    # the README: 10 rooms (all of a mapped type), 55 objects
    assert len(rows) == len(house["rooms"]) == 10
    assert sum(r["all_objects"] for r in rows) <= len(house["objects"]) == 55
    assert sorted({r["room"] for r in rows}) == ["bathroom", "bedroom", "kitchen", "living_room"]
    for r in rows:
        assert 0 < r["footprint_fraction"] < 1 and r["floor_objects"] <= r["all_objects"]
