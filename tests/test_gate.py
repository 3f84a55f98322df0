"""The gate study (mdjax.synthdoor.gate): scores, groups, breakpoints, accounting, ECE,
calibration, and the study's files — each against an independent reference."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mdjax.synthdoor import gate as G
from mdjax.synthdoor.prior import prior_matrix
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES, DEFAULT_VOCAB


def _rand_posterior(rng, n, scale=1.5):
    z = rng.normal(0, scale, (n, len(ROOMS)))
    p = np.exp(z - z.max(1, keepdims=True))
    return p / p.sum(1, keepdims=True)


# -- scores --------------------------------------------------------------------
def test_scores_match_brute_force_loop():
    rng = np.random.default_rng(0)
    post = _rand_posterior(rng, 40)
    obj = rng.integers(0, 10, 40)
    pi = rng.uniform(size=(10, 5))
    got = G.gate_scores(post, obj, prior=pi)
    for n in range(40):
        ref = 0.0
        for r in range(5):
            ref += post[n, r] * pi[obj[n], r]
        assert got[n] == pytest.approx(ref, rel=1e-12)
    # default table: a one-hot posterior gives π(o | r) itself
    onehot = np.eye(5)[[2]].repeat(10, 0)
    np.testing.assert_allclose(G.gate_scores(onehot, np.arange(10)), prior_matrix()[:, 2])


def test_calibrated_scores_identity_at_prior_and_unit_temperature():
    rng = np.random.default_rng(1)
    post, obj = _rand_posterior(rng, 30), rng.integers(0, 10, 30)
    ident = G.Calibration(table=prior_matrix(), temperature=1.0, loss_initial=0, loss_final=0, steps=1, lr=1, l2=0)
    np.testing.assert_allclose(G.calibrated_scores(post, obj, ident), G.gate_scores(post, obj), atol=1e-12)
    # T → 0 picks the arg-max room
    sharp = G.Calibration(table=prior_matrix(), temperature=1e-4, loss_initial=0, loss_final=0, steps=1, lr=1, l2=0)
    np.testing.assert_allclose(G.calibrated_scores(post, obj, sharp), prior_matrix()[obj, post.argmax(1)], atol=1e-6)


# -- groups, breakpoints, accounting ---------------------------------------------
def _random_queries(rng, n):
    s = rng.uniform(size=n)
    s[: n // 10] = rng.choice(G.GAMMAS, n // 10)        # exact ties with thresholds
    return s, rng.uniform(size=n) < 0.3, rng.uniform(size=n) < 0.7


def test_breakpoints_match_brute_force_loop():
    rng = np.random.default_rng(2)
    s, y, pl = _random_queries(rng, 500)
    rows = G.gamma_sweep(s, y, pl, G.GAMMAS)
    for row in rows:
        g = row["gamma"]
        ref = {"active": 0, "skipped_absent": 0, "gt_fallback": 0, "plausible_gen": 0, "unlikely_gen": 0}
        for si, yi, pi in zip(s, y, pl):
            if yi:
                ref["active"] += 1
                if si < g:
                    ref["gt_fallback"] += 1
            elif si >= g:
                ref["active"] += 1
                ref["plausible_gen" if pi else "unlikely_gen"] += 1
            else:
                ref["skipped_absent"] += 1
        assert {k: row[k] for k in ref} == ref
        assert row["active"] + row["skipped_absent"] == 500
    # γ = 0 keeps everything: no fallback, no skip
    assert rows[0]["gamma"] == 0 and rows[0]["skipped_absent"] == 0 and rows[0]["gt_fallback"] == 0


def test_accounting_matches_brute_force_loop():
    rng = np.random.default_rng(3)
    s, y, pl = _random_queries(rng, 300)
    keys = rng.choice(ROOMS, 300)
    groups = G.gate_groups(s, y, pl, 0.4)
    rows = {r["key"]: r for r in G.gate_accounting(s, groups, keys, ROOMS)}
    for room in list(ROOMS) + ["total"]:
        idx = [i for i in range(300) if room == "total" or keys[i] == room]
        npass = sum(s[i] >= 0.4 for i in idx)
        tp = sum(y[i] and s[i] >= 0.4 for i in idx)
        gt = sum(y[i] for i in idx)
        unl = sum((not y[i]) and s[i] >= 0.4 and not pl[i] for i in idx)
        good = sum(s[i] >= 0.4 and (y[i] or pl[i]) for i in idx)
        r = rows[room]
        assert (r["queries"], r["gt"], r["pass"], r["tp"], r["fn"], r["unlikely"]) == (
            len(idx), gt, npass, tp, gt - tp, unl)
        assert r["gt_recall"] == pytest.approx(tp / gt)
        assert r["plausibility_precision"] == pytest.approx(good / npass)
        assert r["mean_score"] == pytest.approx(np.mean([s[i] for i in idx]))
    # empty denominators are undefined, not 0
    empty = G.gate_accounting(np.array([0.1]), np.array(["skipped_absent"], object), np.array(["office"]), ["office"])
    assert empty[0]["gt_recall"] is None and empty[0]["plausibility_precision"] is None


# -- ECE / log-loss --------------------------------------------------------------
def test_ece_hand_computed():
    p = np.array([0.05, 0.15, 0.15, 0.95, 1.0])
    y = np.array([0, 1, 0, 1, 1], bool)
    # bins (10, equal width): [0, .1): {.05 | 0} -> |0 - .05|; [.1, .2): {.15, .15 | 1, 0} -> |.5 - .15|;
    # [.9, 1]: {.95, 1.0 | 1, 1} -> |1 - .975|
    expected = (1 * 0.05 + 2 * 0.35 + 2 * 0.025) / 5
    assert G.expected_calibration_error(p, y, bins=10) == pytest.approx(expected, abs=1e-12)
    # one bin: |mean(y) - mean(p)|
    assert G.expected_calibration_error(p, y, bins=1) == pytest.approx(abs(0.6 - p.mean()), abs=1e-12)
    r = G.reliability_bins(p, y, bins=10)
    assert r["count"].tolist() == [1, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    # a perfectly calibrated constant forecast
    assert G.expected_calibration_error(np.full(4, 0.25), np.array([1, 0, 0, 0], bool)) == pytest.approx(0.0)


def test_log_loss_closed_form():
    p, y = np.array([0.8, 0.3, 0.0]), np.array([1, 0, 0], bool)
    expected = -(np.log(0.8) + np.log(0.7) + np.log(1 - G.LOGLOSS_EPS)) / 3
    assert G.log_loss(p, y) == pytest.approx(expected, rel=1e-12)


# -- calibration ---------------------------------------------------------------
def _planted(seed, contexts=2000, temperature=0.5):
    rng = np.random.default_rng(seed)
    table = rng.uniform(0.1, 0.9, (10, 5))
    post_c = _rand_posterior(rng, contexts, scale=1.5)
    post = post_c.repeat(10, 0)
    obj = np.tile(np.arange(10), contexts)
    z = np.log(post) / temperature
    w = np.exp(z - z.max(1, keepdims=True))
    w /= w.sum(1, keepdims=True)
    q = np.einsum("nr,nr->n", w, table[obj])
    y = rng.uniform(size=len(q)) < q
    groups = np.arange(contexts).repeat(10)
    return table, post, obj, y, groups, q


def test_calibration_recovers_planted_temperature_and_table():
    table, post, obj, y, _, _ = _planted(0)
    cal = G.calibrate(post, obj, y, l2=1e-4, steps=600)
    assert cal.loss_final <= cal.loss_initial
    # tolerances: the spread of the estimate over planted seeds 0..4 is T 0.495..0.578, max cell error < 0.1
    assert cal.temperature == pytest.approx(0.5, abs=0.1)
    err = np.abs(cal.table - table)
    assert err.mean() < 0.04 and err.max() < 0.15
    # and it beats the uncalibrated prior on fresh data drawn from the same model
    t2, post2, obj2, y2, _, _ = _planted(0, contexts=500)
    assert np.allclose(t2, table)
    after = G.log_loss(G.calibrated_scores(post2, obj2, cal), y2)
    before = G.log_loss(G.gate_scores(post2, obj2), y2)
    assert after < before


def test_calibration_is_deterministic_and_cv_prefers_weak_penalty_with_much_data():
    _, post, obj, y, groups, _ = _planted(1, contexts=300)
    a = G.calibrate(post, obj, y, l2=(0.01, 10.0), groups=groups, folds=3, steps=300)
    b = G.calibrate(post, obj, y, l2=(0.01, 10.0), groups=groups, folds=3, steps=300)
    assert a.temperature == b.temperature and np.array_equal(a.table, b.table) and a.cv_loss == b.cv_loss
    # the planted table is far from the prior: the strong penalty must lose held-out log-loss
    assert a.cv_loss[0.01] < a.cv_loss[10.0] and a.l2 == 0.01


def test_split_is_by_context_seeded_and_disjoint():
    ids = [f"c{i:03d}" for i in range(37)]
    a, b = G.split_contexts(ids * 3, 0.5, 7), G.split_contexts(ids, 0.5, 7)
    assert a == b and set(a) == set(ids)
    cal = [c for c, v in a.items() if v == "calibration"]
    assert len(cal) == round(0.5 * 37)
    assert G.split_contexts(ids, 0.5, 8) != a


# -- the study on a small benchmark written here ------------------------------------
def _write_bench(d: Path, contexts: int = 20, seed: int = 0) -> list[dict]:
    """A SynthDoor-shaped directory: queries.jsonl, contexts.jsonl and visible/<c>.npy."""
    rng = np.random.default_rng(seed)
    pi = prior_matrix()
    (d / "visible").mkdir(parents=True)
    queries, recs = [], []
    for i in range(contexts):
        cid, room = f"c{i:03d}", ROOMS[i % 5]
        r = ROOMS.index(room)
        present = rng.uniform(size=10) < pi[:, r]
        seen = present & (rng.uniform(size=10) < 0.5)
        pts = [np.c_[rng.uniform(size=(12, 3)), np.full(12, DEFAULT_VOCAB.label_of(DEFAULT_CLASSES[o]))]
               for o in np.flatnonzero(seen)] + [np.c_[rng.uniform(size=(30, 3)), np.zeros(30)]]
        np.save(d / "visible" / f"{cid}.npy", np.concatenate(pts).astype(np.float32))
        recs.append({"context": cid, "room": room, "visible": f"visible/{cid}.npy", "images": f"images/{cid}.npz"})
        for o, name in enumerate(DEFAULT_CLASSES):
            ids = [f"{cid}_{name}_0"] if present[o] else []
            queries.append({"query_id": f"{cid}_{name}", "context": cid, "room": room, "side": "left",
                            "object": name, "gt_present": bool(present[o]), "plausibility": float(pi[o, r]),
                            "num_instances": len(ids), "task_ids": ids, "splits": []})
    (d / "queries.jsonl").write_text("".join(json.dumps(q) + "\n" for q in queries))
    (d / "contexts.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return queries


STUDY = {"progress": False, "steps": 200, "l2": 0.1}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("gate")
    queries = _write_bench(root / "bench")
    summary = G.gate_study(root / "bench", root / "out", **STUDY)
    return root, queries, summary


def test_study_files_and_decisions(study):
    root, queries, summary = study
    out = root / "out"
    for f in summary["files"]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]       # no temporaries left
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    dec = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert [d["query_id"] for d in dec] == [q["query_id"] for q in queries]
    for d in dec:
        assert d["kept"] == (d["group"] != "skipped_absent")
        assert d["gt_present"] is False or d["kept"]                          # GT-present always kept
        assert d["group"] == ("gt_pass" if d["gt_present"] and d["score"] >= 0.4 else d["group"])
    # one split per context, never both
    by_ctx = {}
    for d in dec:
        by_ctx.setdefault(d["context"], set()).add(d["split"])
    assert all(len(v) == 1 for v in by_ctx.values())
    # the operating point row equals a recount of the decisions
    op = summary["operating_point"]
    assert op["gt_fallback"] == sum(d["group"] == "gt_fallback" for d in dec)
    assert op["skipped_absent"] == sum(not d["kept"] for d in dec)
    assert (out / "gate_sweep.tex").read_text().count(r"\toprule") == 1
    ev = summary["calibration"]["evaluation"]
    sev = [d for d in dec if d["split"] == "evaluation"]
    assert ev["queries"] == len(sev)
    assert ev["ece_before"] == pytest.approx(G.expected_calibration_error(
        np.array([d["score"] for d in sev]), np.array([d["gt_present"] for d in sev])), abs=1e-5)


def test_study_posterior_backend_hook(tmp_path, study):
    root, queries, _ = study
    calls = []

    def oracle(rec):                     # a backend that knows the true room: s = π(o | r*)
        calls.append(rec["context"])
        assert rec["visible_points"].shape[1] == 4 and Path(rec["bench_dir"]).is_dir()
        return np.eye(5)[ROOMS.index(rec["room"])]

    oracle.name = "oracle_room"
    s = G.gate_study(root / "bench", tmp_path / "o", **STUDY, posterior_fn=oracle)
    assert sorted(calls) == sorted({q["context"] for q in queries}) and s["posterior"] == "oracle_room"
    dec = [json.loads(line) for line in (tmp_path / "o" / "decisions.jsonl").read_text().splitlines()]
    np.testing.assert_allclose([d["score"] for d in dec], [q["plausibility"] for q in queries], atol=1e-6)
    # with s = π(o | r*), no room-unlikely query can pass any γ > 0
    assert all(r["unlikely_gen"] == 0 for r in s["breakpoints"] if r["gamma"] > 0)


def test_study_writes_figures_atomically(tmp_path, study, monkeypatch):
    root, _, _ = study
    out = tmp_path / "o"
    G.gate_study(root / "bench", out, **STUDY)
    before = (out / "heatmaps.png").read_bytes()
    from matplotlib.figure import Figure

    def broken(self, fname, **kw):       # writes garbage into the target path, then fails
        Path(fname).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError):
        G.gate_study(root / "bench", out, **STUDY)
    assert (out / "heatmaps.png").read_bytes() == before
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("kw, field", [({"gamma": 1.5}, "gamma"), ({"gamma": -0.1}, "gamma"),
                                       ({"gammas": (0.2, 1.2)}, "gammas"), ({"gammas": ()}, "gammas"),
                                       ({"calibration_fraction": 1.0}, "calibration_fraction"),
                                       ({"posterior_fn": lambda rec: np.ones(3)}, "posterior_fn")])
def test_bad_arguments_name_the_field(study, tmp_path, kw, field):
    root, _, _ = study
    with pytest.raises(ValueError, match=field):
        G.gate_study(root / "bench", tmp_path / "o", **{**STUDY, **kw})


def test_missing_files_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="bench"):
        G.gate_study(tmp_path / "nope", tmp_path / "o", progress=False)
    _write_bench(tmp_path / "b", contexts=3)
    (tmp_path / "b" / "queries.jsonl").unlink()
    with pytest.raises(ValueError, match="bench.*queries.jsonl"):
        G.gate_study(tmp_path / "b", tmp_path / "o", progress=False)
    _write_bench(tmp_path / "c", contexts=3)
    (tmp_path / "c" / "visible" / "c001.npy").unlink()
    with pytest.raises(ValueError, match="bench.*c001"):
        G.gate_study(tmp_path / "c", tmp_path / "o", progress=False)


def test_bad_arrays_name_the_field():
    with pytest.raises(ValueError, match="posterior"):
        G.gate_scores(np.ones((3, 4)), np.zeros(3, int))
    with pytest.raises(ValueError, match="objects"):
        G.gate_scores(np.ones((3, 5)) / 5, np.array([0, 1, 10]))
    with pytest.raises(ValueError, match="bins"):
        G.expected_calibration_error(np.array([0.5]), np.array([True]), bins=0)
    with pytest.raises(ValueError, match="prob"):
        G.expected_calibration_error(np.array([1.5]), np.array([True]))
    with pytest.raises(ValueError, match="l2"):
        G.calibrate(np.ones((2, 5)) / 5, np.array([0, 1]), np.array([True, False]), l2=-1.0)
