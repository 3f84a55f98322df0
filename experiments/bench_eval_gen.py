"""Benchmark of ``mdjax eval gen`` at its default settings on a workload built from real SUN RGB-D scans.

The issue: "``mdjax eval gen`` default settings, 42 tasks × 24 worlds × M = 10 111 of real scans with
real GT clouds: today ~4.5 min, wanted ≤ 30 s, results unchanged". This script builds that workload
deterministically from ``../shared/data`` (never copied into the repository), writes it to a temporary
directory in the formats ``mdjax eval gen`` reads, and times the real command-line path.

**Workload** (:func:`build_workload`). Frames: the four SUN RGB-D bedroom scans
``sunrgbd/lidar/00000{1..4}.npz`` (labels ``sunrgbd/label/*.txt``) and the demo frame
``sunrgbd_demo/000017.bin`` (boxes in ``sunrgbd_000017_infos.pkl``), all in the upright frame
(x right, y forward, z up). Every 3D box is oriented (centre, full sizes, yaw; the label files'
``[c, 2L, 2W, 2H, atan2(oy, ox)]``, the pickle's ``[x, y, z, dx, dy, dz, yaw]``); its class is mapped into
the default vocabulary by :data:`CLASS_MAP` (bed → bed, night_stand / dresser → cabinet, ottoman →
chair, …; lamp and dresser_mirror have no vocabulary class and stay background).

* Labels of the scan points: the vocabulary label of the smallest (by volume) mapped oriented box
  containing the point; else ``floor`` when within :data:`FLOOR_BAND` of the frame's floor height
  (the densest 1 cm z bin among the points at most 0.25 m above the 1st z percentile); else ``other``.
* Tasks: one per mapped object of the five frames (14 objects), cycled with a new seed per cycle
  until ``--tasks`` (42 = 3 cycles). ``gt_boxes``: the object's AABB first (the task's instance),
  then the AABBs of the frame's other boxes of the same class; ``room`` bedroom; ``context`` =
  frame and cycle; ``search_volume`` = the scan's xy bounding rectangle, z from 0.1 m below the floor
  to the 99th z percentile (so the coverage metrics run, as they do on SynthDoor tasks).
* GT cloud per (frame, cycle): ``--points`` scan points drawn without replacement, labelled as above
  (shared by the tasks of that frame and cycle, ``gt/<frame>_c<cycle>.npy``).
* Worlds, per task ``--worlds`` samples: per mapped box, with probability :data:`DROP_BOX_P` all its
  points are dropped, else a uniform fraction in [0, :data:`DROP_FRAC_MAX`] of them; then ``--points``
  of the kept points drawn without replacement, rotated about the scan centroid by a yaw of
  N(0, :data:`YAW_SD`), shifted by N(0, :data:`SHIFT_SD`) (z: a third of it) and jittered per point by
  N(0, :data:`JITTER_SD`); labels travel with the points. No ``visible`` cloud (fusion is a no-op).

**Timing** (:func:`time_eval_gen`). ``mdjax eval gen --tasks T --worlds W --out O`` — every other
option at its default (exact Chamfer, ``diff`` form, budgets clipped to N, bootstrap 2000, …) — is
invoked in this process through typer's ``CliRunner`` (argument parsing, reading, ``evaluate_gen``,
provenance, the JSON write and the printed tables: the whole command). The first call includes every
jit compile (``eval_gen_seconds``; the one-off import of mdjax/jax is ``import_seconds``); the second,
identical call in the same process reuses the compiled kernels and the placement buffer sizes
(``eval_gen_seconds_steady``). ``--subprocess`` also times a fresh ``mdjax eval gen`` process
(interpreter start, imports and compiles included). Stage times come from wrappers around the
functions the command calls (each blocks on its device result, which the caller does anyway), and
jit compile time from ``jax.monitoring`` events, attributed to the innermost running stage. The two
reports must be identical (``reports_identical``, provenance aside); ``report_sha256`` fingerprints
the results for comparing later versions.

    python experiments/bench_eval_gen.py [--tasks 42 --worlds 24 --points 10111] [--seed 0]
        [--repeats 2] [--subprocess] [--keep DIR] [--json PATH]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import hashlib
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"

#: SUN RGB-D class -> default-vocabulary class (None: no vocabulary class, the points stay background).
CLASS_MAP = {"bed": "bed", "night_stand": "cabinet", "dresser": "cabinet", "ottoman": "chair", "chair": "chair",
             "table": "table", "desk": "table", "bookshelf": "shelf", "lamp": None, "dresser_mirror": None,
             "sofa": None, "toilet": None, "bathtub": None}
#: the demo pickle's label order (data README)
DEMO_CLASSES = ("bed", "table", "sofa", "chair", "toilet", "desk", "dresser", "night_stand", "bookshelf", "bathtub")
FRAMES = ("000001", "000002", "000003", "000004")
DEMO_FRAME = "000017"
FLOOR_BAND = 0.05      # m: background points this close to the floor height are floor
DROP_BOX_P = 0.25      # per sample and box: all its points dropped
DROP_FRAC_MAX = 0.5    # otherwise this fraction at most of its points dropped
YAW_SD = np.deg2rad(1.0)
SHIFT_SD = 0.03        # m
JITTER_SD = 0.005      # m
TARGET_SECONDS = 30.0


# -- the real frames ------------------------------------------------------------------------------


def data_missing(data: Path = DATA) -> str | None:
    """The first missing input path (as a message), or None when the data is there."""
    need = [data / "sunrgbd" / "lidar" / f"{f}.npz" for f in FRAMES]
    need += [data / "sunrgbd" / "label" / f"{f}.txt" for f in FRAMES]
    need += [data / "sunrgbd_demo" / f"{DEMO_FRAME}.bin", data / "sunrgbd_demo" / f"sunrgbd_{DEMO_FRAME}_infos.pkl"]
    for p in need:
        if not p.is_file():
            return f"real data not found: {p} (see ../shared/data/README.md)"
    return None


def parse_label_line(line: str) -> tuple[str, np.ndarray, np.ndarray, float]:
    """``(class, centre f64[3], full sizes f64[3] (along yaw, across, up), yaw)`` of one label-file line
    ``class x y w h cx cy cz W L H ox oy`` (data README: the 2L extent lies along (ox, oy))."""
    f = line.split()
    v = [float(x) for x in f[1:13]]
    centre = np.array(v[4:7])
    half_w, half_l, half_h = v[7:10]
    return f[0], centre, 2.0 * np.array([half_l, half_w, half_h]), float(np.arctan2(v[11], v[10]))


def in_box(xyz: np.ndarray, centre, size, yaw) -> np.ndarray:
    """bool[P]: the points inside the oriented box (``size[0]`` along the heading ``yaw``)."""
    d = np.asarray(xyz, np.float64) - centre
    c, s = np.cos(yaw), np.sin(yaw)
    u = d[:, 0] * c + d[:, 1] * s
    v = -d[:, 0] * s + d[:, 1] * c
    return (np.abs(u) <= size[0] / 2) & (np.abs(v) <= size[1] / 2) & (np.abs(d[:, 2]) <= size[2] / 2)


def box_aabb(centre, size, yaw) -> np.ndarray:
    """f64[6] ``[xmin, ymin, zmin, xmax, ymax, zmax]`` of the oriented box."""
    c, s = np.cos(yaw), np.sin(yaw)
    hx = 0.5 * (abs(c) * size[0] + abs(s) * size[1])
    hy = 0.5 * (abs(s) * size[0] + abs(c) * size[1])
    h = np.array([hx, hy, 0.5 * size[2]])
    return np.concatenate([centre - h, centre + h])


def floor_height(z: np.ndarray) -> float:
    """The densest 1 cm bin of z among the points at most 0.25 m above the 1st percentile (its centre)."""
    lo = float(np.percentile(z, 1))
    counts, edges = np.histogram(z, bins=25, range=(lo, lo + 0.25))
    i = int(np.argmax(counts))
    return float(0.5 * (edges[i] + edges[i + 1]))


def load_frames(data: Path = DATA) -> list[dict]:
    """The five frames: ``{"name", "xyz" f32[P 3], "boxes": [{"cls", "object", "centre", "size", "yaw"}],
    "floor_z"}`` (``object`` = the vocabulary class or None)."""
    frames = []
    for f in FRAMES:
        xyz = np.load(data / "sunrgbd" / "lidar" / f"{f}.npz")["pc"][:, :3].astype(np.float32)
        boxes = []
        for line in (data / "sunrgbd" / "label" / f"{f}.txt").read_text().splitlines():
            if line.strip():
                cls, centre, size, yaw = parse_label_line(line)
                boxes.append({"cls": cls, "centre": centre, "size": size, "yaw": yaw})
        frames.append({"name": f"sunrgbd{f}", "xyz": xyz, "boxes": boxes})
    demo = data / "sunrgbd_demo"
    xyz = np.fromfile(demo / f"{DEMO_FRAME}.bin", np.float32).reshape(-1, 6)[:, :3].copy()
    with open(demo / f"sunrgbd_{DEMO_FRAME}_infos.pkl", "rb") as fh:
        info = pickle.load(fh)
    boxes = []
    for ins in info["data_list"][0]["instances"]:
        b = np.asarray(ins["bbox_3d"], np.float64)
        boxes.append({"cls": DEMO_CLASSES[int(ins["bbox_label_3d"])], "centre": b[:3], "size": b[3:6],
                      "yaw": float(b[6])})
    frames.append({"name": f"sunrgbd_demo{DEMO_FRAME}", "xyz": xyz, "boxes": boxes})
    for fr in frames:
        for b in fr["boxes"]:
            b["object"] = CLASS_MAP.get(b["cls"])
        fr["floor_z"] = floor_height(fr["xyz"][:, 2])
    return frames


def label_points(xyz: np.ndarray, boxes: list[dict], floor_z: float, vocab=None) -> np.ndarray:
    """f32[P] labels: the smallest containing mapped box's class, else floor (within FLOOR_BAND of
    ``floor_z``), else other."""
    from mdjax.vocab import DEFAULT_VOCAB

    vocab = vocab or DEFAULT_VOCAB
    lab = np.full(xyz.shape[0], vocab.other, np.int32)
    boxed = np.zeros(xyz.shape[0], bool)
    mapped = [b for b in boxes if b["object"] is not None]
    # largest first, so that the smallest containing box is written last (stable for equal volumes)
    for b in sorted(mapped, key=lambda b: -float(np.prod(b["size"]))):
        inside = in_box(xyz, b["centre"], b["size"], b["yaw"])
        lab[inside] = vocab.label_of(b["object"])
        boxed |= inside
    lab[~boxed & (np.abs(xyz[:, 2] - floor_z) <= FLOOR_BAND)] = vocab.floor
    return lab.astype(np.float32)


# -- the workload ---------------------------------------------------------------------------------


def _rect(xy: np.ndarray) -> list[list[float]]:
    lo, hi = xy.min(0), xy.max(0)
    return [[float(lo[0]), float(lo[1])], [float(hi[0]), float(lo[1])], [float(hi[0]), float(hi[1])],
            [float(lo[0]), float(hi[1])]]


def _world(rng, xyz, lab, box_rows, m):
    """One perturbed sample ``f32[m 4]`` of a scan (see the module docstring)."""
    keep = np.ones(xyz.shape[0], bool)
    for rows in box_rows:
        if rows.size == 0:
            continue
        if rng.random() < DROP_BOX_P:
            keep[rows] = False
        else:
            k = int(round(rng.uniform(0.0, DROP_FRAC_MAX) * rows.size))
            keep[rng.choice(rows, size=k, replace=False)] = False
    idx = np.flatnonzero(keep)
    if idx.size < m:
        raise ValueError(f"--points: a sample keeps only {idx.size} scan points, fewer than M = {m}")
    idx = np.sort(rng.choice(idx, size=m, replace=False))
    p = xyz[idx].astype(np.float64)
    centroid = xyz.mean(0)
    a = rng.normal(0.0, YAW_SD)
    c, s = np.cos(a), np.sin(a)
    q = p - centroid
    p = np.c_[c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1], q[:, 2]] + centroid
    p += rng.normal(0.0, SHIFT_SD, 3) * np.array([1.0, 1.0, 1.0 / 3.0])
    p += rng.normal(0.0, JITTER_SD, p.shape)
    return np.c_[p, lab[idx]].astype(np.float32)


def build_workload(out_dir, *, tasks: int = 42, worlds: int = 24, points: int = 10111, seed: int = 0,
                   data: Path = DATA) -> dict:
    """Writes ``tasks.jsonl``, ``worlds.npz`` (points [T N M 4], task_ids) and ``gt/*.npy`` under ``out_dir``.

    Returns ``{"tasks_path", "worlds_path", "num_tasks", "num_worlds", "num_points", "objects", "frames":
    {name: {"floor_z", "num_points", "boxes"}}, "tasks": [{"task_id", "frame", "box", "cycle", "object",
    "gt_points"}], "seconds"}``.
    """
    from mdjax.io import atomic_write_text, save_worlds
    from mdjax.vocab import DEFAULT_VOCAB

    t0 = time.perf_counter()
    if tasks < 1 or worlds < 1 or points < 1:
        raise ValueError(f"tasks, worlds, points: expected positive integers, got {tasks}, {worlds}, {points}")
    out = Path(out_dir)
    (out / "gt").mkdir(parents=True, exist_ok=True)
    frames = load_frames(data)
    labels = [label_points(fr["xyz"], fr["boxes"], fr["floor_z"]) for fr in frames]
    objects = [(fi, bi) for fi, fr in enumerate(frames) for bi, b in enumerate(fr["boxes"]) if b["object"]]
    # rows of each mapped box's points (the points the per-sample drop acts on), per frame
    box_rows = [[np.flatnonzero(in_box(fr["xyz"], b["centre"], b["size"], b["yaw"])) for b in fr["boxes"]
                 if b["object"]] for fr in frames]
    gt_files: dict[tuple[int, int], str] = {}
    lines, meta = [], []
    pts = np.empty((tasks, worlds, points, 4), np.float32)
    for ti in range(tasks):
        cycle, (fi, bi) = ti // len(objects), objects[ti % len(objects)]
        fr, lab = frames[fi], labels[fi]
        if (fi, cycle) not in gt_files:
            if fr["xyz"].shape[0] < points:
                raise ValueError(f"--points: frame {fr['name']} has only {fr['xyz'].shape[0]} points")
            rng = np.random.default_rng([seed, 0, cycle, fi])
            idx = np.sort(rng.choice(fr["xyz"].shape[0], size=points, replace=False))
            rel = f"gt/{fr['name']}_c{cycle}.npy"
            np.save(out / rel, np.c_[fr["xyz"][idx], lab[idx]].astype(np.float32))
            gt_files[(fi, cycle)] = rel
        box = fr["boxes"][bi]
        same = [box_aabb(b["centre"], b["size"], b["yaw"]) for j, b in enumerate(fr["boxes"])
                if j != bi and b["object"] == box["object"]]
        tid = f"{fr['name']}_b{bi}_c{cycle}"
        z = fr["xyz"][:, 2]
        lines.append(json.dumps({
            "task_id": tid, "room": "bedroom", "object": box["object"],
            "gt_boxes": [box_aabb(box["centre"], box["size"], box["yaw"]).tolist()] + [b.tolist() for b in same],
            "gt_points": gt_files[(fi, cycle)],
            "search_volume": {"polygon": _rect(fr["xyz"][:, :2]),
                              "z": [fr["floor_z"] - 0.1, float(np.percentile(z, 99))]},
            "context": f"{fr['name']}_c{cycle}"}))
        rng = np.random.default_rng([seed, 1, ti])
        for n in range(worlds):
            pts[ti, n] = _world(rng, fr["xyz"], lab, box_rows[fi], points)
        meta.append({"task_id": tid, "frame": fr["name"], "box": bi, "cycle": cycle, "cls": box["cls"],
                     "object": box["object"], "label": DEFAULT_VOCAB.label_of(box["object"]),
                     "gt_points": gt_files[(fi, cycle)]})
    atomic_write_text(out / "tasks.jsonl", "".join(line + "\n" for line in lines))
    save_worlds(out / "worlds.npz", pts, task_ids=[m["task_id"] for m in meta])
    return {"tasks_path": str(out / "tasks.jsonl"), "worlds_path": str(out / "worlds.npz"),
            "num_tasks": tasks, "num_worlds": worlds, "num_points": points, "objects": len(objects),
            "frames": {fr["name"]: {"floor_z": fr["floor_z"], "num_points": int(fr["xyz"].shape[0]),
                                    "boxes": [f"{b['cls']}->{b['object']}" for b in fr["boxes"]]}
                       for fr in frames},
            "tasks": meta, "seconds": time.perf_counter() - t0}


# -- stage timers ---------------------------------------------------------------------------------


class Stages:
    """Wall time and jit compile time (tracing, lowering, backend compile; counted per backend compile) per
    stage, both inclusive; nested stages are recorded under ``outer/inner``."""

    def __init__(self):
        self.seconds = collections.defaultdict(float)
        self.calls = collections.Counter()
        self.compile_seconds = collections.defaultdict(float)
        self.compiles = collections.Counter()
        self.stack: list[str] = []

    def wrap(self, name, fn, *, block=False):
        import jax

        @functools.wraps(fn)
        def timed(*a, **k):
            key = "/".join(self.stack + [name])
            self.stack.append(name)
            t0 = time.perf_counter()
            try:
                out = fn(*a, **k)
                if block:
                    out = jax.block_until_ready(out)
                return out
            finally:
                self.seconds[key] += time.perf_counter() - t0
                self.calls[key] += 1
                self.stack.pop()
        return timed

    def on_event(self, event, duration, **_):
        # inclusive, like the wall times: a compile inside ``a/b`` counts for ``a/b`` and for ``a``
        if not event.startswith("/jax/core/compile/"):
            return
        keys = ["/".join(self.stack[:i]) for i in range(1, len(self.stack) + 1)] or ["(outside stages)"]
        for key in keys:
            self.compile_seconds[key] += duration
            if event.endswith("backend_compile_duration"):
                self.compiles[key] += 1

    def summary(self, total: float) -> dict:
        top = sum(v for k, v in self.seconds.items() if "/" not in k)
        rows = {k: {"seconds": v, "calls": self.calls[k], "compile_seconds": self.compile_seconds.get(k, 0.0),
                    "compiles": self.compiles.get(k, 0)} for k, v in sorted(self.seconds.items())}
        rows["other"] = {"seconds": max(total - top, 0.0), "calls": 0,
                         "compile_seconds": self.compile_seconds.get("(outside stages)", 0.0),
                         "compiles": self.compiles.get("(outside stages)", 0)}
        return rows


@contextlib.contextmanager
def instrumented():
    """Installs :class:`Stages` wrappers around what ``mdjax eval gen`` calls; restores them after."""
    from jax import monitoring

    import mdjax.bounds
    import mdjax.cli_gen
    import mdjax.generative as G
    import mdjax.io
    import mdjax.provenance
    import mdjax.report
    import mdjax.tasks

    st = Stages()
    targets = [(mdjax.tasks, "read_tasks", "read_tasks", False), (mdjax.io, "load_worlds", "load_worlds", False),
               (G, "per_sample_statistics", "per_sample_statistics", False),
               (G._Buffers, "placement", "placement", True),
               (G, "presence_chunk", "presence", True), (G, "metrics_chunk", "metrics", True),
               (G, "chamfer_chunk", "chamfer", True), (G, "summarise", "summarise", False),
               (G, "_summaries", "opr_energy", True), (G, "_semantic", "semantic", False),
               (mdjax.bounds, "cluster_bootstrap", "task_bootstrap", False),
               (mdjax.provenance, "stamp", "provenance", False), (mdjax.io, "write_json", "write_json", False),
               (mdjax.report, "gen_table", "tables", False), (mdjax.cli_gen, "interval_table", "tables", False)]
    saved = [(obj, attr, obj.__dict__[attr]) for obj, attr, _, _ in targets]
    for obj, attr, name, block in targets:
        setattr(obj, attr, st.wrap(name, obj.__dict__[attr], block=block))
    monitoring.register_event_duration_secs_listener(st.on_event)
    try:
        yield st
    finally:
        for obj, attr, fn in saved:
            setattr(obj, attr, fn)
        monitoring.unregister_event_duration_listener(st.on_event)


# -- timing the command -----------------------------------------------------------------------------


def cli_args(info: dict, out: Path) -> list[str]:
    """``eval gen`` with every option at its default."""
    return ["eval", "gen", "--tasks", info["tasks_path"], "--worlds", info["worlds_path"], "--out", str(out)]


def report_digest(path: Path) -> tuple[str, dict]:
    """sha256 of the report without its provenance (inputs' paths and the code version), and the report."""
    rep = json.loads(Path(path).read_text())
    rep.pop("provenance", None)
    return hashlib.sha256(json.dumps(rep, sort_keys=True).encode()).hexdigest(), rep


def time_eval_gen(info: dict, work: Path, *, repeats: int = 2, subprocess_run: bool = False, echo=print) -> dict:
    """Runs ``mdjax eval gen`` ``repeats`` times in this process (the first compiles) and optionally once
    as a fresh process; returns the figures (see the module docstring)."""
    res: dict = {}
    sub_digests = set()
    if subprocess_run:
        # two fresh processes on a new, empty compilation cache (the CLI's default is on): the first
        # compiles and fills it (a first-ever run), the second loads the kernels (every later run)
        exe = Path(sys.executable).with_name("mdjax")
        cache = work / "jax_cache"
        for key, label in (("eval_gen_subprocess_seconds", "fresh process, empty compilation cache"),
                           ("eval_gen_subprocess_seconds_cached", "fresh process, warm compilation cache")):
            cmd = (([str(exe)] if exe.is_file() else [sys.executable, "-m", "mdjax.cli"])
                   + ["--compile-cache", str(cache)] + cli_args(info, work / "sub.json"))
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            res[key] = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"mdjax eval gen (subprocess) exited {proc.returncode}: {proc.stderr[-2000:]}")
            sub_digests.add(report_digest(work / "sub.json")[0])
            echo(f"{label}: {res[key]:.1f} s")
        res["subprocess_sha256"] = sorted(sub_digests)[0]
    from typer.testing import CliRunner

    import jax

    from mdjax.cli import app
    runner = CliRunner()
    calls = []
    for r in range(repeats):
        out = work / f"report{r}.json"
        with instrumented() as st:
            t0 = time.perf_counter()
            result = runner.invoke(app, ["--compile-cache", "off"] + cli_args(info, out), catch_exceptions=True)
            wall = time.perf_counter() - t0
        if result.exit_code != 0:
            raise RuntimeError(f"mdjax eval gen exited {result.exit_code}: {result.output[-3000:]}"
                               ) from result.exception
        digest, rep = report_digest(out)
        top = [k for k in st.compiles if "/" not in k] + ["(outside stages)"]
        calls.append({"seconds": wall, "stages": st.summary(wall), "sha256": digest,
                      "compiles": sum(st.compiles.get(k, 0) for k in set(top)),
                      "compile_seconds": sum(st.compile_seconds.get(k, 0.0) for k in set(top))})
        echo(f"call {r + 1}/{repeats}: {wall:.1f} s ({calls[-1]['compiles']} compiles, "
             f"{calls[-1]['compile_seconds']:.1f} s compiling)")
        if r == 0:
            res["cli_output"] = result.output
            res["report"] = rep
    res["calls"] = calls
    res["eval_gen_seconds"] = calls[0]["seconds"]
    res["eval_gen_seconds_steady"] = min(c["seconds"] for c in calls[1:]) if repeats > 1 else None
    res["reports_identical"] = len({c["sha256"] for c in calls} | sub_digests) == 1
    res["report_sha256"] = calls[0]["sha256"]
    res["devices"] = [str(d) for d in jax.devices()]
    return res


def _stage_table(calls: list[dict]) -> str:
    from mdjax.report import table

    keys = list(calls[0]["stages"])
    for c in calls[1:]:
        keys += [k for k in c["stages"] if k not in keys]
    order = sorted(keys, key=lambda k: (k == "other", k))
    rows = []
    for k in order:
        row = ["  " * k.count("/") + k.rsplit("/", 1)[-1]]
        for c in calls:
            s = c["stages"].get(k)
            row += ["-", "-"] if s is None else [f"{s['seconds']:.2f}", f"{s['compiles']} / {s['compile_seconds']:.1f}"]
        rows.append(row)
    head = ["stage"]
    for i in range(len(calls)):
        name = "cold" if i == 0 else f"call {i + 1}"
        head += [f"{name} s", f"{name} compiles / s"]
    rows.append(["total"] + sum(([f"{c['seconds']:.2f}", f"{c['compiles']} / {c['compile_seconds']:.1f}"]
                                 for c in calls), []))
    return table(head, rows)


def _git_state() -> tuple[str | None, list[str] | None]:
    """``(HEAD commit, tracked paths modified in the working tree)``, or Nones without git."""
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return None, None
    return head, [line[3:] for line in dirty]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=42)
    ap.add_argument("--worlds", type=int, default=24)
    ap.add_argument("--points", type=int, default=10111)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=2, help="in-process calls (the first compiles)")
    ap.add_argument("--subprocess", action="store_true", help="also time a fresh `mdjax eval gen` process first")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--keep", type=Path, default=None, help="build the workload here and keep it (default: a "
                                                            "temporary directory, removed after)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    missing = data_missing(args.data)
    if missing:
        print(f"skipped: {missing}", file=sys.stderr)
        return None
    if args.repeats < 1:
        ap.error("--repeats: expected >= 1")
    load0 = os.getloadavg()
    git_state = _git_state()   # read before anything runs: the code measured (others commit in this repo)
    t0 = time.perf_counter()
    import jax  # noqa: F401  (the one-off imports, timed apart from the command)

    import mdjax.cli  # noqa: F401
    import_seconds = time.perf_counter() - t0
    with contextlib.ExitStack() as stack:
        work = args.keep or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench_eval_gen_")))
        info = build_workload(work, tasks=args.tasks, worlds=args.worlds, points=args.points, seed=args.seed,
                              data=args.data)
        print(f"workload: {args.tasks} tasks x {args.worlds} worlds x M = {args.points} points "
              f"({info['objects']} objects of {len(info['frames'])} frames), built in {info['seconds']:.1f} s "
              f"under {work}", file=sys.stderr)
        res = time_eval_gen(info, work, repeats=args.repeats, subprocess_run=args.subprocess,
                            echo=lambda s: print(s, file=sys.stderr))
    rep = res.pop("report")
    agg = rep["aggregate"]
    cli_output = res.pop("cli_output")
    out = {
        "command": "mdjax eval gen --tasks tasks.jsonl --worlds worlds.npz --out report.json (all defaults)",
        "eval_gen_seconds": res["eval_gen_seconds"], "eval_gen_seconds_steady": res["eval_gen_seconds_steady"],
        "eval_gen_subprocess_seconds": res.get("eval_gen_subprocess_seconds"),
        "import_seconds": import_seconds, "target_seconds": TARGET_SECONDS,
        # judged on what a user waits for: the fresh process when timed, else the cold in-process call
        "target_measure": "eval_gen_subprocess_seconds" if args.subprocess else "eval_gen_seconds",
        "meets_target": res.get("eval_gen_subprocess_seconds", res["eval_gen_seconds"]) <= TARGET_SECONDS,
        "tasks": args.tasks, "worlds": args.worlds, "points": args.points,
        "gt_points": args.points, "seed": args.seed, "build_seconds": info["seconds"],
        "chamfer": agg["chamfer"], "chamfer_min": agg["chamfer_min"], "chamfer_mode": agg["chamfer_mode"],
        "p_det": agg["p_det"], "mOPR": agg["mOPR"], "bOPR": agg["bOPR"], "K": rep["K"], "tau": rep["tau"],
        "energy": agg["energy"], "D_sem": agg["D_sem"],
        "coverage_C_K": None if agg.get("coverage") is None else agg["coverage"]["C_K"],
        "report_sha256": res["report_sha256"], "reports_identical": res["reports_identical"],
        "stages": {("cold" if i == 0 else f"call{i + 1}"): c["stages"] for i, c in enumerate(res["calls"])},
        "calls": [{k: c[k] for k in ("seconds", "compiles", "compile_seconds", "sha256")} for c in res["calls"]],
        "chunks": rep.get("run"), "devices": res["devices"], "cpu_count": os.cpu_count(),
        "loadavg_before": load0, "loadavg_after": os.getloadavg(),
        "nice": os.nice(0), "jax_compilation_cache_dir": os.environ.get("JAX_COMPILATION_CACHE_DIR"),
        "workload": {k: info[k] for k in ("objects", "frames")} | {
            "class_map": CLASS_MAP, "floor_band": FLOOR_BAND, "drop_box_p": DROP_BOX_P,
            "drop_frac_max": DROP_FRAC_MAX, "yaw_sd_rad": float(YAW_SD), "shift_sd": SHIFT_SD,
            "jitter_sd": JITTER_SD, "task_ids": [t["task_id"] for t in info["tasks"]]},
    }
    out["git_commit"], out["git_dirty_paths"] = git_state
    print(cli_output.rstrip())
    print()
    print(_stage_table(res["calls"]))
    print()
    steady = out["eval_gen_seconds_steady"]
    print(f"eval gen, {args.tasks} tasks x {args.worlds} worlds x M = {args.points} (GT {args.points} points), "
          f"defaults: {out['eval_gen_seconds']:.1f} s cold (compile included; imports {out['import_seconds']:.1f} s "
          f"more)" + (f", {steady:.1f} s steady" if steady is not None else "")
          + (f", {out['eval_gen_subprocess_seconds']:.1f} s as a fresh process" if args.subprocess else "")
          + f"; target <= {TARGET_SECONDS:g} s ({out['target_measure']}): "
          + ("met" if out["meets_target"] else "NOT met"))
    print(f"chamfer {out['chamfer']}, p_det {out['p_det']}, reports identical across calls: "
          f"{out['reports_identical']}, report sha256 {out['report_sha256'][:16]}")
    if args.json:
        from mdjax.io import write_json

        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
