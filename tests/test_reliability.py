"""Hostile inputs and runs: stale resumes, errors before compute, silent wrong results, locks, file modes."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from mdjax import validate
from mdjax.cli import app
from mdjax.example import write_example
from mdjax.io import atomic_write_text, load_worlds, save_worlds
from mdjax.runlock import RunLock, check_output_file, check_run_dir, holder_pid
from mdjax.tasks import read_tasks

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _one_line_error(result, *needles):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    err = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(err) == 1, result.output
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    d = tmp_path_factory.mktemp("example")
    write_example(d, num_tasks=2, num_worlds=2, seed=0, density=15.0)
    return d


# -- convexity -------------------------------------------------------------------------


def _star(k=5, step=2):
    return [[math.cos(math.pi / 2 + 2 * math.pi * step * i / k), math.sin(math.pi / 2 + 2 * math.pi * step * i / k)]
            for i in range(k)]


def test_pentagram_is_not_convex():
    with pytest.raises(ValueError, match="search_volume.polygon: expected a simple convex polygon"):
        validate.as_polygon(_star())
    # its convex hull (the same points in hull order) is accepted
    assert validate.as_polygon(_star(step=1)).shape == (5, 2)


@given(st.integers(4, 9), st.randoms(use_true_random=False))
def test_points_in_convex_position_are_convex_only_in_hull_order(p, rnd):
    ang = np.sort(np.array([rnd.uniform(0, 2 * math.pi) for _ in range(p)]))
    if np.min(np.diff(np.r_[ang, ang[0] + 2 * math.pi])) < 0.05:
        return  # nearly coincident vertices: tolerance territory
    pts = np.c_[np.cos(ang), np.sin(ang)] * 3.0 + 1.0
    order = list(range(p))
    rnd.shuffle(order)
    # the only simple polygon through points in convex position is the hull order (any rotation or reversal)
    rotations = [list(np.roll(range(p), s)) for s in range(p)]
    cyclic = order in rotations or order[::-1] in rotations
    if cyclic:
        assert validate.as_polygon(pts[order]).shape == (p, 2)
    else:
        with pytest.raises(ValueError, match="polygon"):
            validate.as_polygon(pts[order])


# -- coordinates and field names ---------------------------------------------------------


def test_far_finite_outlier_is_refused_with_the_bound(tmp_path):
    pts = np.zeros((1, 2, 8, 4), np.float32)
    pts[..., 3] = 1
    pts[0, 1, 3, 0] = 1e20
    save_worlds(tmp_path / "w.npz", pts, task_ids=["a"])
    with pytest.raises(ValueError, match=r"worlds.points: expected coordinates within \+-10000 m.*1e\+20 at index "
                                         r"\(0, 1, 3, 0\)"):
        load_worlds(tmp_path / "w.npz")
    # padding rows are not coordinates
    pts[0, 1, 3] = [1e20, 0, 0, -1]
    save_worlds(tmp_path / "p.npz", pts, task_ids=["a"])
    load_worlds(tmp_path / "p.npz")


def test_plain_npy_as_worlds_names_the_field(tmp_path):
    np.save(tmp_path / "w.npy", np.zeros((2, 8, 4), np.float32))
    with pytest.raises(ValueError, match="worlds: expected an .npz archive.*plain .npy"):
        load_worlds(tmp_path / "w.npy")


def _task(**kw):
    obj = {"task_id": "t0", "room": "bedroom", "object": "bed", "gt_boxes": [[0, 0, 0, 1, 1, 1]]}
    obj.update(kw)
    return obj


def _write(path, *objs):
    path.write_text("".join(json.dumps(o) + "\n" for o in objs))
    return path


@pytest.mark.parametrize("kw, needle", [
    ({"gt_points": 5}, "task 't0'.gt_points: expected a path string"),
    ({"gt_points": "../outside.npy"}, "task 't0'.gt_points: expected a path inside the tasks file's folder"),
    ({"gt_points": "/etc/passwd"}, "task 't0'.gt_points: expected a path inside the tasks file's folder"),
    ({"gt_boxes": [[0, 0, 0, 1, 1, "a"]]}, "task 't0'.gt_boxes: expected"),
    ({"search_volume": {"polygon": [[0, 0], [1, 0], ["a", 1]], "z": [0, 1]}}, "task 't0'.search_volume.polygon"),
    ({"room": "garage"}, "task 't0'.room: expected one of"),
    ({"room": "Bedroom"}, "task 't0'.room: expected one of"),
    ({"start": [1e20, 0, 0]}, "task 't0'.start"),
])
def test_task_fields_are_named(tmp_path, kw, needle):
    (tmp_path / "sub").mkdir()
    with pytest.raises(ValueError) as e:
        read_tasks(_write(tmp_path / "sub" / "tasks.jsonl", _task(**kw)))
    assert needle in str(e.value)


def test_gt_points_outside_allowed_only_on_request(tmp_path):
    np.save(tmp_path / "gt.npy", np.zeros((4, 3), np.float32))
    (tmp_path / "sub").mkdir()
    path = _write(tmp_path / "sub" / "tasks.jsonl", _task(gt_points="../gt.npy"))
    with pytest.raises(ValueError, match="allow-path-outside"):
        read_tasks(path)
    assert read_tasks(path, allow_path_outside=True)[0].gt_points.shape == (4, 4)


def test_binary_tasks_file_names_the_file(tmp_path):
    (tmp_path / "t.jsonl").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ValueError, match=r"tasks: expected a UTF-8 JSON Lines file, got a binary file .*t.jsonl"):
        read_tasks(tmp_path / "t.jsonl")


# -- file modes --------------------------------------------------------------------------


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_atomic_writes_get_the_umask_mode(tmp_path, mask):
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        with open(tmp_path / "b.txt", "w") as fh:  # what any other tool would create
            fh.write("x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == (tmp_path / "b.txt").stat().st_mode & 0o777
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o666 & ~mask


# -- output paths before compute ---------------------------------------------------------


def _no_compute(monkeypatch):
    import mdjax.generative as G

    def boom(*a, **k):
        raise AssertionError("the evaluation ran")

    monkeypatch.setattr(G, "evaluate_gen", boom)
    monkeypatch.setattr(G, "per_sample_statistics", boom)


def test_eval_gen_checks_output_paths_before_any_work(example, tmp_path, monkeypatch):
    _no_compute(monkeypatch)
    base = ["eval", "gen", "--tasks", str(example / "tasks.jsonl"), "--worlds", str(example / "worlds.npz"),
            "--K", "1", "--no-progress"]
    (tmp_path / "afile").write_text("x")
    cases = [
        (["--out", str(tmp_path)], "--out: expected a file path, got an existing directory"),
        (["--out", str(tmp_path / "afile" / "r.json")], "--out: expected a path under a directory"),
        (["--out", str(example / "tasks.jsonl")], "--out: expected a path different from every input"),
        (["--out", str(example / "worlds.npz")], "--out: expected a path different from every input"),
        (["--out", str(example / "gt" / "ex000.npy")], "--out: expected a path different from every input"),
        (["--out", str(tmp_path / "r.json"), "--checkpoint", str(tmp_path / "afile")],
         "--checkpoint: expected a directory, got an existing file"),
    ]
    for extra, needle in cases:
        _one_line_error(runner.invoke(app, base + extra), needle)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        _one_line_error(runner.invoke(app, base + ["--out", str(ro / "r.json")]), "--out: expected a writable")


def test_baseline_checks_output_before_work(example, tmp_path, monkeypatch):
    import mdjax.baselines as B

    monkeypatch.setattr(B, "centroid_box", lambda *a, **k: (_ for _ in ()).throw(AssertionError("ran")))
    _one_line_error(runner.invoke(app, ["baseline", "centroid_box", "--tasks", str(example / "tasks.jsonl"),
                                        "--out", str(tmp_path)]), "--out: expected a file path")


def test_example_rejects_zero_tasks(tmp_path):
    _one_line_error(runner.invoke(app, ["example", str(tmp_path / "e"), "--tasks", "0"]), "--tasks", ">= 1")
    (tmp_path / "f").write_text("x")
    _one_line_error(runner.invoke(app, ["example", str(tmp_path / "f")]), "out: expected a directory")


def test_example_start_lies_inside_the_search_polygon():
    from mdjax.collide import _inside_polygon_np
    from mdjax.example import START_CLEARANCE, make_example

    tasks, _, _ = make_example(num_tasks=5, num_worlds=1, seed=3, density=10.0)
    for t in tasks:
        assert _inside_polygon_np(t.start[None, :2].astype(np.float64),
                                  t.search_volume.polygon.astype(np.float64)).all()
        for box in t.gt_boxes:  # the target's GT box is clear of the start
            dx = max(box[0] - t.start[0], 0, t.start[0] - box[3])
            dy = max(box[1] - t.start[1], 0, t.start[1] - box[4])
            assert math.hypot(dx, dy) >= START_CLEARANCE - 1e-6


# -- the lock --------------------------------------------------------------------------

HOLD = textwrap.dedent("""
    import sys, time
    from mdjax.runlock import RunLock
    lock = RunLock(sys.argv[1])
    print("locked", flush=True)
    time.sleep(120)
