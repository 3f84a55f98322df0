"""One vocabulary across commands: flag names, defaults, checked choices, clipped budgets, user metrics."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
import typer.main
from typer.testing import CliRunner

from mdjax import bounds, cli_options as O, generative, planning, plugins
from mdjax.cli import app
from mdjax.example import write_example
from mdjax.io import load_worlds
from mdjax.registry import METRICS, MetricRegistry
from mdjax.tasks import read_tasks

runner = CliRunner()


def _params(*path):
    cmd = typer.main.get_command(app)
    for p in path:
        cmd = cmd.commands[p]
    return {p.name: p for p in cmd.params}


def _opts(*path):
    return {o: p for p in _params(*path).values() for o in p.opts}


def test_choices_are_the_library_constants():
    assert tuple(c.value for c in O.ChamferMode) == generative.CHAMFER_MODES
    assert tuple(c.value for c in O.IntervalMethod) == bounds.METHODS
    assert tuple(c.value for c in O.DTarget) == generative.D_TARGETS
    assert tuple(c.value for c in O.Family) == generative.FAMILIES
    assert tuple(c.value for c in O.RoadmapMode) == planning.ROADMAP_MODES
    # typer turns them into checked choices, which shell completion offers
    from typer._click.core import Context

    def complete(path, name, prefix):
        cmd = typer.main.get_command(app)
        for p in path:
            cmd = cmd.commands[p]
        return [c.value for c in _params(*path)[name].shell_complete(Context(cmd), prefix)]

    assert complete(("eval", "gen"), "chamfer", "") == list(generative.CHAMFER_MODES)
    assert complete(("eval", "gen"), "interval", "c") == ["clopper_pearson"]
    assert complete(("eval", "plan"), "roadmap", "") == list(planning.ROADMAP_MODES)


def test_same_flag_same_meaning_and_default():
    gen, plan, collide = _opts("eval", "gen"), _opts("eval", "plan"), _opts("collide")
    # sample budgets vs roadmap neighbours: unambiguous names, old spellings hidden aliases
    assert "--budgets" in gen and "--neighbours" in plan
    assert gen["--K"].hidden and plan["--k"].hidden and "--budgets" not in plan and "--neighbours" not in gen
    # --voxel: the occupancy voxel, one default; eval gen's instance voxel has its own name
    assert plan["--voxel"].default == collide["--voxel"].default == O.VOXEL
    assert gen["--voxel"].hidden and "--instance-voxel" in gen
    # --fuse-visible: one default and one help text everywhere
    for opts in (gen, plan, collide):
        assert opts["--fuse-visible"].default is O.FUSE_VISIBLE
        assert opts["--fuse-visible"].help == O.FUSE_VISIBLE_HELP


def test_clip_budgets():
    assert O.clip_budgets((1, 2, 4), 4) == ((1, 2, 4), None)
    ks, note = O.clip_budgets((1, 2, 4, 8, 16, 32, 64, 100), 16)
    assert ks == (1, 2, 4, 8, 16) and "32,64,100" in note and "N = 16" in note
    assert O.clip_budgets((1, 5, 3), 3)[0] == (1, 3)
    with pytest.raises(ValueError, match="--budgets"):
        O.clip_budgets((0, 1), 3)
    with pytest.raises(typer.BadParameter, match="same option"):
        O.aliased("1,2", "1,3", default="1", flag="--budgets", alias_flag="--K")
    assert O.aliased(None, "1,3", default="1", flag="--budgets", alias_flag="--K") == "1,3"


PLUGIN = textwrap.dedent('''
    import jax.numpy as jnp
    from mdjax.registry import METRICS

    @METRICS.register("target_high", indicator=True)
    def target_high(points, task):
        """1[some target point lies above 1 m]."""
        lab = jnp.round(points[:, 3]).astype(jnp.int32)
        return jnp.any((lab == task.label) & (points[:, 2] > 1.0))
''')


def test_budgets_clipped_and_plugin_metric(tmp_path):
    write_example(tmp_path / "ex", num_tasks=2, num_worlds=3, density=15.0)
    (tmp_path / "my_metrics.py").write_text(PLUGIN)
    tasks, worlds = tmp_path / "ex" / "tasks.jsonl", tmp_path / "ex" / "worlds.npz"
    args = ["eval", "gen", "--tasks", str(tasks), "--worlds", str(worlds), "--budgets", "1,100", "--out",
            str(tmp_path / "r.json"), "--no-progress", "--chamfer", "none", "--plugin", str(tmp_path / "my_metrics.py")]
    for _ in range(2):  # in one process twice: the plugin's registration does not collide with itself
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        assert "clipped to 1,3" in res.output
        assert "target_high" not in METRICS.names()
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["K"] == [1, 3]
    # the plugin's value against numpy on the same worlds
    w, ids, _ = load_worlds(worlds, fuse_visible=True)
    pts = np.asarray(w.points)
    expect = []
    for t, task in enumerate(read_tasks(tasks)):
        lab = w.vocab.label_of(task.object)
        expect += [bool(np.any((np.round(p[:, 3]) == lab) & (p[:, 2] > 1.0))) for p in pts[t]]
    assert r["aggregate"]["metrics"]["target_high"]["value"] == pytest.approx(np.mean(expect))
    bad = tmp_path / "broken.py"
    bad.write_text("raise RuntimeError('boom')\n")
    res = runner.invoke(app, args[:-1] + [str(bad)])
    assert res.exit_code == 2 and "broken.py" in res.output and "boom" in res.output
    res = runner.invoke(app, args[:-1] + [str(tmp_path / "missing.py")])
    assert res.exit_code == 2 and "--plugin" in res.output


def test_entry_point_group(monkeypatch):
    def register(registry):
        registry.register("always_one", indicator=True)(lambda points, task: True)

    class EP:
        name = "demo"

        def load(self):
            return register

    monkeypatch.setattr(plugins, "entry_points", lambda group: [EP()] if group == "mdjax.metrics" else [])
    reg = MetricRegistry()
    with plugins.metric_plugins(registry=reg) as added:
        assert added == ["always_one"] and reg.names() == ["always_one"]
    assert reg.names() == []
