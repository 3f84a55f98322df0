"""``mdjax reproduce``: an end-to-end tiny run through every stage (with a toy world source registered
for it), resuming, refusal, the checks, deterministic tiling."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from mdjax import reproduce as RP
from mdjax.reproduce import generation as GEN
from mdjax.sources import SOURCES


TOY = "toy_gt_box"


def _register_toy():
    """A toy sampler, registered the way the README shows: the GT box 0, rendered with the queried
    label, moved by 0 or 20 m along x (a fair coin per world), so its
    scores are known in closed form (test below)."""
    from mdjax.baselines import render_box

    @SOURCES.register(TOY, replace=True)
    def toy(task, context, num_worlds, rng):
        shift = 20.0 * rng.integers(0, 2, num_worlds)
        return [render_box(task.gt_boxes[0] + np.array([s, 0, 0, s, 0, 0], np.float32), task.label) for s in shift]

    return toy


def _tiny(**kw):
    base = dict(contexts=2, samples=4, uniform_seeds=2, plan_nodes=150, plan_k=10, shard_tasks=1,
                methods=("room_prior", "no_generation", "uniform", "centroid", "gt_oracle", TOY), qualitative=2,
                gate=False, plan_sources=("room_prior", "centroid"))
    base.update(kw)
    return RP.ReproduceConfig(**base)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    _register_toy()
    out = tmp_path_factory.mktemp("reproduce")
    cfg = _tiny()
    summary = RP.reproduce(out, cfg, progress=False, log=lambda s: None)
    yield out, cfg, summary
    SOURCES.unregister(TOY)


def test_tiny_run_writes_results_and_summary(tiny_run):
    out, cfg, summary = tiny_run
    for m in cfg.methods:
        assert (out / "results" / "gen" / f"{m}.json").is_file()
    assert (out / "results" / "plan.json").is_file() and (out / "index.html").is_file()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["gen"].keys() == set(cfg.methods)
    assert set(on_disk["plan"]) == set(RP.PLAN_METHODS)
    for m in RP.PLAN_METHODS:
        assert set(on_disk["plan"][m]) >= {"p_tgt", "p_coll", "d_tgt", "d_traj", "chi_gt", "C_f"}
    # planted ground truth: the GT oracle is the ceiling, no generation the floor
    o, g = on_disk["gen"]["gt_oracle"], on_disk["gen"]["no_generation"]
    assert o["bOPR@1m"] == 1.0 and o["mOPR@1m"] == 1.0 and o["energy"] == 0.0
    # grid Chamfer of the GT against itself: voxel centroids summed in another padding order can
    # differ in the last float32 bit, so 0 up to rounding (the summary check uses the same 1e-6 m)
    assert o["chamfer"] == pytest.approx(0.0, abs=1e-6)
    assert g["p_det"] == 0.0 and g["bOPR@1m"] == 0.0 and g["chamfer"] is None and g["energy"] is None
    names = {c["check"]: c["holds"] for c in on_disk["checks"]}
    assert names["GT oracle scores the ceiling (OPR 1, Chamfer 0, energy 0)"] is True
    assert names["no generation scores 0"] is True
    # the summary's room-prior numbers are the merged per-task values (brute force over the task entries)
    rep = json.loads((out / "results" / "gen" / "room_prior.json").read_text())
    ti = rep["tau"].index(1.0)
    d = np.array([[np.inf if v is None else v for v in t["d"]] for t in rep["tasks"].values()])
    assert on_disk["gen"]["room_prior"]["bOPR@1m"] == pytest.approx(np.mean(d.min(1) <= 1.0))
    assert on_disk["gen"]["room_prior"]["mOPR@1m"] == pytest.approx(np.mean(d <= 1.0))
    assert rep["tau"][ti] == 1.0 and len(d[0]) == cfg.samples


def test_plan_tasks_carry_breakdown_fields(tiny_run):
    out, _, _ = tiny_run
    plan = json.loads((out / "results" / "plan.json").read_text())
    for r in plan["tasks"]:
        assert {"room", "object", "split", "context"} <= set(r) and "gt_oracle" in r["methods"]
        assert "ours" not in r["methods"] and "oracle" not in r["methods"]
        m = r["methods"]["room_prior"]["metrics"]
        assert m["p_tgt"] in (0.0, 1.0) and 0.0 <= m["chi_gt"] <= 1.0


def test_resume_recomputes_only_missing_shards(tiny_run, tmp_path):
    out, cfg, summary = tiny_run
    shards = sorted((out / "state" / "gen" / "room_prior").glob("shard_*.npz"))
    assert len(shards) >= 2
    keep = {p: p.stat().st_mtime_ns for p in shards[1:]}
    before = json.loads((out / "results" / "gen" / "room_prior.json").read_text())
    os.remove(shards[0])
    RP.reproduce(out, cfg, progress=False, log=lambda s: None)
    assert shards[0].is_file()
    assert all(p.stat().st_mtime_ns == t for p, t in keep.items())   # untouched
    after = json.loads((out / "results" / "gen" / "room_prior.json").read_text())
    assert after["aggregate"]["bOPR"] == before["aggregate"]["bOPR"]  # seeded: the same worlds again
    assert after["tasks"].keys() == before["tasks"].keys()


def test_other_settings_are_refused(tiny_run):
    out, cfg, _ = tiny_run
    with pytest.raises(ValueError, match="samples"):
        RP.reproduce(out, _tiny(samples=5), progress=False, log=lambda s: None)


def test_deterministic_tiling_equals_copies(tiny_run):
    """Statistics of one world tiled to N equal those of N copies evaluated directly."""
    from mdjax.synthdoor.sampler import load_benchmark

    out, cfg, _ = tiny_run
    tasks, contexts = load_benchmark(out / "bench")
    sub = tasks[:3]
    recs = [contexts[t.task_id.split("_", 1)[0]] for t in sub]
    one = [GEN.method_worlds("centroid", t, r, i, cfg) for i, (t, r) in enumerate(zip(sub, recs))]
    assert all(len(w) == 1 for w in one)
    gcfg = GEN.gen_config("centroid", cfg)
    tiled = GEN.stats(sub, GEN.pack_tasks(one), gcfg, cfg.samples)
    copies = GEN.stats(sub, GEN.pack_tasks([w * cfg.samples for w in one]), gcfg, cfg.samples)
    assert tiled.keys() == copies.keys()
    for k in tiled:
        np.testing.assert_array_equal(tiled[k], copies[k], err_msg=k)


def test_checks_report_numbers_and_failures():
    gen = {"gt_oracle": {"mOPR@1m": 1.0, "bOPR@1m": 1.0, "chamfer": 0.0, "energy": 0.0},
           "no_generation": {"p_det": 0.0, "mOPR@1m": 0.0, "bOPR@1m": 0.0},
           "uniform": {"bOPR@1m": 0.9, "bOPR@1m_K1": 0.3}, "room_prior": {"bOPR@1m": 0.95, "bOPR@1m_K1": 0.8}}
    plan = {"room_prior": {"p_tgt": 0.4, "p_coll": 0.2}, "uniform": {"p_tgt": 0.1, "p_coll": 0.5},
            "one_sample": {"p_tgt": 0.5, "p_coll": 0.1}}
    got = {c["check"].split(" (")[0]: c["holds"] for c in RP.checks(gen, plan, {})}
    assert got["GT oracle scores the ceiling"] is True
    assert got["no generation scores 0"] is True
    assert got["uniform random stays far below the room-prior sampler on bOPR@1m"] is False
    assert got["planning with all N worlds beats uniform on p_tgt and p_coll"] is True
    assert got["planning with all N worlds beats one_sample on p_tgt and p_coll"] is False


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="methods"):
        RP.ReproduceConfig(methods=("room_prior", "magic"))
    with pytest.raises(ValueError, match="methods"):
        RP.ReproduceConfig(methods=("uniform",))
    with pytest.raises(ValueError, match="samples"):
        RP.ReproduceConfig(samples=0)
    with pytest.raises(ValueError, match=r"methods.*room_prior"):
        RP.ReproduceConfig(methods=("ours",))           # the old name is not an alias


def test_compiled_kernels_are_dropped_past_the_bound(monkeypatch):
    """Executables accumulate across sources until more than MAX_LIVE_EXECUTABLES were compiled or
    loaded since the last drop; then the next drop_compiled (after a source) drops them all."""
    import jax
    import jax.numpy as jnp

    GEN.drop_compiled(force=True)
    x = jnp.ones(3)
    base = GEN.live_executables()
    monkeypatch.setattr(GEN, "MAX_LIVE_EXECUTABLES", base + 3)
    fs = [jax.jit(lambda x, i=i: x * 2 + i) for i in range(4)]
    for f in fs[:3]:
        f(x)
    assert GEN.live_executables() == base + 3      # each compile counted by the jax.monitoring listener
    fs[0](x)                                       # a cached executable is no new one
    assert GEN.live_executables() == base + 3
    assert not GEN.drop_compiled()                 # at the bound: kept for the next source
    assert all(f._cache_size() == 1 for f in fs[:3])
    fs[3](x)
    assert GEN.drop_compiled()                     # past it: all dropped, the counter reset
    assert all(f._cache_size() == 0 for f in fs)
    assert GEN.live_executables() == 0
    assert not GEN.drop_compiled()


def test_toy_source_runs_through_every_stage(tiny_run):
    """The toy sampler registered above went through gen, merge and report: its report, its summary
    entry and its table row exist, and its numbers are the closed form of its construction."""
    out, cfg, summary = tiny_run
    rep = json.loads((out / "results" / "gen" / f"{TOY}.json").read_text())
    # each world is the GT box (d ~ 0) or the box 20 m away (d >= 10 m > tau = 1 m, or undefined): per world,
    # hit at 1 m <=> no shift, so mOPR@1m is the mean of the 0/1 shifts and bOPR@1m is "any unshifted"
    tasks = list(rep["tasks"].values())
    ti = rep["tau"].index(1.0)
    d = np.array([[np.inf if v is None else v for v in t["d"]] for t in tasks])
    hit = d <= 1.0
    assert np.all((d <= 0.05) | (d >= 10.0))
    assert summary["gen"][TOY]["mOPR@1m"] == pytest.approx(hit.mean())
    assert summary["gen"][TOY]["bOPR@1m"] == pytest.approx(hit.any(1).mean())
    assert rep["aggregate"]["chamfer"] is None               # no scene: undefined
    # the same worlds again, written out here from the seed rule (SeedSequence([seed, t]))
    for t, (tid, row) in enumerate(rep["tasks"].items()):
        shift = 20.0 * np.random.default_rng(np.random.SeedSequence([cfg.seed, t])).integers(0, 2, cfg.samples)
        np.testing.assert_array_equal(hit[t], shift == 0, err_msg=tid)
    rows = (out / "tables" / "gen_all_methods.csv").read_text().splitlines()
    assert any(r.startswith(TOY) for r in rows)
    # N is the number of hypotheses: a deterministic source tiled to N copies has 1
    import csv
    by = {r["Method"]: r for r in csv.DictReader((out / "tables" / "gen_all_methods.csv").open())}
    assert by["Centroid"]["N"] == "1" and by["Room prior (Ours, well-specified ref.)"]["N"] == str(cfg.samples)


def test_composition_table_counts_the_benchmark(tiny_run):
    """tables/composition.csv: per target room, queries / GT-present queries / tasks counted by a loop over
    the benchmark's own files (queries.jsonl, tasks.jsonl)."""
    import csv

    out, _, _ = tiny_run
    rows = {r["room"]: r for r in csv.DictReader(open(out / "tables" / "composition.csv"))}
    queries = [json.loads(line) for line in open(out / "bench" / "queries.jsonl") if line.strip()]
    tasks = [json.loads(line) for line in open(out / "bench" / "tasks.jsonl") if line.strip()]
    for room, row in rows.items():
        qs = [q for q in queries if q["room"] == room]
        assert int(row["queries"]) == len(qs)
        assert int(row["gt_queries"]) == sum(q["gt_present"] for q in qs)
        assert int(row["partially_in_crop"]) + int(row["not_in_crop"]) == sum(t["room"] == room for t in tasks)
    assert sum(int(r["queries"]) for r in rows.values()) == len(queries)
    assert "composition.csv" in (out / "index.html").read_text()