""")


def _hold(directory):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(directory)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_process_on_a_run_directory_is_refused_with_the_holders_pid(tmp_path):
    run = tmp_path / "run"
    proc = _hold(run)
    try:
        with pytest.raises(ValueError, match=rf"locked by pid {proc.pid}"):
            RunLock(run)
        from mdjax.checkpoint import ChunkCheckpoint
        from mdjax.runlock import Fingerprint

        with pytest.raises(ValueError, match=rf"--checkpoint: .*locked by pid {proc.pid}"):
            ChunkCheckpoint(run, Fingerprint().add("x", "1"))
        assert holder_pid(run) == proc.pid
    finally:
        proc.kill()
        proc.wait()
    # a killed holder leaves no stale lock
    with RunLock(run):
        assert holder_pid(run) == os.getpid()
    with RunLock(run):  # released on exit, taken again
        pass


def test_run_dir_checks(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="expected a directory, got an existing file"):
        check_run_dir(tmp_path / "f")
    with pytest.raises(ValueError, match="expected a file path"):
        check_output_file(tmp_path)


# -- stale resumes and the last chunk ------------------------------------------------------


def test_resume_with_moved_coordinates_or_another_metric_body_is_refused(example, tmp_path, monkeypatch):
    import mdjax.generative as G
    from mdjax.generative import GenConfig, evaluate_gen
    from mdjax.registry import METRICS, MetricRegistry

    tasks = read_tasks(example / "tasks.jsonl")
    worlds, ids, _ = load_worlds(example / "worlds.npz")
    cfg = GenConfig(ks=(1, 2), chamfer="none", task_batch=8)
    widths = []
    orig = G._Buffers.placement

    def spy(self, pts, *a, **k):
        widths.append(int(pts.shape[0]))
        return orig(self, pts, *a, **k)

    monkeypatch.setattr(G._Buffers, "placement", spy)
    reg = MetricRegistry((METRICS["p_det"],))
    ckpt = tmp_path / "ckpt"
    first = evaluate_gen(tasks, worlds, task_ids=ids, config=cfg, registry=reg, checkpoint_dir=ckpt, progress=False)
    assert widths == [2]  # two tasks with --task-batch 8: the chunk holds 2, not 8
    assert first["run"]["chunks_computed"] == 1
    again = evaluate_gen(tasks, worlds, task_ids=ids, config=cfg, registry=reg, checkpoint_dir=ckpt, progress=False)
    assert again["run"]["chunks_computed"] == 0 and again["tasks"] == first["tasks"]

    # move nearly every x coordinate by 3 m (the old strided digest saw none of it)
    pts = np.array(worlds.points)
    real = pts[..., 3] >= 0
    moved = pts.copy()
    moved[..., 0] = np.where(real, pts[..., 0] + 3.0, pts[..., 0])
    moved.reshape(-1, 4)[::192, 0] = pts.reshape(-1, 4)[::192, 0]
    from mdjax.worlds import Worlds

    with pytest.raises(ValueError, match=r"checkpoint_dir \(--checkpoint\): .*a run whose worlds differ"):
        evaluate_gen(tasks, Worlds.from_numpy(moved), task_ids=ids, config=cfg, registry=reg, checkpoint_dir=ckpt,
                     progress=False)

    # same metric name, another body
    def p_det(points, task):
        return METRICS["p_det"].fn(points, task) * 0

    other = MetricRegistry((dataclasses.replace(METRICS["p_det"], fn=p_det),))
    with pytest.raises(ValueError, match=r"a run whose metric:p_det differ"):
        evaluate_gen(tasks, worlds, task_ids=ids, config=cfg, registry=other, checkpoint_dir=ckpt, progress=False)
    # another GT cloud (same tasks file text)
    t2 = [tasks[0].__class__(**{**tasks[0].__dict__, "gt_points": tasks[0].gt_points + 0.5}), tasks[1]]
    with pytest.raises(ValueError, match=r"a run whose gt_points:ex000 differ"):
        evaluate_gen(t2, worlds, task_ids=ids, config=cfg, registry=reg, checkpoint_dir=ckpt, progress=False)
    assert widths == [2]  # no refused run reached a kernel


def test_chunk_memory_estimate(monkeypatch):
    from mdjax import resources

    monkeypatch.setenv("MDJAX_MEMORY_LIMIT", str(10 * resources.gen_task_bytes(16, 1000)))
    assert resources.fit_gen_chunk(8, 16, 1000) == int(10 * resources.BUDGET_FRACTION)
    assert resources.fit_gen_chunk(2, 16, 1000) == 2
    with pytest.raises(ValueError, match=r"worlds: expected a chunk of 1 task\(s\) that fits in memory"):
        resources.fit_gen_chunk(8, 16, 100_000)
    with pytest.raises(ValueError, match="MDJAX_MEMORY_LIMIT"):
        monkeypatch.setenv("MDJAX_MEMORY_LIMIT", "lots")
        resources.available_memory()


def test_eval_gen_refuses_a_chunk_that_cannot_fit_before_any_kernel(example, monkeypatch):
    import mdjax.generative as G

    monkeypatch.setenv("MDJAX_MEMORY_LIMIT", "1000")
    monkeypatch.setattr(G, "_placement", lambda *a, **k: (_ for _ in ()).throw(AssertionError("kernel ran")))
    r = runner.invoke(app, ["eval", "gen", "--tasks", str(example / "tasks.jsonl"), "--worlds",
                            str(example / "worlds.npz"), "--out", str(example / "r.json"), "--K", "1",
                            "--no-progress"])
    _one_line_error(r, "worlds: expected a chunk of 1 task(s) that fits in memory")
    assert not (example / "r.json").exists()


def test_lock_file_holds_no_data_and_waits_no_time(tmp_path):
    t = time.perf_counter()
    with RunLock(tmp_path / "d") as lock:
        assert lock.path.read_text().strip() == str(os.getpid())
    assert time.perf_counter() - t < 1.0


def test_fingerprint_sees_every_byte_the_old_strided_digest_skipped(tmp_path):
    """The old digest hashed every (size // 65536)-th value: moving all the others by 3 m went unseen."""
    from mdjax.checkpoint import gen_fingerprint
    from mdjax.generative import GenConfig
    from mdjax.runlock import check_fingerprint

    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 5, (4 * 65536, 3)), np.ones(4 * 65536)].astype(np.float32).reshape(1, 4, 65536, 4)
    flat = pts.reshape(-1)
    step = max(1, flat.size // 65536)
    moved = pts.copy()
    mflat = moved.reshape(-1)
    mflat[0::4] += 3.0  # every x coordinate ...
    mflat[::step] = flat[::step]  # ... except the sampled ones
    assert np.array_equal(mflat[::step], flat[::step]) and (mflat != flat).mean() > 0.18
    tasks = read_tasks(_write(tmp_path / "t.jsonl", _task()))
    a = gen_fingerprint(tasks, pts, GenConfig(), ())
    b = gen_fingerprint(tasks, moved, GenConfig(), ())
    assert a.components["worlds"] != b.components["worlds"]
    assert {k for k in a.components if a.components[k] != b.components[k]} == {"worlds"}
    check_fingerprint(tmp_path / "run", a)
    check_fingerprint(tmp_path / "run", a)  # same inputs: accepted
    with pytest.raises(ValueError, match="a run whose worlds differ"):
        check_fingerprint(tmp_path / "run", b)
    c = gen_fingerprint(tasks, pts, GenConfig(ks=(1, 2)), ())
    with pytest.raises(ValueError, match="a run whose config differ"):
        check_fingerprint(tmp_path / "run", c)


# -- reproduce's run directory -----------------------------------------------------------


def test_reproduce_refuses_a_file_and_a_locked_directory_before_any_work(tmp_path):
    from mdjax.reproduce import ReproduceConfig, reproduce

    (tmp_path / "f").write_text("x")
    r = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "f"), "--quick", "--no-progress"])
    _one_line_error(r, "--out: expected a directory, got an existing file")
    run = tmp_path / "run"
    proc = _hold(run)
    try:
        with pytest.raises(ValueError, match=rf"--out: .*locked by pid {proc.pid}"):
            reproduce(run, ReproduceConfig.quick(), progress=False)
    finally:
        proc.kill()
        proc.wait()
    assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing else was written


