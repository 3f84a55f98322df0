"""The staged runner: stage order, load-once/release, resume after a crash, settings refusal, manifest."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mdjax.runlock import LOCK_NAME
from perception.camera import Intrinsics
from perception.chain import LiftSettings
from perception.runner import LiftStage, Query, run_shard
from perception.synthetic import room_depth


class Fake:
    """A deterministic backend that records load/release/run calls and can crash on its n-th run."""

    def __init__(self, name, fn, *, crash_at=None, version=1, log=None):
        self.name, self.fn, self.crash_at, self.version = name, fn, crash_at, version
        self.calls, self.log = 0, log if log is not None else []
        self.loaded = False

    def config(self):
        return {"version": self.version}

    def load(self):
        assert not self.loaded
        self.loaded = True
        self.log.append(("load", self.name))

    def release(self):
        self.loaded = False
        self.log.append(("release", self.name))

    def run(self, query, inputs):
        assert self.loaded, "run before load"
        self.calls += 1
        if self.crash_at is not None and self.calls == self.crash_at:
            raise RuntimeError("killed")
        return self.fn(query, inputs)


def gate(q, _):
    return {"accept": np.array(q.object != "bed"), "score": np.array(0.7), "prompt": np.array(f"a {q.room} with a {q.object}")}


def seg(q, inputs):
    assert "gate.accept" in inputs
    return {"labels": np.full((q.num_samples, 4, 4), 3, np.int64)}


def queries():
    return [Query(f"q{i}", obj, "kitchen", num_samples=2) for i, obj in enumerate(["sink", "bed", "tv", "plant"])]


def test_stages_in_order_each_loaded_once_and_gate_skips(tmp_path):
    log = []
    stages = [Fake("gate", gate, log=log), Fake("segment", seg, log=log)]
    m = run_shard(queries(), tmp_path, stages, settings={"res": 768}, progress=False)
    assert log == [("load", "gate"), ("release", "gate"), ("load", "segment"), ("release", "segment")]
    assert m["queries"]["q1"]["status"] == "rejected" and not (tmp_path / "q1" / "segment.npz").exists()
    assert m["queries"]["q0"]["status"] == "complete"
    assert m["queries"]["q0"]["prompt"] == "a kitchen with a sink" and m["queries"]["q0"]["gate"]["score"] == 0.7
    assert m["queries"]["q0"]["seeds"] == [41, 45]
    assert set(m["queries"]["q0"]["timings_s"]) == {"gate", "segment"}
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == m
    assert stages[1].calls == 3


def test_resume_after_crash_recomputes_nothing_done(tmp_path):
    stages = [Fake("gate", gate), Fake("segment", seg, crash_at=2)]
    with pytest.raises(RuntimeError, match="killed"):
        run_shard(queries(), tmp_path, stages, progress=False)
    assert not stages[1].loaded  # released despite the crash
    assert (tmp_path / "q0" / "segment.npz").exists() and not (tmp_path / "q2" / "segment.npz").exists()
    leftovers = [p for p in tmp_path.rglob("*") if p.name.startswith(".") and p.name != LOCK_NAME]
    assert leftovers == []  # atomic writes: no temporary files left behind (the run lock aside)
    again = [Fake("gate", gate), Fake("segment", seg)]
    m = run_shard(queries(), tmp_path, again, progress=False)
    assert again[0].calls == 0  # every gate output was on disk
    assert again[1].calls == 2  # q2 and q3 only
    assert all(m["queries"][q]["status"] in ("complete", "rejected") for q in m["queries"])


def test_other_settings_are_refused(tmp_path):
    run_shard(queries()[:1], tmp_path, [Fake("gate", gate)], settings={"res": 768}, progress=False)
    with pytest.raises(ValueError, match="settings hash"):
        run_shard(queries()[:1], tmp_path, [Fake("gate", gate, version=2)], settings={"res": 768}, progress=False)
    with pytest.raises(ValueError, match="settings hash"):
        run_shard(queries()[:1], tmp_path, [Fake("gate", gate)], settings={"res": 512}, progress=False)


def test_bad_queries_and_stages(tmp_path):
    with pytest.raises(ValueError, match="query.id"):
        Query("../x", "tv", "office")
    with pytest.raises(ValueError, match="unique query ids"):
        run_shard([Query("a", "tv", "office")] * 2, tmp_path, [Fake("gate", gate)], progress=False)
    with pytest.raises(ValueError, match="unique stage names"):
        run_shard(queries(), tmp_path, [Fake("gate", gate), Fake("gate", gate)], progress=False)
    with pytest.raises(ValueError, match="backends"):
        run_shard(queries(), tmp_path, [object()], progress=False)


def test_lift_stage_in_the_runner(tmp_path):
    k = Intrinsics.from_fov(128, 96, 70)
    d, lab = room_depth(96, 128, k, cam_height=1.4, pitch_deg=20)

    def depth(q, _):
        return {"depth": np.stack([d * 0.9 + 0.1] * q.num_samples), "reference": d}

    def segment(q, _):
        return {"labels": np.stack([lab] * q.num_samples)}

    q = Query("room", "table", "living_room", num_samples=2, extra={"intrinsics": [k.fx, k.fy, k.cx, k.cy]})
    st = [Fake("depth", depth), Fake("segment", segment), LiftStage(LiftSettings(pixel_stride=1))]
    m = run_shard([q], tmp_path, st, progress=False)
    with np.load(tmp_path / "room" / "lift.npz") as z:
        assert z["points"].shape[0] == 2 and z["points"].shape[2] == 4
        assert np.allclose(z["scale"], 1 / 0.9, atol=1e-3) and np.allclose(z["floor_height"], 1.4, atol=0.01)
    assert "lift" in m["queries"]["room"]["timings_s"]


def test_perceive_cli_names_what_is_missing(tmp_path):
    from typer.testing import CliRunner

    from mdjax.cli import app

    qf = tmp_path / "q.json"
    qf.write_text(json.dumps([{"id": "a", "object": "tv", "room": "office", "num_samples": 1,
                                "extra": {"images": "a.npy", "intrinsics": [50, 50, 15.5, 11.5]}}]))
    (tmp_path / "models" / "segment").mkdir(parents=True)
    r = CliRunner().invoke(app, ["perceive", "--queries", str(qf), "--models", str(tmp_path / "models"),
                                 "--out", str(tmp_path / "out")])
    assert r.exit_code == 2
    assert "--models/segment" in r.output and "config.json" in r.output
    r = CliRunner().invoke(app, ["perceive", "--queries", str(tmp_path / "none.json"), "--models", str(tmp_path),
                                 "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "--queries" in r.output


def test_a_query_whose_inputs_changed_under_the_same_id_is_refused(tmp_path):
    import dataclasses

    qs = queries()[:2]
    run_shard(qs, tmp_path, [Fake("gate", gate)], progress=False, input_digests={"q0": {"crop": "aaa"}})
    again = [Fake("gate", gate)]
    run_shard(qs, tmp_path, again, progress=False, input_digests={"q0": {"crop": "aaa"}})
    assert again[0].calls == 0
    with pytest.raises(ValueError, match=r"query\[q0\]: .*changed file:crop"):
        run_shard(qs, tmp_path, [Fake("gate", gate)], progress=False, input_digests={"q0": {"crop": "bbb"}})
    moved = [dataclasses.replace(qs[0], extra={"intrinsics": [1, 1, 0, 0]}), qs[1]]
    with pytest.raises(ValueError, match=r"query\[q0\]: .*changed query"):
        run_shard(moved, tmp_path, [Fake("gate", gate)], progress=False, input_digests={"q0": {"crop": "aaa"}})


def test_a_second_process_on_a_shard_is_refused(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    hold = "import sys, time; from mdjax.runlock import RunLock; l = RunLock(sys.argv[1]); print('ok', flush=True); " \
           "time.sleep(120)"
    proc = subprocess.Popen([sys.executable, "-c", hold, str(tmp_path)], cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ok"
        with pytest.raises(ValueError, match=rf"--out \(shard directory\): .*locked by pid {proc.pid}"):
            run_shard(queries()[:1], tmp_path, [Fake("gate", gate)], progress=False)
    finally:
        proc.kill()
        proc.wait()
    run_shard(queries()[:1], tmp_path, [Fake("gate", gate)], progress=False)
