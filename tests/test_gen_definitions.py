"""eval gen definitions that follow the paper, against planted ground truth and reference libraries:
d against the task's own GT box, energy centres, task-level / family-wise / anytime intervals."""

from __future__ import annotations

import numpy as np
import pytest
from statsmodels.stats.proportion import proportion_confint

from mdjax import Worlds, bounds
from mdjax.baselines import render_box
from mdjax.generative import GenConfig, evaluate_gen
from mdjax.tasks import parse_task
from mdjax.worlds import pad_clouds

A = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]          # the task's own chair (box 0)
B = [5.0, 0.0, 0.0, 6.0, 1.0, 1.0]          # another chair in the same room
NEAR_A = [1.5, 0.0, 0.0, 2.5, 1.0, 1.0]     # a generated chair 0.5 m from A


def _task(tid="t0", context=None, boxes=(A, B)):
    obj = {"task_id": tid, "room": "bedroom", "object": "chair", "gt_boxes": [list(b) for b in boxes]}
    if context is not None:
        obj["context"] = context
    return parse_task(obj)


def _worlds(clouds_per_task):
    m = max(len(c) for cl in clouds_per_task for c in cl)
    return Worlds.from_numpy(np.stack([pad_clouds(cl, m) for cl in clouds_per_task]))


@pytest.fixture(scope="module")
def several_chairs():
    chair = _task().label
    w1 = render_box(B, chair)                                        # only the *other* chair
    w2 = np.concatenate([render_box(B, chair), render_box(NEAR_A, chair)])
    return [_task()], _worlds([[w1, w2]])


def test_d_is_against_the_tasks_own_box_by_default(several_chairs):
    tasks, worlds = several_chairs
    cfg = dict(ks=(1, 2), taus=(0.25, 1.0), chamfer="none", num_resamples=20)
    inst = evaluate_gen(tasks, worlds, config=GenConfig(**cfg), progress=False)
    cls = evaluate_gen(tasks, worlds, config=GenConfig(d_target="class", **cfg), progress=False)
    # own box: world 1's chair is 4 m from A, world 2's nearest component 0.5 m (the old behaviour scored 0, 0)
    np.testing.assert_allclose(inst["tasks"]["t0"]["d"], [4.0, 0.5], atol=1e-5)
    np.testing.assert_allclose(cls["tasks"]["t0"]["d"], [0.0, 0.0], atol=1e-5)
    assert inst["config"]["d_target"] == "instance" and cls["config"]["d_target"] == "class"
    assert inst["aggregate"]["bOPR"][1] == [0.0, 1.0] and cls["aggregate"]["bOPR"][1] == [1.0, 1.0]
    # energy: GT centre of box 0 with the component nearest box 0, in both modes (closed form)
    c_star = np.array([0.5, 0.5, 0.5])
    c = np.array([[5.5, 0.5, 0.5], [2.0, 0.5, 0.5]])
    nrg = np.mean(np.linalg.norm(c - c_star, axis=1)) - np.linalg.norm(c[0] - c[1]) / 4.0
    fair = np.mean(np.linalg.norm(c - c_star, axis=1)) - np.linalg.norm(c[0] - c[1]) / 2.0
    for r in (inst, cls):
        assert r["tasks"]["t0"]["energy"] == pytest.approx(nrg, abs=1e-4)
        assert r["tasks"]["t0"]["energy_fair"] == pytest.approx(fair, abs=1e-4)
    assert "not comparable" in inst["aggregate"]["energy_note"]


def test_deterministic_worlds_have_no_monte_carlo_interval(several_chairs):
    tasks, worlds = several_chairs
    one = Worlds.from_numpy(np.asarray(worlds.points)[:, :1])
    r = evaluate_gen(tasks, one, config=GenConfig(deterministic=True, chamfer="none", num_resamples=20),
                     progress=False)
    assert r["K"] == [1]
    assert r["aggregate"]["p_det_interval"]["lo"] is None
    assert r["aggregate"]["intervals"]["mOPR"]["mc_worlds"]["lo"] is None
    assert r["tasks"]["t0"]["p_det_interval"]["lo"] is None and r["tasks"]["t0"]["p_det_interval_family"] is None
    assert r["aggregate"]["intervals"]["p_det"]["tasks"]["covers"] == "tasks"
    with pytest.raises(ValueError, match="^deterministic"):     # two different worlds are not one hypothesis
        evaluate_gen(tasks, worlds, config=GenConfig(ks=(1, 2), deterministic=True, chamfer="none"), progress=False)
    # identical copies (a tiled one-hypothesis baseline): values of one world, no interval, no U-statistic
    tiled = Worlds.from_numpy(np.repeat(np.asarray(worlds.points)[:, 1:], 5, axis=1))
    rt = evaluate_gen(tasks, tiled, config=GenConfig(ks=(1, 5), deterministic=True, chamfer="none",
                                                     num_resamples=20), progress=False)
    assert rt["aggregate"]["p_det_interval"]["lo"] is None and rt["tasks"]["t0"]["energy_fair"] is None
    assert rt["tasks"]["t0"]["energy"] == pytest.approx(np.linalg.norm([1.5, 0, 0]), abs=1e-4)