def test_plan_k_above_the_node_count_is_refused_not_clamped():
    with pytest.raises(ValueError, match="plan_k"):
        RP.ReproduceConfig(plan_nodes=10, plan_k=30)
    assert RP.ReproduceConfig(plan_nodes=31, plan_k=30).plan_k == 30


def test_plan_by_sampler_room_prior_row_is_the_main_row(tiny_run):
    """results/plan_by_sampler.json: room_prior's own-worlds planning is the main table's room_prior
    (same per-task values, same cluster bootstrap), and recomputing it through plan_by_sampler_shard
    (plan_task(..., methods=("ours",)) on the same seeded worlds) gives the same per-task results."""
    from mdjax.synthdoor.sampler import load_benchmark

    out, cfg, summary = tiny_run
    pbs = json.loads((out / "results" / "plan_by_sampler.json").read_text())["sources"]
    plan = json.loads((out / "results" / "plan.json").read_text())
    assert set(pbs) == {"room_prior", "centroid"}
    main, own = plan["summary"], pbs["room_prior"]["summary"]
    for f in ("p_tgt", "p_coll", "path_found", "p_plan_in_sample"):
        assert own["task_intervals"]["ours"][f] == main["task_intervals"]["room_prior"][f], f
    assert own["p_plan_heldout"]["ours"]["mean"] == main["p_plan_heldout"]["room_prior"]["mean"]
    assert summary["plan_by_sampler"]["room_prior"]["task_intervals"]["p_tgt"]["value"] == \
        summary["plan"]["room_prior"]["task_intervals"]["p_tgt"]["value"]
    # recomputed, first task
    tasks, contexts = load_benchmark(out / "bench")
    t = tasks[0]
    rec = contexts[t.task_id.split("_", 1)[0]]
    ws = GEN.method_worlds("room_prior", t, rec, 0, cfg)
    (r,) = GEN.plan_by_sampler_shard("room_prior", [t], [rec], [ws], [0], GEN.plan_config(cfg))
    m0 = next(x for x in plan["tasks"] if x["task_id"] == t.task_id)["methods"]["room_prior"]
    assert r["methods"]["ours"]["metrics"] == m0["metrics"]
    assert r["methods"]["ours"]["count"] == m0["count"]
    assert r["methods"]["ours"]["p_plan_heldout"]["value"] == m0["p_plan_heldout"]["value"]