def test_reproduce_state_made_by_other_code_is_refused(tmp_path, monkeypatch):
    import mdjax.runlock as R
    from mdjax.reproduce import ReproduceConfig
    from mdjax.reproduce.config import check_state

    cfg = ReproduceConfig.quick()
    monkeypatch.setattr(R, "code_version", lambda *m: "a" * 64)
    check_state(tmp_path, cfg, False)
    (tmp_path / "state" / "gen").mkdir()
    check_state(tmp_path, cfg, False)  # same code: resumes
    monkeypatch.setattr(R, "code_version", lambda *m: "b" * 64)
    with pytest.raises(ValueError, match="made with other code"):
        check_state(tmp_path, cfg, False)
    check_state(tmp_path, cfg, True)  # --force discards the old state
    assert not (tmp_path / "state" / "gen").exists()
    assert json.loads((tmp_path / "state" / "code.json").read_text())["code"] == "b" * 64


# -- fuzzing the tasks file -----------------------------------------------------------------

from mdjax.tasks import ROOMS  # noqa: E402
from mdjax.vocab import DEFAULT_VOCAB  # noqa: E402

_coord = st.floats(-50, 50, allow_nan=False, width=32)


@st.composite
def _valid_task(draw):
    lo = [draw(_coord) for _ in range(3)]
    size = [draw(st.floats(0, 5, width=32)) for _ in range(3)]
    obj = {"task_id": draw(st.text("abc123_", min_size=1, max_size=6)), "room": draw(st.sampled_from(ROOMS)),
           "object": draw(st.sampled_from(DEFAULT_VOCAB.object_names)),
           "gt_boxes": [lo + [a + b for a, b in zip(lo, size)]]}
    if draw(st.booleans()):
        p = draw(st.integers(3, 8))
        ang = np.linspace(0, 2 * math.pi, p, endpoint=False) + draw(st.floats(0, 1))
        r = draw(st.floats(0.5, 10))
        obj["search_volume"] = {"polygon": (np.c_[np.cos(ang), np.sin(ang)] * r).tolist(), "z": [0.0, 2.0]}
    return obj


