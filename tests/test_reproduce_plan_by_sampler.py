"""reproduce's by-sampler planning on a source whose worlds block the start pose (a planted wall of 'other'
points around it): plan_task refuses to build a roadmap there; the by-sampler record is a no-path plan,
p_plan_in_sample = 0 / N, held-out p_plan = 0 of n_h (N >= 2) and null for one world, and summarize takes it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mdjax.reproduce import generation as GEN


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    from mdjax.synthdoor.generator import write_benchmark
    from mdjax.synthdoor.sampler import load_benchmark

    out = tmp_path_factory.mktemp("bench")
    write_benchmark(out, contexts=1, seed=0, progress=False)
    tasks, contexts = load_benchmark(out)
    return tasks[0], contexts[tasks[0].task_id.split("_", 1)[0]]


def _blocking_world(task):
    """'other' points on a 5 cm grid filling a 1.2 m box around the start, 0-1.6 m high."""
    x, y = float(task.start[0]), float(task.start[1])
    g = np.arange(-0.6, 0.6001, 0.05)
    zz = np.arange(0.0, 1.6001, 0.05)
    px, py, pz = np.meshgrid(x + g, y + g, zz, indexing="ij")
    return np.stack([px.ravel(), py.ravel(), pz.ravel(), np.zeros(px.size)], 1).astype(np.float32)


@pytest.mark.parametrize("num_worlds,floor", [(1, True), (4, True), (4, False)])
def test_no_roadmap_is_a_no_path_record(bench, num_worlds, floor):
    """floor: the GT floor is added (the start-blocked refusal); without it no floor lies in the search
    polygon (the empty-C_F refusal)."""
    from mdjax import planning as P

    task, rec = bench
    pcfg = dataclasses.replace(P.PlanConfig(num_nodes=150, k=10, seed=0))
    w = _blocking_world(task)
    if floor:
        w = np.concatenate([w, task.gt_points[np.round(task.gt_points[:, 3]) == 11]])
    ws = [w] * num_worlds
    with pytest.raises(ValueError, match="start" if floor else "C_F"):        # what plan_task itself does here
        P.plan_task(task, GEN.pack_tasks([ws])[0], task.gt_points, visible=None, config=pcfg, methods=("ours",))
    # the by-sampler path ("frontier" does not fuse the visible cloud itself: it is fused in here, which may
    # add floor inside the search polygon, so without the GT floor either refusal may be the one met)
    (r,) = GEN.plan_by_sampler_shard("frontier", [task], [rec], [ws], [0], pcfg)
    o = r["methods"]["ours"]
    if floor:
        assert r["no_roadmap"] == GEN.NO_ROADMAP["start: expected a pose free in at least one world"]
    else:
        assert r["no_roadmap"] in GEN.NO_ROADMAP.values()
    assert r["num_worlds"] == num_worlds and set(r["methods"]) == {"ours", "gt_oracle"}
    assert o["path_found"] is False and o["count"] == 0 and o["p_plan_in_sample"]["value"] == 0.0
    assert o["metrics"]["p_tgt"] == 0.0 and o["metrics"]["p_coll"] == 0.0     # stays at the (GT-free) start
    if num_worlds == 1:
        assert o["p_plan_heldout"] is None
    else:
        h = o["p_plan_heldout"]
        assert h["value"] == 0.0 and h["n_heldout"] == len(P.holdout_split(num_worlds, pcfg.holdout, pcfg.seed)[1])
    s = P.summarize([r], num_resamples=50)
    assert s["means"]["ours"]["path_found"] == 0.0 and s["means"]["ours"]["p_tgt"] == 0.0