def test_plan_by_sampler_deterministic_source_has_no_heldout(tiny_run):
    out, cfg, _ = tiny_run
    pbs = json.loads((out / "results" / "plan_by_sampler.json").read_text())["sources"]
    c = pbs["centroid"]
    assert c["num_worlds"] == 1
    assert all(t["methods"]["ours"]["p_plan_heldout"] is None for t in c["tasks"])
    assert "ours" not in c["summary"]["p_plan_heldout"]
    rows = {r["Source"]: r for r in csv_rows(out / "tables" / "planning_by_sampler.csv")}
    assert len(csv_rows(out / "tables" / "planning_by_sampler.csv")) == len(rows)      # one row per source
    assert set(rows) == {RP_NAMES("room_prior"), RP_NAMES("centroid")}
    assert rows[RP_NAMES("centroid")]["p_plan held-out"] == ""        # undefined
    assert rows[RP_NAMES("centroid")]["p_plan in-sample (optimistic)"].count("[") == 0   # never an interval
    # the λ check says it was not run (the tiny run has no misspecified sources), it does not pass
    lam = [c for c in json.loads((out / "summary.json").read_text())["checks"] if "λ" in c["check"]]
    assert len(lam) == 1 and lam[0]["holds"] is None and lam[0]["status"].startswith("not run")
    assert not (out / "tables" / "lambda_sweep.csv").exists()


