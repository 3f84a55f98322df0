"""The paper tables and figures (mdjax.reproduce.tables / .figures, and the experiments/ scripts that call
them) on planted results: every cell equals the planted value
(or a brute-force loop over the planted per-task values), every figure is a readable PNG, and missing
inputs skip their tables and figures instead of failing."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("bathroom", "bedroom", "kitchen", "living_room", "office")
OBJECTS = ("bed", "chair", "sink", "table", "tv")
SPLITS = ("partially_in_crop", "not_in_crop")
KS = [1, 2, 4, 8]
TAUS = [0.25, 0.5, 1.0]
N = 8
PLAN_METHODS = ("uniform", "one_sample", "room_prior", "gt_oracle")
CATS = ("MC", "MS", "RC", "RS")


from mdjax.reproduce import figures, tables  # the installed modules (no loading by path)
from mdjax.reproduce.common import ROOM_PRIOR_NAME



#: Outputs of the λ sweep and of planning by sampler: the planted results here have neither the
#: misspecified_* gen reports nor results/plan_by_sampler.json, so these skip (with their reason);
#: they are tested on planted inputs of their own in tests/test_reproduce_lambda.py and
#: tests/test_reproduce_plan_by_sampler.py.
SWEEP_TABLES = {"lambda_sweep", "planning_by_sampler"}
SWEEP_FIGURES = {"lambda_sweep"}

def _maybe_none(rng, x, p=0.15):
    return None if rng.random() < p else x


def _gen_report(rng, method, task_ids, meta):
    tasks = {}
    for tid in task_ids:
        d = rng.uniform(0, 3, N)
        d[rng.random(N) < 0.2] = np.inf
        tasks[tid] = {**meta[tid], "p_det": float(rng.random()),
                      "d": [None if not np.isfinite(x) else float(x) for x in d],
                      "mOPR": rng.random((len(KS), len(TAUS))).tolist(),
                      "bOPR": rng.integers(0, 2, (len(KS), len(TAUS))).astype(float).tolist(),
                      "energy": _maybe_none(rng, float(rng.uniform(0, 5))),
                      "chamfer": _maybe_none(rng, float(rng.uniform(0, 2))),
                      "chamfer_min": _maybe_none(rng, float(rng.uniform(0, 1))),
                      "joint_hit": rng.random(N).round().astype(bool).tolist()}
    agg = {"num_tasks": len(task_ids), "num_samples": N, "p_det": float(rng.random()),
           "mOPR": rng.random((len(KS), len(TAUS))).tolist(), "bOPR": rng.random((len(KS), len(TAUS))).tolist(),
           "energy": float(rng.uniform(0, 5)), "energy_by_K": rng.random(len(KS)).tolist(),
           "best_distance_by_K": [None] * len(KS), "chamfer": float(rng.random()), "chamfer_min": 0.1,
           "D_sem": float(rng.random()), "D_sem_uniform": 0.642,
           "D_sem_by_room": {r: float(rng.random()) for r in ROOMS},
           "coverage": {"C_K": sorted(rng.random(len(KS)).tolist()), "median_first": 1.5, "p90_first": 3.0,
                        "mean_hits": 4.25, "num_with_hit": 20, "num_tasks": len(task_ids)},
           "metrics": {}}
    return {"method": method, "num_samples": N, "K": KS, "tau": TAUS, "aggregate": agg, "tasks": tasks}


def _plan(rng, task_ids, meta, gate=True):
    tasks = []
    for tid in task_ids:
        methods = {}
        for m in PLAN_METHODS:
            p_tgt, p_coll = float(rng.integers(0, 2)), float(rng.integers(0, 2))
            poses = np.cumsum(rng.normal(0, 0.2, (6, 3)), 0) + [1.0, -0.5, 0.0]
            held = {"value": float(rng.random()), "metrics": {"p_tgt": p_tgt, "safe_reach": p_tgt * (1 - p_coll)}}
            methods[m] = {"found": True, "poses": poses.tolist(), "p_plan": {"value": 0.5}, "p_plan_heldout": held,
                          "metrics": {"p_tgt": p_tgt, "p_coll": p_coll, "safe_reach": p_tgt * (1 - p_coll),
                                      "d_tgt": float(rng.uniform(0, 6)),
                                      "d_traj": _maybe_none(rng, float(rng.uniform(0, 6))),
                                      "chi_gt": float(rng.random()), "c_f": float(rng.random()),
                                      "spl": float(rng.random()), "length": 3.0,
                                      "category": CATS[int(2 * p_tgt + (1 - p_coll))]}}
        rt = {"roadmap_build": float(rng.uniform(0.5, 1.0)),
              **{m: {"occupancy_cspace": float(rng.uniform(0, 0.1)), "edge_checks": float(rng.uniform(0, 0.5)),
                     "search": float(rng.uniform(0, 0.01))} for m in PLAN_METHODS}}
        tasks.append({"task_id": tid, **{k: meta[tid][k] for k in ("room", "object", "split")},
                      "context": tid.split("_")[0], "gate_group": (["pass", "fallback"][int(rng.integers(0, 2))]
                                                                   if gate else None),
                      "methods": methods, "runtime_s": rt})
    paired = {}
    for b in ("uniform", "one_sample"):
        paired[f"room_prior_vs_{b}"] = {
            "bootstrap": {f: {"mean_delta": float(rng.normal()), "lo": -1.25, "hi": 0.5, "num_tasks": len(tasks)}
                          for f in ("p_tgt", "p_coll", "safe_reach", "d_tgt", "chi_gt", "c_f", "spl", "d_traj")},
            "counts": {k: int(rng.integers(0, 20)) for k in ("lower_d_tgt", "higher_chi", "higher_c_f", "avoid_coll",
                                                              "new_coll", "gain_tgt", "lose_tgt", "gain_safe",
                                                              "lose_safe")} | {"num_tasks": len(tasks)},
            "transitions": {"labels": list(CATS), "table": rng.integers(0, 9, (4, 4)).tolist()}}
    return {"config": {}, "tasks": tasks, "summary": {"num_tasks": len(tasks), "paired": paired, "level": 0.95}}


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    rng = np.random.default_rng(0)
    root = tmp_path_factory.mktemp("paper")
    res = root / "results"
    (res / "gen").mkdir(parents=True)
    ids = [f"c{i:03d}_{OBJECTS[i % 5]}_{i}" for i in range(24)]
    meta = {t: {"room": ROOMS[int(rng.integers(0, 5))], "object": OBJECTS[i % 5], "split": SPLITS[i % 2]}
            for i, t in enumerate(ids)}
    gen = {m: _gen_report(rng, m, ids, meta) for m in ("room_prior", "uniform", "centroid", "frontier", "no_generation",
                                                       "gt_oracle")}
    for m, r in gen.items():
        (res / "gen" / f"{m}.json").write_text(json.dumps(r))
    plan = _plan(rng, ids, meta)
    (res / "plan.json").write_text(json.dumps(plan))
    (res / "runtime.json").write_text(json.dumps({"generate": 1.5, "plan": {"total": 2.0}}))
    q = res / "qualitative"
    q.mkdir()
    for tid in ids[:3]:
        np.savez(q / f"{tid}.npz", target_xy=rng.uniform(0, 3, (200, 2)).astype(np.float32),
                 gt_box=np.array([1, 1, 0, 1.5, 1.4, 0.8], np.float32),
                 polygon=np.array([[0, 0], [3, 0], [3, 3], [0, 3]], np.float32),
                 hidden_polygon=np.array([[1.5, 0], [3, 0], [3, 3], [1.5, 3]], np.float32),
                 start=np.array([1.0, -0.5, 1.57], np.float32))
    bench = root / "bench"
    (bench / "images").mkdir(parents=True)
    ctx = [{"context": f"c{i:03d}", "room": "kitchen", "side": "left", "crop": [10, 5, 30, 25]} for i in range(2)]
    (bench / "contexts.jsonl").write_text("".join(json.dumps(c) + "\n" for c in ctx))
    for c in ctx:
        np.savez(bench / "images" / f"{c['context']}.npz", rgb=rng.integers(0, 255, (32, 40, 3), dtype=np.uint8))
    return {"results": res, "bench": bench, "gen": gen, "plan": plan, "ids": ids, "root": root}


@pytest.fixture(scope="module")
def written(planted):
    out = planted["root"] / "tables"
    skipped = []
    paths = tables.write_tables(planted["results"], out, skipped=skipped)
    return {"out": out, "paths": paths, "skipped": skipped}


def _csv(out: Path, name: str) -> tuple[list[str], list[list[str]]]:
    with open(out / f"{name}.csv") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _close(cell: str, value, tol=5e-4):
    if value is None:
        assert cell == "", f"expected undefined, got {cell!r}"
    else:
        assert cell != "" and abs(float(cell) - value) <= tol, f"{cell!r} != {value}"


def _mean(vals):
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def test_every_table_written_in_three_formats(written):
    names = {p.stem for p in written["paths"]}
    assert {n for n, _ in written["skipped"]} == SWEEP_TABLES
    assert {n for n, *_ in tables.TABLES} - SWEEP_TABLES == names
    for n in names:
        for ext in ("md", "csv", "tex"):
            assert (written["out"] / f"{n}.{ext}").stat().st_size > 0
    tex = (written["out"] / "gen_overall.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert rf"\textbf{{{ROOM_PRIOR_NAME}}}" in tex and r"\label{tab:gen_overall}" in tex
    tex = (written["out"] / "planning_ablation_room_delta.tex").read_text()
    assert r"$\Delta$ $d_{\rm tgt}$" in tex and "Δ" not in tex and "Living room" in tex


def test_gen_overall_cells_equal_planted(planted, written):
    _header, rows = _csv(written["out"], "gen_overall")
    by = {r[0]: r for r in rows}
    agg = planted["gen"]["room_prior"]["aggregate"]
    ki, ti = len(KS) - 1, TAUS.index(1.0)
    for j, v in enumerate([agg["D_sem"], agg["p_det"], agg["mOPR"][ki][ti], agg["bOPR"][ki][ti], agg["chamfer"],
                           agg["energy"]]):
        _close(by[ROOM_PRIOR_NAME][j + 1], v)
    _close(by["Unif. obj. prior"][1], 0.642)
    u = planted["gen"]["uniform"]["aggregate"]
    # the box baselines' p_det / D_sem / Chamfer are not applicable: blank although the report has numbers
    assert by["Unif. random"][1:3] == ["", ""] and by["Unif. random"][5] == ""
    _close(by["Unif. random"][4], u["bOPR"][ki][ti])
    _close(by["Unif. random"][6], u["energy"])
    md = (written["out"] / "gen_overall.md").read_text()
    assert "| Unif. random | -- | -- |" in md
    assert f"| {ROOM_PRIOR_NAME} | {agg['D_sem']:.3f} |" in md
    # the unmasked table prints everything the report holds
    _, rows = _csv(written["out"], "gen_all_methods")
    _close({r[0]: r for r in rows}["Unif. random"][3], u["p_det"])


@pytest.mark.parametrize("field,order", [("room", ROOMS), ("object", OBJECTS)])
def test_gen_breakdown_is_mean_over_group_tasks(planted, written, field, order):
    _, rows = _csv(written["out"], "gen_breakdown")
    label = {"room": "By scene", "object": "By object"}[field]
    got = {r[1]: r for r in rows if r[0] == label}
    ours = planted["gen"]["room_prior"]
    ki, ti = len(KS) - 1, 2
    names = {"room": {"bathroom": "Bathroom", "bedroom": "Bedroom", "kitchen": "Kitchen",
                      "living_room": "Living room", "office": "Office"}, "object": {"tv": "TV"}}[field]
    seen = 0
    for g in order:
        tids = [t for t, v in ours["tasks"].items() if v[field] == g]
        if not tids:
            continue
        seen += 1
        r = got[names.get(g, g)]
        assert int(r[2]) == len(tids)
        _close(r[3], ours["aggregate"]["D_sem_by_room"][g] if field == "room" else None)
        for col, f in ((4, "p_det"), (5, "chamfer"), (6, "energy")):
            _close(r[col], _mean(ours["tasks"][t][f] for t in tids))
        for col, m in ((7, "uniform"), (8, "centroid"), (9, "frontier"), (10, "room_prior")):
            _close(r[col], _mean(planted["gen"][m]["tasks"][t]["bOPR"][ki][ti] for t in tids))
    assert seen == len(got)


def test_budget_table_and_split_averages(planted, written):
    _, rows = _csv(written["out"], "app_bbox_budget")
    agg = planted["gen"]["room_prior"]["aggregate"]
    for i, k in enumerate(KS):
        r = rows[i]
        assert r[0] == f"K={k}" and int(r[1]) == 24
        for j in range(len(TAUS)):
            _close(r[2 + j], agg["bOPR"][i][j])
    oracle = {r[0]: r for r in rows}["GT oracle"]
    _close(oracle[4], planted["gen"]["gt_oracle"]["aggregate"]["bOPR"][-1][2])
    _, rows = _csv(written["out"], "main_task_averages")
    ours = planted["gen"]["room_prior"]["tasks"]
    for r, s in zip(rows, SPLITS):
        tids = [t for t, v in ours.items() if v["split"] == s]
        assert int(r[1]) == len(tids)
        _close(r[3], _mean(ours[t]["chamfer"] for t in tids))
        _close(r[9], _mean(planted["gen"]["gt_oracle"]["tasks"][t]["bOPR"][-1][2] for t in tids))


def test_bbox_gap_and_first_hit(planted, written):
    _, rows = _csv(written["out"], "app_bbox_object")
    ours = planted["gen"]["room_prior"]["tasks"]
    for r in rows:
        obj = {"TV": "tv"}.get(r[0], r[0])
        ts = [v for v in ours.values() if v["object"] == obj]
        gaps = [min([x for x in t["d"] if x is not None], default=np.inf) for t in ts]
        med = float(np.median(gaps))
        _close(r[2], med if np.isfinite(med) else None)
        firsts = [next((i + 1 for i, x in enumerate(t["d"]) if x is not None and x <= 0.5), None) for t in ts]
        firsts = [f for f in firsts if f is not None]
        _close(r[-1], float(np.median(firsts)) if firsts else None)


def test_first_hit_matches_coverage_kernel(planted, written):
    """Per-group coverage from per-task joint hits equals kernels.coverage.first_hit_coverage."""
    import jax.numpy as jnp

    from mdjax_kernels import coverage as cov_k

    _, rows = _csv(written["out"], "app_first_hit_object")  # objects: groups of 5 or 4 tasks, two compiles
    ours = planted["gen"]["room_prior"]["tasks"]
    assert len(rows) == len(OBJECTS)
    for r in rows:
        obj = {"TV": "tv"}.get(r[0], r[0])
        hits = np.array([v["joint_hit"] for v in ours.values() if v["object"] == obj])
        ref = cov_k.first_hit_coverage(jnp.asarray(hits), jnp.asarray(KS, jnp.int32))
        assert int(r[1]) == len(hits)
        for j in range(len(KS)):
            _close(r[2 + j], float(ref.coverage[j]))
        med = float(ref.median_first)
        _close(r[2 + len(KS)], med if np.isfinite(med) else None)
        _close(r[-1], float(ref.mean_hits))
    _, rows = _csv(written["out"], "app_first_hit_global")
    _close(rows[0][-1], 4.25)


def _pm(t, m, f):
    return t["methods"][m]["metrics"][f]


def test_planning_tables_equal_brute_force(planted, written):
    tasks = planted["plan"]["tasks"]
    _header, rows = _csv(written["out"], "planning_main")
    assert [r[0] for r in rows] == ["Uniform", "1-sample", ROOM_PRIOR_NAME, "GT oracle"]
    for r, m in zip(rows, PLAN_METHODS):
        for j, f in enumerate(("p_tgt", "p_coll", "d_tgt", "d_traj", "chi_gt", "c_f")):
            _close(r[1 + j], _mean(_pm(t, m, f) for t in tasks))
    _, rows = _csv(written["out"], "planning_ablation_visibility")
    for r in rows:
        split = {"Partially in crop": "partially_in_crop", "Not in crop": "not_in_crop"}[r[0].rsplit(" (", 1)[0]]
        m = {"Uniform": "uniform", "1-sample": "one_sample", ROOM_PRIOR_NAME: "room_prior", "GT oracle": "gt_oracle"}[r[1]]
        ts = [t for t in tasks if t["split"] == split]
        assert r[0].endswith(f"({len(ts)})")
        _close(r[-1], _mean(_pm(t, m, "safe_reach") for t in ts))
    _, rows = _csv(written["out"], "planning_ablation_room_delta")
    for r in rows:
        room = {"Living room": "living_room"}.get(r[0], r[0].lower())
        ts = [t for t in tasks if t["room"] == room]
        assert int(r[1]) == len(ts)
        _close(r[3], _mean(_pm(t, "room_prior", "p_coll") for t in ts))
        _close(r[8], float(np.mean([_pm(t, "room_prior", "d_tgt") - _pm(t, "uniform", "d_tgt") for t in ts])))
        assert r[8].startswith(("+", "-"))
    _, rows = _csv(written["out"], "planning_ablation_gate_split")
    assert {r[1] for r in rows} == {"Uniform", "1-sample", ROOM_PRIOR_NAME}
    n_pass = sum(t["gate_group"] == "pass" for t in tasks)
    assert rows[0][0] == f"VLM pass ({n_pass})"


def test_paired_tables_equal_summary(planted, written):
    paired = planted["plan"]["summary"]["paired"]
    _, rows = _csv(written["out"], "planning_ablation_paired_counts")
    c = paired["room_prior_vs_uniform"]["counts"]
    assert rows[0][0] == "Ours vs. Uniform"
    assert rows[0][1] == f"{c['lower_d_tgt']}/24" and int(rows[0][5]) == c["new_coll"]
    assert int(rows[1][-1]) == paired["room_prior_vs_one_sample"]["counts"]["lose_safe"]
    _, rows = _csv(written["out"], "planning_ablation_paired_bootstrap")
    r = next(r for r in rows if r[0] == "Ours - 1-sample" and r[1] == "C_f")
    _close(r[4], paired["room_prior_vs_one_sample"]["bootstrap"]["c_f"]["mean_delta"])
    assert r[5] == "-1.250" and r[6] == "+0.500" and r[2] == "+"
    _, rows = _csv(written["out"], "planning_ablation_outcome_transitions")
    tab = paired["room_prior_vs_uniform"]["transitions"]["table"]
    assert [[int(x) for x in r[2:]] for r in rows[:4]] == tab
    assert [r[1] for r in rows[:4]] == list(CATS)


def test_runtime_table(planted, written):
    _, rows = _csv(written["out"], "runtime")
    tasks = planted["plan"]["tasks"]
    for r, m in zip(rows, PLAN_METHODS):
        tot = [1e3 * (t["runtime_s"]["roadmap_build"] + sum(t["runtime_s"][m].values())) for t in tasks]
        _close(r[1], float(np.mean(tot)), tol=5e-3)
        _close(r[2], float(np.median(tot)), tol=5e-3)
        _close(r[4], float(np.mean([1e3 * t["runtime_s"][m]["search"] for t in tasks])), tol=5e-3)
    _, rows = _csv(written["out"], "runtime_stages")
    assert rows == [["generate", "1.500"], ["plan/total", "2.000"]]


def test_missing_inputs_skip(tmp_path, planted):
    skipped = []
    assert tables.write_tables(tmp_path / "nothing", tmp_path / "t0", skipped=skipped) == []
    assert {n for n, _ in skipped} == {n for n, *_ in tables.TABLES}
    # only the room-prior gen report, no per-sample hits, no gate groups: the rest skip, its tables stay
    res = tmp_path / "results"
    (res / "gen").mkdir(parents=True)
    ours = json.loads(json.dumps(planted["gen"]["room_prior"]))
    for t in ours["tasks"].values():
        del t["joint_hit"]
    (res / "gen" / "room_prior.json").write_text(json.dumps(ours))
    plan = json.loads(json.dumps(planted["plan"]))
    for t in plan["tasks"]:
        t["gate_group"] = None
    (res / "plan.json").write_text(json.dumps(plan))
    skipped = []
    paths = tables.write_tables(res, tmp_path / "t1", skipped=skipped)
    names = {n for n, _ in skipped}
    assert names == {"app_first_hit_scene", "app_first_hit_object", "planning_ablation_gate_split", "runtime_stages"} | SWEEP_TABLES
    assert {"gen_overall", "gen_breakdown", "planning_main"} <= {p.stem for p in paths}
    _, rows = _csv(tmp_path / "t1", "gen_breakdown")
    assert all(r[7:10] == ["", "", ""] for r in rows)  # no baseline reports: their columns undefined
    skipped = []
    paths = figures.write_figures(res, None, tmp_path / "f1", skipped=skipped, dpi=40)
    assert {n for n, _ in skipped} == {"plans", "doorway_views"} | SWEEP_FIGURES
    assert len(paths) == len(figures.FIGURES) - 2 - len(SWEEP_FIGURES)


def test_figures_are_pngs(planted, tmp_path):
    from PIL import Image

    skipped = []
    paths = figures.write_figures(planted["results"], planted["bench"], tmp_path, skipped=skipped, dpi=60)
    assert {n for n, _ in skipped} == SWEEP_FIGURES
    assert {p.stem for p in paths} == {n for n, _ in figures.FIGURES} - SWEEP_FIGURES
    for p in paths:
        assert p.suffix == ".png" and p.stat().st_size > 0
        with Image.open(p) as im:
            im.verify()
        with Image.open(p) as im:
            assert im.format == "PNG" and min(im.size) > 50


def test_best_distance_and_plan_pick(planted):
    rep = planted["gen"]["room_prior"]
    got = figures.best_distance_by_k(rep)
    for j, k in enumerate(KS):
        best = [min([x for x in t["d"][:k] if x is not None], default=np.inf) for t in rep["tasks"].values()]
        best = [b for b in best if np.isfinite(b)]
        assert got[j] == pytest.approx(float(np.median(best)))
        assert figures.best_distance_by_k(rep, "mean")[j] == pytest.approx(float(np.mean(best)))
    tasks = planted["plan"]["tasks"]
    ids = [t["task_id"] for t in tasks]
    pick = figures.pick_plan_tasks(tasks, ids, 4)
    assert len(pick) == 4 and len(set(pick)) == 4
    reach = [i for i in pick if _pm(next(t for t in tasks if t["task_id"] == i), "room_prior", "p_tgt") > 0.5]
    assert len(reach) == 2


@pytest.mark.slow  # a fresh interpreter importing mdjax (jax): ~5 s alone, much more on a loaded machine
def test_cli(planted, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "paper_tables.py"), "--results",
                        str(planted["results"]), "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, check=False)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "planning_main.csv").is_file()
    assert set(r.stdout.strip().split("skipped: ", 1)[1].split(", ")) == SWEEP_TABLES