def test_seeds_are_pooled_before_the_interval(several_chairs):
    from mdjax.generative import per_sample_statistics, pool_seed_reports, summary_intervals
    from mdjax.registry import METRICS

    tasks, _ = several_chairs
    chair = tasks[0].label
    empty = np.zeros((0, 4), np.float32)
    hit = render_box(NEAR_A, chair)
    seeds = [[hit, empty, empty, hit], [hit, hit, hit, empty]]          # 2 + 3 detections of 8 pooled worlds
    cfg = GenConfig(ks=(1, 4), chamfer="none", interval="clopper_pearson", num_resamples=20).validated(4)
    metrics = tuple(METRICS)
    stats = [per_sample_statistics(tasks, _worlds([w]), cfg, metrics, progress=False) for w in seeds]
    r = pool_seed_reports(tasks, stats, cfg, metrics)
    lo, hi = proportion_confint(5, 8, alpha=0.05, method="beta")
    iv = r["aggregate"]["p_det_interval"]
    assert r["aggregate"]["p_det"] == pytest.approx(5 / 8) and r["aggregate"]["num_seeds"] == 2
    assert iv["lo"] == pytest.approx(lo, abs=1e-9) and iv["hi"] == pytest.approx(hi, abs=1e-9)
    # not the average of the per-seed endpoints
    e = [proportion_confint(k, 4, alpha=0.05, method="beta") for k in (2, 3)]
    assert abs(iv["lo"] - np.mean([a for a, _ in e])) > 0.05
    s = summary_intervals(r)
    assert s["p_det"]["mc_worlds"] == [iv["lo"], iv["hi"]] and s["mOPR"]["value"] == r["aggregate"]["mOPR"][-1][-1]


@pytest.fixture(scope="module")
def clustered():
    """Six tasks in three contexts; task i detects its chair in a planted number of its 40 worlds."""
    rng = np.random.default_rng(0)
    tasks = [_task(f"t{i}", context=f"c{i // 2}", boxes=(A,)) for i in range(6)]
    chair = tasks[0].label
    n = 40
    k = [40, 31, 20, 12, 3, 0]
    empty = np.zeros((0, 4), np.float32)
    clouds = []
    for ki in k:
        order = rng.permutation(n)
        clouds.append([render_box(NEAR_A, chair, spacing=0.5) if order[i] < ki else empty for i in range(n)])
    return tasks, _worlds(clouds), k, n


def test_family_wise_intervals_are_bonferroni_and_match_statsmodels(clustered):
    tasks, worlds, k, n = clustered
    r = evaluate_gen(tasks, worlds, config=GenConfig(ks=(1, 40), interval="clopper_pearson", chamfer="none",
                                                     num_resamples=50), progress=False)
    fam = r["aggregate"]["families"]["per_task_p_det"]
    assert fam["size"] == 6 and fam["covers"] == "family_wise" and fam["per_member_delta"] == pytest.approx(0.05 / 6)
    for i, t in enumerate(tasks):
        tr = r["tasks"][t.task_id]
        lo, hi = proportion_confint(k[i], n, alpha=0.05 / 6, method="beta")
        assert tr["p_det_interval_family"]["lo"] == pytest.approx(lo, abs=1e-9)
        assert tr["p_det_interval_family"]["hi"] == pytest.approx(hi, abs=1e-9)
        lo1, hi1 = proportion_confint(k[i], n, alpha=0.05, method="beta")
        assert tr["p_det_interval"]["lo"] == pytest.approx(lo1, abs=1e-9)
        assert tr["p_det_interval"]["covers"] == "mc_worlds"


def test_task_intervals_resample_the_context_clusters(clustered):
    tasks, worlds, k, n = clustered
    base = dict(ks=(1, 40), chamfer="none", num_resamples=4000)
    r = evaluate_gen(tasks, worlds, config=GenConfig(**base), progress=False)
    iv = r["aggregate"]["intervals"]["p_det"]["tasks"]
    assert iv["cluster_field"] == "context" and iv["num_clusters"] == 3 and iv["covers"] == "tasks"
    # brute force: the percentile interval of the mean over all 3^3 equally likely cluster resamples
    per_ctx = np.array(k).reshape(3, 2) / n
    means = [per_ctx[[a, b, c]].mean() for a in range(3) for b in range(3) for c in range(3)]
    assert iv["lo"] == pytest.approx(np.quantile(means, 0.025, method="inverted_cdf"), abs=0.06)
    assert iv["hi"] == pytest.approx(np.quantile(means, 0.975, method="inverted_cdf"), abs=0.06)
    t = evaluate_gen(tasks, worlds, config=GenConfig(cluster="task", **base), progress=False)
    assert t["aggregate"]["intervals"]["p_det"]["tasks"]["num_clusters"] == 6
    with pytest.raises(ValueError, match="^cluster"):
        evaluate_gen(tasks, worlds, config=GenConfig(cluster="colour", **base), progress=False)


def test_stop_width_reports_the_anytime_stop(clustered):
    tasks, worlds, k, n = clustered
    r = evaluate_gen(tasks, worlds, config=GenConfig(ks=(1, 40), chamfer="none", num_resamples=20,
                                                     stop_width=0.45), progress=False)
    det = (np.round(np.asarray(worlds.points)[..., 3]) == tasks[0].label).any(-1).astype(float)   # [T N]
    lo, hi = bounds.betting_cs(det, 0.05)
    for i, t in enumerate(tasks):
        s = r["tasks"][t.task_id]["stopping"]["p_det"]
        w = hi[i] - lo[i]
        first = int(np.argmax(w <= 0.45)) + 1 if (w <= 0.45).any() else None
        assert s["n_stop"] == first
        if first is not None:
            assert s["hi"] - s["lo"] <= 0.45 and s["lo"] <= k[i] / n + 0.3
    assert r["aggregate"]["stopping"]["p_det"]["num_stopped"] == sum(
        (hi[i] - lo[i] <= 0.45).any() for i in range(6))
    with pytest.raises(ValueError, match="^stop_width"):
        evaluate_gen(tasks, worlds, config=GenConfig(ks=(1,), chamfer="none", stop_width=0.0), progress=False)
