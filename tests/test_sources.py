"""The world-source registry: lookup errors, flags, the one fusion and capping path, the
deterministic contract, the built-in sources against the functions they wrap, a toy source."""

from __future__ import annotations

import numpy as np
import pytest

from mdjax import baselines as B
from mdjax.sources import SOURCES, SourceRegistry, cap_world
from mdjax.synthdoor import generator as G
from mdjax.synthdoor import sampler as S

BUILTIN = ("room_prior", "noisy_oracle", "no_generation", "uniform", "centroid", "frontier", "object_everywhere",
           "everything_everywhere", "gt_oracle")


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    d = tmp_path_factory.mktemp("sd")
    G.write_benchmark(d, contexts=2, seed=5, config=G.GeneratorConfig(width=96, height=80), progress=False)  # synthdoor-3: seed 3 has no task
    tasks, contexts = S.load_benchmark(d)
    return tasks, contexts


def test_names_and_lookup_errors():
    assert set(BUILTIN) <= set(SOURCES.names())
    assert "perception" in SOURCES.names()          # announced through the mdjax.sources entry point
    assert set(SOURCES.names(deterministic=True)) >= {"no_generation", "centroid", "frontier", "gt_oracle"}
    assert "room_prior" not in SOURCES.names(deterministic=True)
    assert set(SOURCES.names(scene=True)) >= {"room_prior", "noisy_oracle", "gt_oracle", "perception"}
    with pytest.raises(ValueError, match=r"method.*room_prior.*gt_oracle"):
        SOURCES.get("ours")
    with pytest.raises(ValueError, match="sampler"):
        SOURCES.get("oracle", field="sampler")
    with pytest.raises(ValueError, match="already registered"):
        SOURCES.register("room_prior")(lambda *a, **k: [])
    with pytest.raises(ValueError, match="name"):
        SOURCES.register("not a name")


def test_room_prior_equals_its_sampler_with_visible_fused_last(loaded):
    tasks, contexts = loaded
    task = tasks[0]
    rec = contexts[task.task_id.split("_")[0]]
    got = SOURCES.worlds("room_prior", task, rec, 3, np.random.default_rng(5))
    # written out here: three room-prior hypotheses from the same generator, then the deduplicated visible cloud
    rng = np.random.default_rng(5)
    post = S.room_posterior(S.seen_classes(rec["visible_points"]))
    vis = G.voxel_dedup(rec["visible_points"], S.VISIBLE_VOXEL)
    want = [np.concatenate([S.room_prior_sample(rec, task.object, rng, posterior=post)[0], vis]) for _ in range(3)]
    assert len(got) == 3
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    with pytest.raises(ValueError, match="context"):
        SOURCES.worlds("room_prior", task, None, 3, np.random.default_rng(5))


def test_baseline_sources_wrap_baselines(loaded):
    tasks, _ = loaded
    task = tasks[0]
    for name, fn in (("centroid", B.centroid_box), ("frontier", B.frontier_box), ("gt_oracle", B.gt_oracle),
                     ("object_everywhere", B.object_everywhere)):
        ws = SOURCES.worlds(name, task, None, 7, np.random.default_rng(0))
        ref = fn(task)[0]
        assert len(ws) == 1                           # one hypothesis: never 7 copies
        np.testing.assert_array_equal(ws[0], ref[ref[:, 3] >= 0])
    (empty,) = SOURCES.worlds("no_generation", task, None, 4, np.random.default_rng(0))
    assert empty.shape == (0, 4)
    u = SOURCES.worlds("uniform", task, None, 5, np.random.default_rng(1))
    seed = int(np.random.default_rng(1).integers(2**31))
    ref = B.uniform_random(task, num_samples=5, seed=seed)
    assert len(u) == 5
    for w, r in zip(u, ref):
        np.testing.assert_array_equal(w, r[r[:, 3] >= 0])


def test_cap_keeps_visible_rows_and_drops_uniformly():
    hyp = np.c_[np.arange(100, dtype=np.float32)[:, None].repeat(3, 1), np.zeros(100, np.float32)]
    vis = np.c_[np.full((10, 3), -5.0, np.float32), np.ones(10, np.float32)]
    w = np.concatenate([hyp, vis])
    counts = np.zeros(100)
    for s in range(400):
        c = cap_world(w, 10, 30, np.random.default_rng(s))
        assert len(c) == 30
        np.testing.assert_array_equal(c[-10:], vis)
        idx = c[:20, 0].astype(int)
        assert np.all(np.diff(idx) > 0)               # order kept, no repeats
        counts[idx] += 1
    # each hypothesis row survives with probability 20/100: binomial(400, 0.2) has sd 8
    assert np.all(np.abs(counts - 80) < 5 * 8)
    np.testing.assert_array_equal(cap_world(w, 10, None, np.random.default_rng(0)), w)
    with pytest.raises(ValueError, match="max_points"):
        cap_world(w, 10, 5, np.random.default_rng(0))


def test_toy_source_contract(loaded):
    tasks, contexts = loaded
    reg = SourceRegistry(entry_point_group=None)

    @reg.register("toy", deterministic=True)
    def toy(task, context, num_worlds, rng):
        return [np.zeros((3, 4), np.float32)] * num_worlds  # wrong: a deterministic source returns one world

    with pytest.raises(ValueError, match="returned 4 worlds, expected 1"):
        reg.worlds("toy", tasks[0], None, 4, np.random.default_rng(0))

    @reg.register("toy2", fuse_visible=True)
    def toy2(task, context, num_worlds, rng):
        return [np.ones((2, 4), np.float32) for _ in range(num_worlds)]

    rec = contexts[tasks[0].task_id.split("_")[0]]
    ws = reg.worlds("toy2", tasks[0], rec, 2, np.random.default_rng(0))
    vis = G.voxel_dedup(rec["visible_points"], S.VISIBLE_VOXEL)
    assert all(len(w) == 2 + len(vis) for w in ws)
    np.testing.assert_array_equal(ws[0][2:], vis)
    assert reg.names() == ("toy", "toy2")


def test_readme_adding_a_sampler_runs(loaded):
    """The README's "Adding a sampler" block, run as written, then through the registry's call path."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("### Adding a sampler", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    SOURCES.unregister("target_at_start")   # the README suite may have run it in this process
    try:
        exec(compile(code, "README.md", "exec"), {})
        src = SOURCES.get("target_at_start")
        assert src.deterministic and not src.scene
        tasks, _ = loaded
        (w,) = SOURCES.worlds("target_at_start", tasks[0], None, 8, np.random.default_rng(0))
        assert w.shape == (50, 4) and np.all(w[:, 3] == tasks[0].label)
        centre = np.array([tasks[0].start[0], tasks[0].start[1], 0.5], np.float32)
        assert np.all(np.abs(w[:, :3] - centre) <= 0.2 + 1e-6)
    finally:
        SOURCES.unregister("target_at_start")
