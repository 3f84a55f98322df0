"""Matterport3D region meshes (``region_segmentations/region<k>.ply``).

Binary (or ASCII) PLY triangle meshes with, per face, the usual
``vertex_indices`` list and three integer ids. Their names differ between the
documentation and the files: ``data_organization.md`` calls them
``face_material`` (segment id, = the ``.house`` ``E`` record's ``id``),
``face_segment`` (object instance id) and ``face_category`` (raw category id,
the ``index`` column of ``category_mapping.tsv``); the released files name
them ``material_id``, ``segment_id`` and ``category_id``. Both spellings are
read. Every error is a ``ValueError`` naming the file (and the header line or
the element) at fault.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FACE_IDS = {"segment": ("material_id", "face_material"), "object": ("segment_id", "face_segment"),
             "category": ("category_id", "face_category")}


@dataclasses.dataclass(frozen=True)
class RegionMesh:
    """A triangle mesh with per-face ids.

    Attributes:
      vertices: f32[V 3] positions in metres (house frame, z up).
      faces: i64[F 3] vertex indices.
      segment_ids: i32[F] segment id (``material_id``), -1 when absent.
      object_ids: i32[F] object instance id (``segment_id``), -1 when absent.
      category_ids: i32[F] raw category id (``category_id``), -1 when absent.
      vertex_properties: every vertex property by name (e.g. ``nx``, ``red``).
      path: the file read.
    """

    vertices: np.ndarray
    faces: np.ndarray
    segment_ids: np.ndarray
    object_ids: np.ndarray
    category_ids: np.ndarray
    vertex_properties: dict
    path: str = ""

    def face_areas(self) -> np.ndarray:
        """f64[F] triangle areas in m²."""
        t = self.vertices.astype(np.float64)[self.faces]
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=-1)


def _parse_header(path: Path, raw: bytes):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: line 1: expected a PLY header ('ply' … 'end_header'), "
                         f"got {raw[:16]!r}")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise ValueError(f"{path}: header: expected a newline after 'end_header', got end of file")
    text = raw[:nl].decode("ascii", errors="replace").replace("\r", "")
    fmt, elements = None, []
    for lineno, line in enumerate(text.split("\n"), 1):
        t = line.split()
        if not t or t[0] in ("ply", "comment", "obj_info", "end_header"):
            continue
        if t[0] == "format":
            if len(t) != 3 or t[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ValueError(f"{path}: line {lineno}: format: expected ascii|binary_little_endian|"
                                 f"binary_big_endian 1.0, got {line!r}")
            fmt = t[1]
        elif t[0] == "element":
            if len(t) != 3 or not t[2].isdigit():
                raise ValueError(f"{path}: line {lineno}: element: expected 'element NAME COUNT', got {line!r}")
            elements.append({"name": t[1], "count": int(t[2]), "props": []})
        elif t[0] == "property":
            if not elements:
                raise ValueError(f"{path}: line {lineno}: property before any element")
            if len(t) == 5 and t[1] == "list":
                if t[2] not in _TYPES or t[3] not in _TYPES:
                    raise ValueError(f"{path}: line {lineno}: property list: unknown type in {line!r}")
                elements[-1]["props"].append((t[4], "list", _TYPES[t[2]], _TYPES[t[3]]))
            elif len(t) == 3 and t[1] in _TYPES:
                elements[-1]["props"].append((t[2], "scalar", _TYPES[t[1]], None))
            else:
                raise ValueError(f"{path}: line {lineno}: property: expected 'property TYPE NAME' or "
                                 f"'property list TYPE TYPE NAME', got {line!r}")
        else:
            raise ValueError(f"{path}: line {lineno}: unknown header keyword {t[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: header: expected a 'format' line, got none")
    return fmt, elements, nl + 1


def _read_binary(path, buf, offset, fmt, elements):
    order = "<" if fmt == "binary_little_endian" else ">"
    data = {}
    for el in elements:
        props, n = el["props"], el["count"]
        lists = [p for p in props if p[1] == "list"]
        if not lists:
            dt = np.dtype([(p[0], order + p[2]) for p in props])
        else:
            # Triangle meshes: every list holds 3 entries, so rows have a fixed size.
            fields = []
            for p in props:
                if p[1] == "list":
                    fields += [(p[0] + "#n", order + p[2]), (p[0], order + p[3], (3,))]
                else:
                    fields.append((p[0], order + p[2]))
            dt = np.dtype(fields)
        need = dt.itemsize * n
        if offset + need > len(buf):
            raise ValueError(f"{path}: element {el['name']!r}: truncated file: expected {n} rows "
                             f"({need} bytes), got {max(len(buf) - offset, 0)} bytes")
        arr = np.frombuffer(buf, dtype=dt, count=n, offset=offset)
        for p in lists:
            counts = arr[p[0] + "#n"]
            if n and (counts != 3).any():
                k = int(np.argmax(counts != 3))
                raise ValueError(f"{path}: element {el['name']!r} row {k}: property {p[0]!r}: expected 3 "
                                 f"indices (a triangle), got {int(counts[k])}")
        data[el["name"]] = {p[0]: np.array(arr[p[0]]) for p in props}
        offset += need
    if offset != len(buf):
        raise ValueError(f"{path}: body: expected {offset} bytes after the header, got {len(buf)} "
                         f"(wrong element counts?)")
    return data


def _read_ascii(path, buf, offset, elements):
    rows = buf[offset:].decode("ascii", errors="replace").split("\n")
    rows = [r.split() for r in rows if r.strip()]
    data, k = {}, 0
    for el in elements:
        n, props = el["count"], el["props"]
        if k + n > len(rows):
            raise ValueError(f"{path}: element {el['name']!r}: truncated file: expected {n} rows, "
                             f"got {len(rows) - k}")
        cols = {p[0]: [] for p in props}
        for r in range(n):
            toks, j = rows[k + r], 0
            try:
                for p in props:
                    if p[1] == "list":
                        m = int(toks[j])
                        if m != 3:
                            raise ValueError(f"{path}: element {el['name']!r} row {r}: property {p[0]!r}: "
                                             f"expected 3 indices (a triangle), got {m}")
                        cols[p[0]].append([int(x) for x in toks[j + 1:j + 4]])
                        j += 4
                    else:
                        cols[p[0]].append(float(toks[j]))
                        j += 1
            except (IndexError, ValueError) as e:
                if str(e).startswith(str(path)):
                    raise
                raise ValueError(f"{path}: element {el['name']!r} row {r}: expected {len(props)} properties, "
                                 f"got {' '.join(toks)!r}") from None
        data[el["name"]] = {p[0]: np.asarray(cols[p[0]], np.float64 if p[2][0] == "f" else np.int64)
                            for p in props}
        k += n
    return data


def read_ply(path: str | os.PathLike) -> RegionMesh:
    """Reads a Matterport region ``.ply`` (binary little/big endian or ASCII triangles).

    Returns:
      :class:`RegionMesh`; face ids missing from the file are -1.

    Raises:
      ValueError: naming the file and the header line or element for a bad
        header, a missing ``vertex``/``face`` element or property, a non-triangle
        face, a truncated body, or face indices out of range.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"ply: expected an existing .ply file, got {path}")
    buf = path.read_bytes()
    fmt, elements, offset = _parse_header(path, buf)
    data = (_read_ascii(path, buf, offset, elements) if fmt == "ascii"
            else _read_binary(path, buf, offset, fmt, elements))
    for name in ("vertex", "face"):
        if name not in data:
            raise ValueError(f"{path}: header: expected an element {name!r}, got {[e['name'] for e in elements]}")
    v = data["vertex"]
    for c in "xyz":
        if c not in v:
            raise ValueError(f"{path}: element 'vertex': expected property {c!r}, got {sorted(v)}")
    f = data["face"]
    key = "vertex_indices" if "vertex_indices" in f else "vertex_index" if "vertex_index" in f else None
    if key is None:
        raise ValueError(f"{path}: element 'face': expected property 'vertex_indices', got {sorted(f)}")
    vertices = np.stack([v["x"], v["y"], v["z"]], axis=-1).astype(np.float32)
    faces = np.asarray(f[key], np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        k = int(np.argmax((faces < 0).any(1) | (faces >= len(vertices)).any(1)))
        raise ValueError(f"{path}: element 'face' row {k}: property {key!r}: expected indices in "
                         f"0..{len(vertices) - 1}, got {faces[k].tolist()}")
    ids = {}
    for what, names in _FACE_IDS.items():
        got = next((f[n] for n in names if n in f), None)
        ids[what] = (np.full(len(faces), -1, np.int32) if got is None else np.asarray(got).astype(np.int32))
    return RegionMesh(vertices=vertices, faces=faces, segment_ids=ids["segment"], object_ids=ids["object"],
                      category_ids=ids["category"], vertex_properties=dict(v), path=str(path))


def write_ply(path: str | os.PathLike, mesh: RegionMesh) -> None:
    """Writes a binary little-endian PLY with Matterport's face property names (atomic)."""
    from mdjax.io import atomic_path

    nv, nf = len(mesh.vertices), len(mesh.faces)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n"
              f"property int material_id\nproperty int segment_id\nproperty int category_id\nend_header\n")
    fdt = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("m", "<i4"), ("s", "<i4"), ("c", "<i4")])
    rows = np.zeros(nf, fdt)
    rows["n"], rows["v"] = 3, mesh.faces
    rows["m"], rows["s"], rows["c"] = mesh.segment_ids, mesh.object_ids, mesh.category_ids
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.asarray(mesh.vertices, "<f4").tobytes())
        fh.write(rows.tobytes())
