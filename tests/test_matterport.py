"""Matterport3D loaders on small files written here from the format description."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mdjax import matterport as mp
from mdjax.vocab import DEFAULT_VOCAB as V

META = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "matterport_meta"
TSV = META / "category_mapping.tsv"
needs_tsv = pytest.mark.skipif(not TSV.is_file(), reason=f"Matterport metadata not found at {TSV}")


def fmt(*vals) -> str:
    return " ".join(repr(v) if isinstance(v, float) else str(v) for v in vals)


# A planted house: 1 level, a bedroom (0) and a hallway (1) joined by a door portal,
# a square floor surface per region, 1 panorama with 1 image, 3 categories, 3 objects, 2 segments.
Z5, Z4, Z3, Z8 = [0] * 5, [0] * 4, [0] * 3, [0] * 8
EXT = [float(v) for v in range(16)]
INTR = [1075.1, 0.0, 629.7, 0.0, 1074.3, 522.2, 0.0, 0.0, 1.0]
SQUARE0 = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)]
SQUARE1 = [(4.0, 0.0), (6.0, 0.0), (6.0, 3.0), (4.0, 3.0)]
OBJECTS = [  # index, region, category, centre, axis0, axis1, radii
    (0, 0, 0, (2.0, 1.5, 0.3), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 0.8, 0.3)),
    (1, 0, 1, (3.5, 2.5, 0.9), (0.6, 0.8, 0.0), (-0.8, 0.6, 0.0), (0.4, 0.3, 0.9)),
    (2, 1, 2, (5.0, 1.0, 0.5), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.2, 0.5, 0.5)),
]
CATEGORIES = [(0, 26, "bed", 11, "bed"), (1, 87, "refrigerator", 37, "appliances"),
              (2, 35, "kitchen#cabinet", 7, "cabinet")]


def house_lines(*, ascii_header=True, counts=None):
    n = dict(images=1, panoramas=1, vertices=8, surfaces=2, segments=2, objects=3, categories=3, regions=2,
             portals=1, levels=1)
    n.update(counts or {})
    lines = ["ASCII 1.1"] if ascii_header else []
    lines.append(fmt("H", "house#1", "-", *n.values(), *Z5, -1.0, -2.0, -0.5, 7.0, 5.0, 3.0, *Z5))
    lines.append(fmt("L", 0, 2, "-", 3.0, 1.5, 0.0, 0.0, 0.0, 0.0, 6.0, 3.0, 2.6, *Z5))
    lines.append(fmt("R", 0, 0, 0, 0, "b", 2.0, 1.5, 0.05, 0.0, 0.0, 0.05, 4.0, 3.0, 2.6, 2.5, *Z4))
    lines.append(fmt("R", 1, 0, 0, 0, "h", 5.0, 1.5, 0.05, 4.0, 0.0, 0.05, 6.0, 3.0, 2.6, 2.4, *Z4))
    lines.append(fmt("P", 0, 0, 1, "door", 4.0, 1.0, 0.05, 4.0, 1.9, 2.1, *Z4))
    lines.append(fmt("S", 0, 0, 0, "f", 2.0, 1.5, 0.05, 0.0, 0.0, 1.0, 0.0, 0.0, 0.05, 4.0, 3.0, 0.05, *Z5))
    lines.append(fmt("S", 1, 1, 0, "f", 5.0, 1.5, 0.05, 0.0, 0.0, 1.0, 4.0, 0.0, 0.05, 6.0, 3.0, 0.05, *Z5))
    k = 0
    for s, sq in enumerate((SQUARE0, SQUARE1)):
        for x, y in sq:
            lines.append(fmt("V", k, s, "-", x, y, 0.05, 0.0, 0.0, 1.0, *Z3))
            k += 1
    lines.append(fmt("P", "0f37bd0737e349de9d536263a4bdd60d", 0, 1, 0, 5.1, 1.2, 1.5, *Z5))
    lines.append(fmt("I", 0, 0, "0f37bd0737e349de9d536263a4bdd60d", 1, 2, *EXT, *INTR, 1280, 1024, 5.1, 1.2, 1.5,
                     *Z5))
    for c in CATEGORIES:
        lines.append(fmt("C", *c, *Z5))
    for i, r, c, p, a0, a1, rad in OBJECTS:
        lines.append(fmt("O", i, r, c, *map(float, p + a0 + a1 + rad), *Z8))
    lines.append(fmt("E", 0, 0, 17, 2.5, 2.0, 1.5, 0.3, 1.0, 0.7, 0.0, 3.0, 2.3, 0.6, *Z5))
    lines.append(fmt("E", 1, 1, 18, 1.1, 3.5, 2.5, 0.9, 3.1, 2.2, 0.0, 3.9, 2.8, 1.8, *Z5))
    return lines


def write_house(tmp_path, lines, name="h.house") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


# --- .house -------------------------------------------------------------------

@pytest.mark.parametrize("ascii_header", [True, False])
def test_house_returns_the_planted_records(tmp_path, ascii_header):
    h = mp.read_house(write_house(tmp_path, house_lines(ascii_header=ascii_header)))
    assert h.name == "house 1" and h.label == ""
    np.testing.assert_array_equal(h.bbox, [-1, -2, -0.5, 7, 5, 3])
    assert len(h.levels) == 1 and h.levels[0].num_regions == 2
    r0, r1 = h.regions
    assert (r0.index, r0.level, r0.label, r0.height, r0.room_type) == (0, 0, "b", 2.5, "bedroom")
    assert (r1.label, r1.room_type) == ("h", None)
    np.testing.assert_array_equal(r0.bbox, [0, 0, 0.05, 4, 3, 2.6])
    (p,) = h.portals
    assert (p.index, p.region0, p.region1, p.label) == (0, 0, 1, "door")
    np.testing.assert_array_equal(p.bbox, [4, 1, 0.05, 4, 1.9, 2.1])
    assert [s.region for s in h.surfaces] == [0, 1]
    np.testing.assert_array_equal(h.surfaces[1].normal, [0, 0, 1])
    assert [v.surface for v in h.vertices] == [0] * 4 + [1] * 4
    np.testing.assert_array_equal(h.floor_polygon(1)[:, :2], SQUARE1)
    (pano,) = h.panoramas
    assert (pano.name, pano.index, pano.region) == ("0f37bd0737e349de9d536263a4bdd60d", 0, 1)
    (img,) = h.images
    assert (img.panorama, img.camera_index, img.yaw_index, img.width, img.height) == (0, 1, 2, 1280, 1024)
    np.testing.assert_array_equal(img.extrinsics, np.arange(16.0).reshape(4, 4))
    np.testing.assert_array_equal(img.intrinsics, np.reshape(INTR, (3, 3)))
    assert [(c.index, c.mapping_index, c.mapping_name, c.mpcat40_index, c.mpcat40_name) for c in h.categories] == [
        (0, 26, "bed", 11, "bed"), (1, 87, "refrigerator", 37, "appliances"), (2, 35, "kitchen cabinet", 7, "cabinet")]
    for o, (i, r, c, cen, a0, a1, rad) in zip(h.objects, OBJECTS):
        assert (o.index, o.region, o.category) == (i, r, c)
        np.testing.assert_array_equal(o.center, cen)
        np.testing.assert_array_equal(o.axis0, a0)
        np.testing.assert_array_equal(o.axis1, a1)
        np.testing.assert_array_equal(o.radii, rad)
    assert [(e.index, e.object, e.id, e.area) for e in h.segments] == [(0, 0, 17, 2.5), (1, 1, 18, 1.1)]
    assert [o.index for o in h.region_objects(0)] == [0, 1]
    assert [q.index for q in h.region_portals(1)] == [0]


def test_obb_aabb_equals_the_corner_extremes():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        c, r = rng.normal(size=3), rng.random(3) + 0.1
        obj = mp.Object(0, 0, 0, c, q[0] * 2.5, q[1] + 0.3 * q[0], r)  # unnormalised, non-orthogonal axis1
        corners = c + np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * r @ \
            np.stack([q[0], q[1], np.cross(q[0], q[1])])
        np.testing.assert_allclose(obj.aabb(), np.r_[corners.min(0), corners.max(0)], atol=1e-12)
    # The planted, 36.87°-rotated object: half extents |0.6·0.4|+|0.8·0.3| = 0.48, 0.8·0.4+0.6·0.3 = 0.5.
    np.testing.assert_allclose(mp.Object(*OBJECTS[1]).aabb(), [3.02, 2.0, 0.0, 3.98, 3.0, 1.8], atol=1e-12)


def _err(tmp_path, lines, *patterns):
    p = write_house(tmp_path, lines)
    with pytest.raises(ValueError) as e:
        mp.read_house(p)
    msg = str(e.value)
    assert str(p) in msg, msg
    for pat in patterns:
        assert pat in msg, msg
    return msg


def test_house_bad_input_names_file_line_and_field(tmp_path):
    lines = house_lines()
    _err(tmp_path, lines[:-3], f"line {len(lines) - 2}", "truncated", "#objects", "got 2")  # truncated
    bad = list(lines)
    bad[5] = bad[5].replace("P 0 0 1", "X 0 0 1")
    _err(tmp_path, bad, "line 6", "unknown record type 'X'")
    bad = list(lines)
    bad[-4] = bad[-4] + " 0"  # an O record with one field too many
    _err(tmp_path, bad, f"line {len(lines) - 3}", "O record", "expected 23 fields", "got 24")
    bad = list(lines)
    bad[3] = bad[3].replace(" 2.5 ", " tall ")
    _err(tmp_path, bad, "line 4", "'height'", "a number", "'tall'")
    bad = list(lines)
    bad[-3] = bad[-3].replace("O 2 1 2", "O 2 1 7")
    _err(tmp_path, bad, f"line {len(lines) - 2}", "'category_index'", "0..2", "7")
    _err(tmp_path, house_lines(counts={"segments": 1}), f"line {len(lines)}", "unexpected 'E' record")
    _err(tmp_path, house_lines(counts={"portals": 0}), "line 6", "surface record 0", "got a 'P' record")
    _err(tmp_path, ["ASCII 1.0"] + lines[1:], "line 1", "version")


# --- .ply ----------------------------------------------------------------------

def planted_mesh():
    verts = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], np.float32)
    faces = np.array([[0, 1, 2], [3, 4, 5], [0, 1, 4]], np.int64)
    return mp.RegionMesh(vertices=verts, faces=faces, segment_ids=np.array([17, 18, 19], np.int32),
                         object_ids=np.array([0, 1, -1], np.int32), category_ids=np.array([26, 87, 126], np.int32),
                         vertex_properties={})


def test_ply_written_by_trimesh_round_trips(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    m = planted_mesh()
    tm = trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False)
    for k, v in (("material_id", m.segment_ids), ("segment_id", m.object_ids), ("category_id", m.category_ids)):
        tm.face_attributes[k] = v
    for enc in ("binary", "ascii"):
        p = tmp_path / f"region0_{enc}.ply"
        p.write_bytes(trimesh.exchange.ply.export_ply(tm, encoding=enc, include_attributes=True))
        got = mp.read_ply(p)
        np.testing.assert_array_equal(got.vertices, m.vertices)
        np.testing.assert_array_equal(got.faces, m.faces)
        for f in ("segment_ids", "object_ids", "category_ids"):
            np.testing.assert_array_equal(getattr(got, f), getattr(m, f))


def test_ply_writer_is_read_back_by_trimesh(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    m = planted_mesh()
    p = tmp_path / "r.ply"
    mp.write_ply(p, m)
    tm = trimesh.load(p, process=False)
    np.testing.assert_array_equal(tm.vertices, m.vertices)
    np.testing.assert_array_equal(tm.faces, m.faces)
    raw = tm.metadata["_ply_raw"]["face"]["data"]
    np.testing.assert_array_equal(raw["category_id"].ravel(), m.category_ids)
    got = mp.read_ply(p)
    np.testing.assert_array_equal(got.object_ids, m.object_ids)


def _hand_ply(order="<", names=("face_material", "face_segment", "face_category"), extra_vertex=True):
    m = planted_mesh()
    fmt_name = "binary_little_endian" if order == "<" else "binary_big_endian"
    head = ["ply", f"format {fmt_name} 1.0", "comment hand written", f"element vertex {len(m.vertices)}",
            "property float x", "property float y", "property float z"]
    vdt = [("x", order + "f4"), ("y", order + "f4"), ("z", order + "f4")]
    if extra_vertex:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
        vdt += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    head += [f"element face {len(m.faces)}", "property list uchar int vertex_indices"]
    head += [f"property int {n}" for n in names] + ["end_header"]
    v = np.zeros(len(m.vertices), vdt)
    v["x"], v["y"], v["z"] = m.vertices.T
    if extra_vertex:
        v["red"] = [10, 20, 30, 40, 50, 60]
    f = np.zeros(len(m.faces), [("n", "u1"), ("v", order + "i4", (3,)), ("a", order + "i4"), ("b", order + "i4"),
                                ("c", order + "i4")])
    f["n"], f["v"], f["a"], f["b"], f["c"] = 3, m.faces, m.segment_ids, m.object_ids, m.category_ids
    return ("\n".join(head) + "\n").encode() + v.tobytes() + f.tobytes(), m


@pytest.mark.parametrize("order", ["<", ">"])
def test_ply_hand_written_binary_with_documented_names(tmp_path, order):
    data, m = _hand_ply(order)
    p = tmp_path / "r.ply"
    p.write_bytes(data)
    got = mp.read_ply(p)
    np.testing.assert_array_equal(got.vertices, m.vertices)
    np.testing.assert_array_equal(got.category_ids, m.category_ids)
    np.testing.assert_array_equal(got.segment_ids, m.segment_ids)
    np.testing.assert_array_equal(got.vertex_properties["red"], [10, 20, 30, 40, 50, 60])
    np.testing.assert_allclose(got.face_areas(), [1.0, 0.5, 1.0], rtol=1e-6)


def test_ply_bad_input(tmp_path):
    data, _ = _hand_ply()
    p = tmp_path / "trunc.ply"
    p.write_bytes(data[:-5])
    with pytest.raises(ValueError, match=r"trunc\.ply.*'face'.*truncated"):
        mp.read_ply(p)
    p.write_bytes(data + b"\0" * 7)
    with pytest.raises(ValueError, match=r"trunc\.ply.*wrong element counts"):
        mp.read_ply(p)
    p.write_bytes(data.replace(b"element face 3", b"element face 2"))
    with pytest.raises(ValueError, match=r"trunc\.ply.*wrong element counts"):
        mp.read_ply(p)
    p.write_bytes(data.replace(b"property float y", b"property flot y"))
    with pytest.raises(ValueError, match=r"trunc\.ply: line 6: property"):
        mp.read_ply(p)
    quad = data.replace(b"end_header\n", b"end_header\n")
    hdr_end = quad.index(b"end_header\n") + len(b"end_header\n")
    body = bytearray(quad)
    body[hdr_end + 6 * 15] = 4  # first face's list count
    p.write_bytes(bytes(body))
    with pytest.raises(ValueError, match=r"row 0: property 'vertex_indices': expected 3 .* got 4"):
        mp.read_ply(p)
    p.write_bytes(b"not a ply")
    with pytest.raises(ValueError, match=r"trunc\.ply: line 1: expected a PLY header"):
        mp.read_ply(p)


# --- labels ----------------------------------------------------------------------

def test_class_rule_splits_appliances_by_raw_name():
    assert mp.class_name_of("refrigerator", "appliances") == "refrigerator"
    assert mp.class_name_of("mini fridge", "appliances") == "refrigerator"
    assert mp.class_name_of("microwave", "appliances") == "microwave"
    assert mp.class_name_of("stove", "appliances") == "other"
    assert mp.class_name_of("refrigerator cabinet", "cabinet") == "cabinet"
    assert mp.class_name_of("bookshelf", "shelving") == "shelf"
    assert mp.class_name_of("tv", "tv_monitor") == "tv"
    assert mp.class_name_of("rug", "floor") == "floor"
    assert mp.class_name_of("counter", "counter") == "other"
    assert mp.label_of("microwave", "appliances") == V.label_of("microwave") != mp.label_of("fridge", "appliances")


@needs_tsv
def test_mapping_against_the_shared_tsv():
    cm = mp.load_category_mapping(TSV)
    by_raw = {r: int(i) for i, r in zip(cm.index, cm.raw_category)}
    labels = cm.labels()
    planted = {"refrigerator": "refrigerator", "fridge": "refrigerator", "microwave": "microwave",
               "bed": "bed", "kitchen cabinet": "cabinet", "chair": "chair", "plant": "plant", "bookshelf": "shelf",
               "sink": "sink", "table": "table", "tv": "tv", "floor": "floor", "wall": "other", "door": "other",
               "freezer": "other", "stove": "other"}
    for raw, cls in planted.items():
        assert raw in by_raw, raw
        assert V.name_of(labels[by_raw[raw]]) == cls, raw
    assert labels[by_raw["refrigerator"]] != labels[by_raw["microwave"]]
    # The shipped table is the rule applied to this file: every id agrees.
    shipped = mp.embedded_labels()
    assert {k: v for k, v in labels.items() if v != V.other} == shipped
    # Planted house categories carry the tsv index: the house name and the tsv agree.
    for _, idx, name, _, mp40 in CATEGORIES:
        assert mp.label_of(name, mp40) == labels[idx]


def test_tsv_bad_input(tmp_path):
    p = tmp_path / "m.tsv"
    p.write_text("index\traw_category\tcategory\tmpcat40index\tmpcat40\n1\twall\twall\t1\twall\nx\tdoor\tdoor\t4\tdoor\n")
    with pytest.raises(ValueError, match=r"m\.tsv: line 3: column 'index': expected an integer, got 'x'"):
        mp.load_category_mapping(p)
    p.write_text("index\traw_category\tcategory\tmpcat40\n")
    with pytest.raises(ValueError, match=r"m\.tsv: line 1: .*missing \['mpcat40index'\]"):
        mp.load_category_mapping(p)


def test_face_labels_from_categories_and_from_objects(tmp_path):
    h = mp.read_house(write_house(tmp_path, house_lines()))
    m = planted_mesh()
    by_cat = mp.face_labels(m)
    assert [V.name_of(x) for x in by_cat] == ["bed", "refrigerator", "microwave"]
    by_obj = mp.face_labels(m, house=h, source="object")
    assert [V.name_of(x) for x in by_obj] == ["bed", "refrigerator", "other"]
    np.testing.assert_array_equal(mp.face_labels(m, mapping={26: 3}), [3, 0, 0])


# --- cameras ----------------------------------------------------------------------

def _conf_text(n_images=3):
    M = np.eye(4)
    M[:3, 3] = [1, 2, 1.5]
    rows = ["dataset matterport", f"n_images {n_images}", "depth_directory undistorted_depth_images",
            "color_directory undistorted_color_images", "intrinsics_matrix 1075.1 0 629.7  0 1074.3 522.2 0 0 1"]
    rows.append("scan a_d0_0.png a_i0_0.jpg " + " ".join(map(str, M.ravel())))
    rows.append("scan a_d0_1.png a_i0_1.jpg " + " ".join(map(str, (M * 2).ravel()[:12])) + " 0 0 0 1")
    rows.append("intrinsics_matrix 1000 0 640  0 1001 512 0 0 1")
    rows.append("scan a_d1_0.png a_i1_0.jpg " + " ".join(map(str, M.ravel())))
    return "\n".join(rows) + "\n"


def test_conf_scans_take_the_latest_intrinsics(tmp_path):
    p = tmp_path / "h.conf"
    p.write_text(_conf_text())
    c = mp.read_conf(p)
    assert (c.dataset, c.depth_directory, c.color_directory) == ("matterport", "undistorted_depth_images",
                                                                 "undistorted_color_images")
    assert [s.color for s in c.scans] == ["a_i0_0.jpg", "a_i0_1.jpg", "a_i1_0.jpg"]
    np.testing.assert_array_equal(c.scans[1].K, [[1075.1, 0, 629.7], [0, 1074.3, 522.2], [0, 0, 1]])
    np.testing.assert_array_equal(c.scans[2].K, [[1000, 0, 640], [0, 1001, 512], [0, 0, 1]])
    np.testing.assert_array_equal(c.find("a_i1_0.jpg").camera_to_world[:3, 3], [1, 2, 1.5])
    # OpenGL camera: a point 2 m ahead is (0, 0, -2); in OpenCV axes the same world point is (0, 0, 2).
    T = c.scans[0].camera_to_world
    ahead_gl = T @ [0, 0, -2, 1]
    ahead_cv = c.scans[0].camera_to_world_cv @ [0, 0, 2, 1]
    np.testing.assert_allclose(ahead_gl, ahead_cv)
    up_gl, down_cv = T @ [0, 1, -2, 1], c.scans[0].camera_to_world_cv @ [0, -1, 2, 1]
    np.testing.assert_allclose(up_gl, down_cv)


def test_conf_bad_input(tmp_path):
    p = tmp_path / "h.conf"
    p.write_text(_conf_text(n_images=4))
    with pytest.raises(ValueError, match=r"h\.conf: line 2: n_images: expected 4 scan lines.*got 3"):
        mp.read_conf(p)
    p.write_text(_conf_text().replace("color_directory", "colour_directory"))
    with pytest.raises(ValueError, match=r"h\.conf: line 4: unknown command 'colour_directory'"):
        mp.read_conf(p)
    p.write_text(_conf_text().replace(" 0 0 0 1\n", " 0 0 1\n", 1))
    with pytest.raises(ValueError, match=r"h\.conf: line 7: scan: expected .* 16 matrix values, got 17"):
        mp.read_conf(p)


def test_intrinsics_pose_and_names(tmp_path):
    pi = tmp_path / "0f37_intrinsics_1.txt"
    pi.write_text("1280 1024 1075.1 1074.3 629.7 522.2 0.1 -0.02 0.001 0.002 0.003\n")
    intr = mp.read_intrinsics(pi)
    assert (intr.width, intr.height, intr.fx, intr.cy, intr.k1, intr.k3) == (1280, 1024, 1075.1, 522.2, 0.1, 0.003)
    pp = tmp_path / "0f37_pose_1_2.txt"
    M = np.array([[0, -1, 0, 1.5], [1, 0, 0, -2], [0, 0, 1, 1.4], [0, 0, 0, 1]], float)
    pp.write_text("\n".join(" ".join(map(str, r)) for r in M) + "\n")
    np.testing.assert_array_equal(mp.read_pose(pp), M)
    pp.write_text("\n".join(" ".join(map(str, r)) for r in M[:3]) + "\n")
    with pytest.raises(ValueError, match=r"pose_1_2\.txt: line 4: pose: expected 4 rows"):
        mp.read_pose(pp)
    pi.write_text("1280 1024 1075.1\n")
    with pytest.raises(ValueError, match=r"intrinsics_1\.txt: line 1: .*expected 11 numbers, got 3"):
        mp.read_intrinsics(pi)
    assert mp.parse_image_name("0f37bd_i1_2.jpg") == {"panorama": "0f37bd", "type": "i", "camera_index": 1,
                                                       "yaw_index": 2, "ext": "jpg"}
    assert mp.parse_image_name("0f37bd_pose_0_5.txt")["type"] == "pose"
    assert mp.parse_image_name("0f37bd_intrinsics_2.txt")["yaw_index"] is None


def test_distortion_matches_opencv():
    cv2 = pytest.importorskip("cv2")
    intr = mp.Intrinsics(1280, 1024, 1075.1, 1074.3, 629.7, 522.2, 0.11, -0.05, 0.002, -0.001, 0.01)
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [1280, 1024], size=(50, 2))
    rays = np.c_[(uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy, np.ones(50)]
    ref, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), intr.K, intr.dist)
    np.testing.assert_allclose(mp.distort(uv, intr), ref[:, 0], atol=1e-6)


def test_backproject_recovers_planted_points():
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # OpenCV camera looking along world +x, z up
    T[:3, 3] = [1, 2, 1.4]
    raw = np.zeros((480, 640), np.uint16)
    raw[100, 200], raw[300, 50] = 8000, 12345
    d = mp.depth_to_metres(raw)
    assert np.isnan(d[0, 0]) and d[100, 200] == 2.0
    pts = mp.backproject(d, K, T)
    cam = np.array([[(200 - 320) / 500 * 2, (100 - 240) / 510 * 2, 2.0],
                    [(50 - 320) / 500 * 12345 / 4000, (300 - 240) / 510 * 12345 / 4000, 12345 / 4000]])
    np.testing.assert_allclose(pts, cam @ T[:3, :3].T + T[:3, 3], rtol=1e-5)
    # Camera forward is world +x: depth adds to x.
    np.testing.assert_allclose(pts[0, 0], 1 + 2.0, rtol=1e-6)


# --- region clouds, volumes, doors, tasks ----------------------------------------------

def test_sample_surface_puts_each_label_on_its_face():
    m = planted_mesh()
    labels = np.array([1, 3, 8], np.int32)
    pts = mp.sample_surface(m, labels, 6000, seed=0)
    assert pts.shape == (6000, 4) and pts.dtype == np.float32
    lab = pts[:, 3].astype(int)
    on0 = (np.abs(pts[:, 2]) < 1e-6) & (np.abs(pts[:, 1]) > 1e-6)
    np.testing.assert_array_equal(lab[on0], 1)
    t1 = (np.abs(pts[:, 2] - 1) < 1e-6) & (np.abs(pts[:, 1]) > 1e-6)
    np.testing.assert_array_equal(lab[t1], 3)
    assert (pts[lab == 1, 0] / 2 + pts[lab == 1, 1] <= 1 + 1e-6).all()
    areas = m.face_areas()
    frac = np.bincount(np.searchsorted([1, 3, 8], lab), minlength=3) / len(lab)
    np.testing.assert_allclose(frac, areas / areas.sum(), atol=0.03)
    np.testing.assert_array_equal(pts, mp.sample_surface(m, labels, 6000, seed=0))


def test_region_volume_door_and_start(tmp_path):
    h = mp.read_house(write_house(tmp_path, house_lines()))
    vol = mp.region_volume(h, 0)
    assert sorted(map(tuple, vol.polygon.tolist())) == sorted(SQUARE0)
    np.testing.assert_allclose(vol.z, [0.05, 2.55], rtol=1e-6)
    door = mp.portal_door(h.portals[0])
    np.testing.assert_allclose(door.center, [4, 1.45, 1.075])
    assert abs(door.width - 0.9) < 1e-12 and abs(door.height - 2.05) < 1e-12
    x, y, th = mp.door_start(door, vol, distance=1.0)
    np.testing.assert_allclose([x, y], [5.0, 1.45], atol=1e-6)  # outside the bedroom, in the hallway
    assert abs(abs(th) - np.pi) < 1e-6  # facing −x, into the bedroom


def test_build_tasks_and_core_format_round_trip(tmp_path):
    from mdjax.tasks import read_tasks, write_tasks

    h = mp.read_house(write_house(tmp_path, house_lines()))
    verts = np.array([[0, 0, 0.05], [4, 0, 0.05], [4, 3, 0.05], [0, 3, 0.05]], np.float32)
    mesh = mp.RegionMesh(vertices=verts, faces=np.array([[0, 1, 2], [0, 2, 3]]),
                         segment_ids=np.zeros(2, np.int32), object_ids=np.zeros(2, np.int32),
                         category_ids=np.array([4, 26], np.int32), vertex_properties={})
    tasks, clouds = mp.build_tasks(h, {0: mesh}, points_per_region=500, seed=3)
    # Region 0 is a bedroom with a bed and a refrigerator; region 1 (hallway) is out of scope.
    assert [(t.task_id, t.room, t.object) for t in tasks] == [("house 1_r0_o0", "bedroom", "bed"),
                                                              ("house 1_r0_o1", "bedroom", "refrigerator")]
    np.testing.assert_allclose(tasks[0].gt_boxes, [[1.0, 0.7, 0.0, 3.0, 2.3, 0.6]], rtol=1e-6)
    np.testing.assert_allclose(tasks[1].gt_boxes, [[3.02, 2.0, 0.0, 3.98, 3.0, 1.8]], rtol=1e-6)
    (cloud,) = clouds.values()
    assert set(np.unique(cloud[:, 3]).astype(int)) == {V.floor, V.label_of("bed")}
    out = tmp_path / "out"
    for rel, pts in clouds.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        np.save(out / rel, pts)
    write_tasks(out / "tasks.jsonl", tasks)
    back = read_tasks(out / "tasks.jsonl")
    assert [t.task_id for t in back] == [t.task_id for t in tasks]
    np.testing.assert_array_equal(back[0].gt_points, cloud)
    np.testing.assert_allclose(back[1].start, tasks[1].start)


def test_cli_tasks_writes_core_tasks_and_oracle_worlds(tmp_path):
    import typer
    from typer.testing import CliRunner

    from mdjax.cli_matterport import register
    from mdjax.io import load_worlds
    from mdjax.tasks import read_tasks

    app, eval_app = typer.Typer(), typer.Typer()
    register(app, eval_app)
    house = write_house(tmp_path, house_lines(), name="17DRP5sb8fy.house")
    (tmp_path / "ply").mkdir()
    verts = np.array([[0, 0, 0.05], [4, 0, 0.05], [4, 3, 0.05], [0, 3, 0.05], [1, 1, 0.6], [3, 1, 0.6],
                      [3, 2, 0.6]], np.float32)
    mp.write_ply(tmp_path / "ply" / "region0.ply",
                 mp.RegionMesh(vertices=verts, faces=np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]]),
                               segment_ids=np.zeros(3, np.int32), object_ids=np.array([-1, -1, 0], np.int32),
                               category_ids=np.array([4, 4, 26], np.int32), vertex_properties={}))
    out = tmp_path / "bench" / "tasks.jsonl"
    res = CliRunner().invoke(app, ["matterport", "tasks", "--house", str(house), "--ply", str(tmp_path / "ply"),
                                   "--out", str(out), "--worlds", str(tmp_path / "bench" / "gt.npz"),
                                   "--points", "300", "--no-progress"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["tasks"] == 2 and summary["label_agreement"]["category"] == 1.0
    tasks = read_tasks(out)
    assert [t.object for t in tasks] == ["bed", "refrigerator"]
    w, ids, _ = load_worlds(tmp_path / "bench" / "gt.npz")
    assert ids == [t.task_id for t in tasks] and w.points.shape == (2, 1, 300, 4)
    np.testing.assert_array_equal(np.asarray(w.points)[0, 0], tasks[0].gt_points)
    bed = tasks[0].gt_points[:, 3] == V.label_of("bed")
    np.testing.assert_allclose(tasks[0].gt_points[bed, 2], 0.6, rtol=1e-6)
    res = CliRunner().invoke(app, ["matterport", "info", "--house", str(house)])
    assert json.loads(res.output)["rooms"] == {"bedroom": 1}
    bad = write_house(tmp_path, house_lines()[:-1], name="bad.house")
    res = CliRunner().invoke(app, ["matterport", "tasks", "--house", str(bad), "--out", str(out)])
    assert res.exit_code == 2 and "truncated" in res.output


def test_non_finite_value_and_region_without_surfaces(tmp_path):
    bad = house_lines()
    bad[2] = bad[2].replace(" 3.0 1.5 0.0 ", " 3.0 nan 0.0 ")
    _err(tmp_path, bad, "line 3", "'py'", "finite")
    # Region 1 loses its surface (and vertices): the volume falls back to the bbox footprint.
    lines = house_lines(counts={"surfaces": 1, "vertices": 4})
    lines = [ln for ln in lines if not ln.startswith("S 1 ") and not (ln.startswith("V ") and int(ln.split()[2]) == 1)]
    h = mp.read_house(write_house(tmp_path, lines))
    vol = mp.region_volume(h, 1)
    assert sorted(map(tuple, vol.polygon.tolist())) == [(4, 0), (4, 3), (6, 0), (6, 3)]
    np.testing.assert_allclose(vol.z, [0.05, 0.05 + 2.4], rtol=1e-6)  # bbox zlo, then + the region height


@needs_tsv
def test_fsegs_semseg_label_faces_through_raw_names(tmp_path):
    (tmp_path / "region0.fsegs.json").write_text(json.dumps({"sceneId": "x", "segIndices": [5, 5, 9, 12, 7]}))
    (tmp_path / "region0.semseg.json").write_text(json.dumps({"segGroups": [
        {"id": 0, "objectId": 0, "label": "microwave", "segments": [5]},
        {"id": 1, "objectId": 1, "label": "fridge", "segments": [9, 12]},
        {"id": 2, "objectId": 2, "label": "no such label", "segments": [7]}]}))
    seg = mp.read_fsegs(tmp_path / "region0.fsegs.json")
    groups = mp.read_semseg(tmp_path / "region0.semseg.json")
    assert seg.tolist() == [5, 5, 9, 12, 7] and [g.segments for g in groups] == [(5,), (9, 12), (7,)]
    lab = mp.face_labels_from_semseg(seg, groups, mp.load_category_mapping(TSV))
    assert [V.name_of(x) for x in lab] == ["microwave", "microwave", "refrigerator", "refrigerator", "other"]
    (tmp_path / "bad.json").write_text(json.dumps({"segIndices": [1, "x"]}))
    with pytest.raises(ValueError, match=r"bad\.json: field 'segIndices\[1\]': expected an integer"):
        mp.read_fsegs(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text('{"segGroups": [\n{"label": "bed"}]}')
    with pytest.raises(ValueError, match=r"bad\.json: field 'segGroups\[0\]'"):
        mp.read_semseg(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text('{"segGroups": [\n{"label": }]}')
    with pytest.raises(ValueError, match=r"bad\.json: line 2: invalid JSON"):
        mp.read_semseg(tmp_path / "bad.json")


def test_exterior_cam(tmp_path):
    p = tmp_path / "exterior.cam"
    p.write_text("1 2 10  0 0 -1  0 1 0  0.5 0.4 1\n-3 4 8  0.6 0 -0.8  0 1 0  0.7 0.6 1\n")
    np.testing.assert_array_equal(mp.read_cam(p), [[1, 2, 10, 0, 0, -1, 0, 1, 0, 0.5, 0.4],
                                                   [-3, 4, 8, 0.6, 0, -0.8, 0, 1, 0, 0.7, 0.6]])
    p.write_text("1 2 10  0 0 -1  0 1 0  0.5 0.4\n")
    with pytest.raises(ValueError, match=r"exterior\.cam: line 1: .*expected 12 numbers, got 11"):
        mp.read_cam(p)


def test_clip_volume_keeps_the_half_plane_side():
    from mdjax.tasks import SearchVolume

    vol = SearchVolume.parse({"polygon": [[0, 0], [4, 0], [4, 3], [0, 3]], "z": [0, 2.5]})
    cut = mp.clip_volume(vol, [1.0, 0.0], [1.0, 1.0])  # keep x + y >= 1
    rng = np.random.default_rng(0)
    q = rng.uniform([0, 0], [4, 3], size=(20000, 2))
    from matplotlib.path import Path as MPath

    inside = MPath(cut.polygon).contains_points(q)
    np.testing.assert_array_equal(inside[np.abs(q.sum(1) - 1) > 1e-3], (q.sum(1) >= 1)[np.abs(q.sum(1) - 1) > 1e-3])
    np.testing.assert_array_equal(cut.z, vol.z)
    with pytest.raises(ValueError, match="clip_volume"):
        mp.clip_volume(vol, [10.0, 0.0], [1.0, 0.0])


def test_face_label_conventions_and_their_agreement(tmp_path):
    h = mp.read_house(write_house(tmp_path, house_lines()))
    m = planted_mesh()  # category ids are tsv indices: the tsv reading agrees with the objects, the C-index one not
    np.testing.assert_array_equal(mp.face_labels(m, house=h, source="house_category"), [0, 0, 0])
    agree = mp.label_agreement(m, h)
    assert agree == {"category": 1.0, "house_category": 0.0}
    m2 = dataclasses.replace(m, category_ids=np.array([0, 1, 2], np.int32))  # ids as C indices
    assert mp.label_agreement(m2, h) == {"category": 0.0, "house_category": 1.0}
    with pytest.raises(ValueError, match="face_labels.source"):
        mp.face_labels(m, source="nope")


def test_several_instances_of_a_class_share_their_boxes(tmp_path):
    lines = house_lines(counts={"objects": 4})
    extra = fmt("O", 3, 0, 0, 0.8, 2.5, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5, 0.4, 0.3, *Z8)
    k = max(i for i, ln in enumerate(lines) if ln.startswith("O "))
    lines.insert(k + 1, extra)
    h = mp.read_house(write_house(tmp_path, lines))
    tasks, clouds = mp.build_tasks(h, {})
    beds = [t for t in tasks if t.object == "bed"]
    assert [t.task_id for t in beds] == ["house 1_r0_o0", "house 1_r0_o3"] and clouds == {}
    b0, b3 = [1.0, 0.7, 0.0, 3.0, 2.3, 0.6], [0.3, 2.1, 0.0, 1.3, 2.9, 0.6]
    np.testing.assert_allclose(beds[0].gt_boxes, [b0, b3], rtol=1e-6)
    np.testing.assert_allclose(beds[1].gt_boxes, [b3, b0], rtol=1e-6)
    assert beds[0].gt_points is None and beds[0].start is not None


# --- segment ids, object ids, image poses (public conventions) ---------------------

def _house_with_region_ids(tmp_path):
    """E ids as habitat-sim documents them: region * 1e6 + id within the region."""
    lines = house_lines(counts={"segments": 3})
    k = max(i for i, ln in enumerate(lines) if ln.startswith("E "))
    lines.insert(k + 1, fmt("E", 2, 2, 1_000_005, 0.7, 5.0, 1.0, 0.5, 4.8, 0.5, 0.0, 5.2, 1.5, 1.0, *Z5))
    return mp.read_house(write_house(tmp_path, lines))


def test_segment_ids_encode_the_region(tmp_path):
    h = _house_with_region_ids(tmp_path)
    assert [(s.region_of_id, s.local_id) for s in h.segments] == [(0, 17), (0, 18), (1, 5)]
    assert h.segment_objects == {17: 0, 18: 1, 1_000_005: 2}
    m = planted_mesh()  # region 0: local id == house id; faces 17, 18, 19 (19 has no E record)
    obj, conv = mp.face_objects(m, h, region=0)
    assert conv == "house" and obj.tolist() == [0, 1, -1]
    # a region-1 mesh whose material ids are local (5) resolves only through region * 1e6 + id
    m1 = dataclasses.replace(m, segment_ids=np.array([5, 5, -1], np.int32), object_ids=np.array([7, 7, -1], np.int32))
    obj, conv = mp.face_objects(m1, h, region=1)
    assert conv == "region" and obj.tolist() == [2, 2, -1]
    assert mp.face_objects(m1, h, region=1, convention="house")[0].tolist() == [-1, -1, -1]
    # the same mesh with house ids resolves under "house"
    m2 = dataclasses.replace(m1, segment_ids=np.array([1_000_005, 1_000_005, -1], np.int32))
    obj, conv = mp.face_objects(m2, h, region=1)
    assert conv == "house" and obj.tolist() == [2, 2, -1]
    # labels through the segment route: object 2 is a kitchen cabinet
    assert [V.name_of(x) for x in mp.face_labels(m1, house=h, source="segment", region=1)] == \
        ["cabinet", "cabinet", "other"]
    # the per-face object id (7) is not the house object index (2): agreement 0, fully resolved area
    ag = mp.object_id_agreement(m1, h, region=1)
    assert ag["convention"] == "region" and ag["object_id_equal"] == 0.0
    np.testing.assert_allclose(ag["resolved"], 1.5 / 2.5)
    ag0 = mp.object_id_agreement(m, h, region=0)  # planted object ids 0, 1 equal the E objects
    assert ag0["object_id_equal"] == 1.0
    with pytest.raises(ValueError, match="face_objects.convention"):
        mp.face_objects(m, h, convention="x")
    with pytest.raises(ValueError, match="face_objects.region"):
        mp.face_objects(m, h, convention="region")


def test_habitat_vertex_layout_ply(tmp_path):
    """The region/house PLY layout habitat-sim reads byte by byte (Mp3dInstanceMeshData::loadMp3dPLY):
    x y z nx ny nz tu tv (float), red green blue (uchar); faces: uchar 3, 3 int, material_id, segment_id,
    category_id (int)."""
    m = planted_mesh()
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(m.vertices)}",
            *[f"property float {n}" for n in ("x", "y", "z", "nx", "ny", "nz", "tu", "tv")],
            "property uchar red", "property uchar green", "property uchar blue",
            f"element face {len(m.faces)}", "property list uchar int vertex_indices", "property int material_id",
            "property int segment_id", "property int category_id", "end_header"]
    body = bytearray()
    for i, p in enumerate(m.vertices):  # written with struct, one field at a time, as habitat reads them
        import struct
        body += struct.pack("<8f", *p, 0.0, 0.0, 1.0, 0.5, 0.25) + struct.pack("<3B", i, 2 * i, 3 * i)
    for f, a, b, c in zip(m.faces, m.segment_ids, m.object_ids, m.category_ids):
        body += struct.pack("<B3i3i", 3, *map(int, f), int(a), int(b), int(c))
    p = tmp_path / "region0.ply"
    p.write_bytes(("\n".join(head) + "\n").encode() + bytes(body))
    got = mp.read_ply(p)
    np.testing.assert_array_equal(got.vertices, m.vertices)
    np.testing.assert_array_equal(got.faces, m.faces)
    assert got.segment_ids.tolist() == [17, 18, 19] and got.object_ids.tolist() == [0, 1, -1]
    assert got.category_ids.tolist() == [26, 87, 126]
    np.testing.assert_array_equal(got.vertex_properties["green"], [0, 2, 4, 6, 8, 10])
    np.testing.assert_allclose(got.vertex_properties["tu"], 0.5)


def test_image_record_is_world_to_camera(tmp_path):
    """I records hold extrinsics (world→camera); camera_to_world inverts them (mpview, data_organization.md)."""
    yaw = 0.7
    c, s = np.cos(yaw), np.sin(yaw)
    # an OpenGL camera looking horizontally along (c, s, 0), up +z, at (5.1, 1.2, 1.5)
    look, up = np.array([c, s, 0.0]), np.array([0.0, 0.0, 1.0])
    R = np.stack([np.cross(look, up), up, -look], axis=1)  # columns: camera x, y, z in world
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [5.1, 1.2, 1.5]
    ext = np.linalg.inv(T)
    lines = house_lines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("I "))
    lines[k] = fmt("I", 0, 0, "0f37bd0737e349de9d536263a4bdd60d", 1, 2, *map(float, ext.ravel()), *INTR, 1280, 1024,
                   5.1, 1.2, 1.5, *Z5)
    img = mp.read_house(write_house(tmp_path, lines)).images[0]
    np.testing.assert_allclose(img.camera_to_world, T, atol=1e-9)
    np.testing.assert_allclose(img.camera_to_world[:3, 3], img.position, atol=1e-9)  # eye = the record's position
    np.testing.assert_allclose(img.camera_to_world[:3, :3] @ [0, 0, -1], look, atol=1e-9)
    # in OpenCV axes a point 2 m ahead projects onto the principal point
    cv = mp.gl_to_cv(img.camera_to_world)
    p_cam = np.linalg.inv(cv) @ np.r_[T[:3, 3] + 2 * look, 1.0]
    K = img.intrinsics
    uv = (K @ p_cam[:3])[:2] / p_cam[2]
    np.testing.assert_allclose(uv, [K[0, 2], K[1, 2]], atol=1e-9)