_BAD = {"gt_boxes": ["a", [[0, 0, 0, 1, 1]], [[1, 0, 0, 0, 1, 1]], [[0, 0, 0, 1, 1, 1e20]], [[0, 0, 0, 1, 1, None]]],
        "room": ["garage", 3, None], "object": ["unicorn", 7],
        "search_volume": [{"polygon": _star(), "z": [0, 1]}, {"polygon": [[0, 0], [1, 1]], "z": [0, 1]},
                          {"polygon": [[0, 0], [1, 0], [1, 1]], "z": [1, 0]}, 5],
        "gt_points": [5, "../x.npy", "/etc/passwd", ""], "start": [[0, 0], ["a", 0, 0], [1e20, 0, 0]],
        "score_region": [[0, 0, 0, -1, 1, 1]]}


@given(_valid_task(), st.sampled_from(sorted(_BAD)), st.data())
def test_fuzzed_tasks_parse_or_fail_naming_the_field(tmp_path_factory, obj, field, data):
    d = tmp_path_factory.mktemp("fuzz")
    ok = read_tasks(_write(d / "t.jsonl", obj))[0]
    assert ok.to_json()["gt_boxes"] == np.asarray(obj["gt_boxes"], np.float32).tolist()
    bad = dict(obj, **{field: data.draw(st.sampled_from(_BAD[field]))})
    with pytest.raises(ValueError) as e:
        read_tasks(_write(d / "b.jsonl", bad))
    assert str(e.value).startswith(f"task {str(obj['task_id'])!r}.{field}"), str(e.value)