def csv_rows(path):
    import csv

    return list(csv.DictReader(open(path)))


def RP_NAMES(m):
    from mdjax.reproduce import common as C

    return C.GEN_NAMES.get(m, m)


def _untimed(x):
    """A shard's content without its wall-clock fields."""
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in ("seconds", "wall_s", "runtime_s")}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def test_two_workers_write_the_same_shards_as_one(tiny_run, tmp_path):
    """The gen stage on 2 spawned workers (whole sources each, mdjax.reproduce.workers) writes the same
    statistics and plans, shard for shard, as the in-process run of the fixture."""
    out1, _, _ = tiny_run
    cfg = _tiny(methods=("room_prior", "centroid"))
    out2 = tmp_path / "w2"
    RP.reproduce(out2, cfg, progress=False, log=lambda s: None, stages=RP.STAGES[:2], workers=2)
    files = sorted(p.relative_to(out2) for p in (out2 / "state").rglob("*") if p.suffix in (".npz", ".json")
                   and p.parent.name != "state")
    assert {p.parts[2] for p in files if p.parts[1] == "gen"} == set(cfg.methods)
    assert any(p.parts[1] == "plan" for p in files) and any(p.parts[1] == "plan_by_sampler" for p in files)
    for rel in files:
        a, b = out1 / rel, out2 / rel
        if rel.suffix == ".npz":
            za, zb = np.load(a), np.load(b)
            assert set(za.files) == set(zb.files), rel
            for k in za.files:
                if k != "seconds":
                    np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{rel}:{k}")
        else:
            assert _untimed(json.loads(a.read_text())) == _untimed(json.loads(b.read_text())), rel


def test_a_source_workers_cannot_import_is_refused_by_name(tiny_run):
    """The toy source is a closure (not picklable by reference): refused before any worker starts."""
    from mdjax.reproduce.workers import _portable_sources

    with pytest.raises(ValueError, match=rf"workers: source '{TOY}'.*--workers 1"):
        _portable_sources(("room_prior", TOY))
    with pytest.raises(ValueError, match="workers"):
        RP.reproduce(tiny_run[0] / "never_made", _tiny(), progress=False, log=lambda s: None, workers=-1)
    assert not (tiny_run[0] / "never_made").exists()
