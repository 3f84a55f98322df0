"""The 'worlds needed vs target width' output on planted per-world detection indicators: its stopping N
equal :func:`mdjax.bounds.stopping_time` of :func:`mdjax.bounds.betting_cs` run directly on each task's
stream, its quartiles are the order statistics counted by hand, its Hoeffding column the closed form."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from mdjax.bounds import betting_cs, stopping_time
from mdjax.reproduce import anytime as AT

N = 60


def _planted(rng):
    """Five tasks (rows): all detected, none, a fair coin, p = 0.9, one miss in the first world."""
    x = np.stack([np.ones(N), np.zeros(N), rng.random(N) < 0.5, rng.random(N) < 0.9, np.r_[0, np.ones(N - 1)]])
    return x.astype(bool)


def _write_run(out, x, *, method="room_prior", ids=None, p_det=None):
    ids = ids or [f"c{i:03d}_chair_0" for i in range(len(x))]
    g = out / "state" / "gen" / method
    g.mkdir(parents=True)
    np.savez(g / "shard_000.npz", detected=x[:3], d=np.zeros((3, N), np.float32))
    np.savez(g / "shard_001.npz", detected=x[3:], d=np.zeros((len(x) - 3, N), np.float32))
    (out / "results" / "gen").mkdir(parents=True)
    p = x.mean(1) if p_det is None else p_det
    (out / "results" / "gen" / f"{method}.json").write_text(
        json.dumps({"tasks": {i: {"p_det": float(v)} for i, v in zip(ids, p)}}))
    return ids


def test_numbers_equal_the_stopping_time_computed_directly(tmp_path):
    x = _planted(np.random.default_rng(7))
    ids = _write_run(tmp_path, x)
    paths = AT.write_anytime(tmp_path)
    assert {p.name for p in paths} == {"anytime_worlds_needed.csv", "anytime_worlds_needed.json",
                                       "anytime_worlds_needed.png"}
    got = json.loads((tmp_path / "tables" / "anytime_worlds_needed.json").read_text())
    assert list(got["methods"]) == ["room_prior"]            # perception absent: left out, not invented
    r = got["methods"]["room_prior"]
    assert r["task_ids"] == ids and r["N"] == N
    rows = list(csv.DictReader((tmp_path / "tables" / "anytime_worlds_needed.csv").read_text().splitlines()))
    assert len(rows) == len(AT.EPS)
    for j, eps in enumerate(AT.EPS):
        direct = []
        for i in range(len(x)):
            lo, hi = betting_cs(x[i].astype(float), AT.DELTA)
            direct.append(stopping_time(lo, hi, eps)[0])
        assert r["n_stop"][j] == direct
        # by hand: never reached ranks last; the q-quantile is the ceil(q T)-th smallest
        ranked = sorted(direct, key=lambda n: (n == 0, n))
        want = []
        for q in (0.25, 0.5, 0.75):
            v = ranked[math.ceil(q * len(ranked)) - 1]
            want.append(f">{N}" if v == 0 else str(v))
        row = rows[j]
        assert float(row["eps_full_width"]) == eps
        assert [row["q25_worlds"], row["median_worlds"], row["q75_worlds"]] == want
        assert int(row["tasks_reached"]) == sum(n > 0 for n in direct)
        # fixed-N Hoeffding for full width eps: half-width eps/2, N = ceil(log(2/delta) / (2 (eps/2)^2))
        assert int(row["hoeffding_fixed_N"]) == math.ceil(math.log(2 / AT.DELTA) / (2 * (eps / 2) ** 2))
    # the constant streams are decided early, the fair coin is the slowest (never below 0.3 within 60)
    wide = AT.EPS.index(0.5)
    assert 0 < r["n_stop"][wide][0] < N and 0 < r["n_stop"][wide][1] < N
    assert r["n_stop"][AT.EPS.index(0.3)][2] == 0


def test_indicators_that_disagree_with_p_det_are_refused(tmp_path):
    x = _planted(np.random.default_rng(1))
    _write_run(tmp_path, x, p_det=np.full(len(x), 0.5))
    with pytest.raises(ValueError, match="p_det"):
        AT.write_anytime(tmp_path)


def test_a_run_without_either_source_writes_nothing(tmp_path):
    assert AT.write_anytime(tmp_path) == []