# -- size guards ----------------------------------------------------------------------------


def test_collide_with_a_stray_far_point_is_a_one_line_error_before_any_kernel(tmp_path, monkeypatch):
    import mdjax.collide as C

    monkeypatch.setattr(C, "_build_cspace_jit", lambda *a, **k: (_ for _ in ()).throw(AssertionError("kernel ran")))
    pts = np.zeros((1, 2, 64, 4), np.float32)
    pts[..., :2] = np.random.default_rng(0).uniform(0, 4, (1, 2, 64, 2))
    pts[..., 2], pts[..., 3] = 0.5, 1
    pts[0, 0, 0, :2] = 3000.0  # one stray point 3 km away
    save_worlds(tmp_path / "w.npz", pts, task_ids=["a"])
    np.save(tmp_path / "c.npy", np.array([[1.0, 1.0, 0.0]], np.float32))
    r = runner.invoke(app, ["collide", "--worlds", str(tmp_path / "w.npz"), "--configs", str(tmp_path / "c.npy"),
                            "--out", str(tmp_path / "o.npy")])
    _one_line_error(r, "grid: expected at most", "..3000, y", "remove far points")
    # 300 m away: within int32 indices, but the estimate exceeds a 1 GB budget
    pts[0, 0, 0, :2] = 300.0
    save_worlds(tmp_path / "w.npz", pts, task_ids=["a"])
    monkeypatch.setenv("MDJAX_MEMORY_LIMIT", str(1 << 30))
    r = runner.invoke(app, ["collide", "--worlds", str(tmp_path / "w.npz"), "--configs", str(tmp_path / "c.npy"),
                            "--out", str(tmp_path / "o.npy")])
    _one_line_error(r, "grid: expected an occupancy grid of 2 worlds that fits in memory")
    assert not (tmp_path / "o.npy").exists()


def test_roadmap_size_and_k_are_checked_in_the_config():
    from mdjax import planning as P
    from mdjax.collide import roadmap_bytes

    assert roadmap_bytes(50_000_000) > 1e16  # what XLA was asked for
    with pytest.raises(ValueError, match=r"num_nodes: expected a roadmap that fits in memory .* 50000000 nodes"):
        P.PlanConfig(num_nodes=50_000_000)
    with pytest.raises(ValueError, match=r"k: expected integers in \[1, 99\], got 200"):
        P.PlanConfig(num_nodes=100, k=200)  # was silently clamped to 99 while the config said 200
    assert P.PlanConfig(num_nodes=100, k=99).k == 99


def test_a_lock_left_by_an_unfinished_call_in_this_process_is_taken_over(tmp_path):
    first = RunLock(tmp_path / "d")  # e.g. kept alive by a traceback
    second = RunLock(tmp_path / "d")
    assert first._fh is None and second._fh is not None
    second.release()


_CORRUPT = {
    "nan": (lambda p: p.__setitem__((0, 0, 0, 1), np.nan), "worlds.points: expected finite"),
    "far": (lambda p: p.__setitem__((0, 0, 0, 2), 2e4), "worlds.points: expected coordinates within"),
    "label": (lambda p: p.__setitem__((0, 0, 0, 3), 99), "worlds.points[..., 3] (label)"),
    "fraction": (lambda p: p.__setitem__((0, 0, 0, 3), 0.5), "worlds.points[..., 3] (label)"),
}


@given(st.integers(1, 3), st.integers(1, 3), st.integers(1, 40), st.sampled_from(sorted(_CORRUPT)),
       st.integers(0, 2**31 - 1))
def test_fuzzed_worlds_files_load_or_fail_naming_the_field(tmp_path_factory, t, n, m, how, seed):
    d = tmp_path_factory.mktemp("wfuzz")
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-validate.COORD_LIMIT, validate.COORD_LIMIT, (t * n * m, 3)),
                rng.integers(-1, DEFAULT_VOCAB.num_labels, t * n * m)].astype(np.float32).reshape(t, n, m, 4)
    save_worlds(d / "ok.npz", pts, task_ids=[f"t{i}" for i in range(t)])
    w, ids, _ = load_worlds(d / "ok.npz")
    valid = pts[..., 3] >= 0
    np.testing.assert_array_equal(np.asarray(w.points)[valid], pts[valid])
    assert ids == [f"t{i}" for i in range(t)]
    bad = pts.copy()
    bad[0, 0, 0, 3] = max(bad[0, 0, 0, 3], 0)  # a real row, so its coordinates count
    _CORRUPT[how][0](bad)
    save_worlds(d / "bad.npz", bad, task_ids=[f"t{i}" for i in range(t)])
    with pytest.raises(ValueError) as e:
        load_worlds(d / "bad.npz")
    assert str(e.value).startswith(_CORRUPT[how][1]), str(e.value)


_BAD_VALUES = [np.nan, np.inf, -np.inf, 2.0e4, -1.5e4, 0.5, 7.5, -2.0, 12.0, 99.0, -1.0, 3.0, 11.0]


@given(seed=st.integers(0, 2**31 - 1), plants=st.lists(
    st.tuples(st.integers(0, 10_000), st.integers(0, 3), st.sampled_from(_BAD_VALUES)), max_size=3),
    pad_far=st.booleans())
def test_points_fast_path_accepts_exactly_what_the_full_checks_accept(seed, plants, pad_far):
    """validate.as_points' fast path (a few reductions) never accepts an array that its full checks
    refuse, and a refused array gets the full checks' error (the first offending entry, by name)."""
    rng = np.random.default_rng(seed)
    from mdjax.vocab import DEFAULT_VOCAB

    labels = rng.integers(-1, DEFAULT_VOCAB.num_labels, (2, 40, 1))      # valid until a plant says otherwise
    arr = np.concatenate([rng.uniform(-20, 20, (2, 40, 3)), labels], -1)
    arr = arr.astype(np.float32)
    if pad_far:   # a padding row far away: finite, so accepted (only real rows are bound-checked)
        arr[0, 0] = (3.0e4, 0.0, 0.0, -1.0)
    flat = arr.reshape(-1)
    for i, c, v in plants:
        flat[(i % (flat.size // 4)) * 4 + c] = v

    from unittest import mock

    def outcome():
        try:
            return "ok", validate.as_points(arr.copy()).tobytes()
        except ValueError as e:
            return "error", str(e)

    fast = outcome()
    with mock.patch.object(validate, "_points_fast_ok", lambda a, vocab: False):
        full = outcome()
    assert fast == full
    if not plants and not pad_far:
        assert fast[0] == "ok"                   # the unplanted arrays are valid (the test sees both kinds)
