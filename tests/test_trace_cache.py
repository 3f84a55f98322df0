"""mdjax.trace_cache: a cached kernel returns bit for bit what its jitted self returns, in this process,
from a second wrapper that loads the file, and in a fresh process; keys separate shapes and static
arguments; off (the default) or under an outer trace it is the plain jitted kernel."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mdjax.collide as C
import mdjax.generative as G
from mdjax import trace_cache
from mdjax.tasks import SearchVolume
sys.path.insert(0, str(Path(__file__).parent))
import planner_worlds as pw  # noqa: E402

VOXEL = 0.1


def _targets(seed: int, w: int = 8, cap: int = 64):
    rng = np.random.default_rng(seed)
    t = np.zeros((w, cap, 4), np.float32)
    t[..., :3] = rng.uniform(0.0, 1.5, (w, cap, 3))
    t[..., 3] = 3
    t[:, cap // 2:, 3] = -1                      # padding rows after the targets
    boxes = np.concatenate([rng.uniform(0, 0.7, (w, 4, 3)), rng.uniform(0.8, 1.5, (w, 4, 3))], -1)
    return (jnp.asarray(t), jnp.full((w,), 3, jnp.int32), jnp.asarray(boxes.astype(np.float32)),
            jnp.ones((w, 4), bool), VOXEL)


def _same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _fresh(kernel):
    """A second wrapper of the same jitted kernel: nothing loaded in memory, so it reads the file."""
    return trace_cache._Cached(kernel.jitted, tuple(kernel.static))


def test_off_by_default_loads_nothing(tmp_path):
    assert trace_cache.directory() is None
    grid, losers = G.sizes_of(64)
    args = _targets(0)
    kernel = _fresh(G._placement)   # (G._placement itself may hold what an earlier command line test loaded)
    _same(kernel(*args, grid=grid, losers=losers), G._placement.jitted(*args, grid=grid, losers=losers))
    assert not kernel.loaded


def test_placement_bit_identical_from_memory_and_file(tmp_path):
    grid, losers = G.sizes_of(64)
    args = _targets(1)
    direct = G._placement.jitted(*args, grid=grid, losers=losers)
    with trace_cache.active(tmp_path):
        first = G._placement(*args, grid=grid, losers=losers)
        files = sorted(tmp_path.glob(f"*{trace_cache.SUFFIX}"))
        assert len(files) == 1
        again = G._placement(*args, grid=grid, losers=losers)     # the loaded kernel of this process
        loaded = _fresh(G._placement)(*args, grid=grid, losers=losers)
        assert sorted(tmp_path.glob(f"*{trace_cache.SUFFIX}")) == files
        # another shape and another static argument: two more keys
        G._placement(*_targets(2, w=4), grid=grid, losers=losers)
        G._placement(*args, grid=grid, losers=2 * losers)
        assert len(list(tmp_path.glob(f"*{trace_cache.SUFFIX}"))) == 3
    for out in (first, again, loaded):
        _same(out, direct)
    assert type(first) is type(direct)


def test_corrupt_file_is_exported_again(tmp_path):
    grid, losers = G.sizes_of(64)
    args = _targets(3)
    with trace_cache.active(tmp_path):
        _fresh(G._placement)(*args, grid=grid, losers=losers)
        (f,) = tmp_path.glob(f"*{trace_cache.SUFFIX}")
        f.write_bytes(f.read_bytes()[:100])
        out = _fresh(G._placement)(*args, grid=grid, losers=losers)
        assert f.stat().st_size > 100
    _same(out, G._placement.jitted(*args, grid=grid, losers=losers))


def test_under_an_outer_trace_it_is_the_jitted_kernel(tmp_path):
    grid, losers = G.sizes_of(64)
    args = _targets(4)
    outer = jax.jit(lambda t: G._placement(t, *args[1:], grid=grid, losers=losers).count)
    with trace_cache.active(tmp_path):
        got = outer(args[0])
        assert not list(tmp_path.glob(f"*{trace_cache.SUFFIX}"))
    np.testing.assert_array_equal(np.asarray(got), np.asarray(G._placement.jitted(*args, grid=grid,
                                                                                   losers=losers).count))


def test_cspace_argument_bit_identical(tmp_path):
    """A kernel whose argument is a C-space (a dataclass pytree with static grid and robot metadata)."""
    w = pw.worlds(3, 2, num_points=2000)
    vol = SearchVolume(np.array([[0.4, 0.4], [4.6, 0.4], [4.6, 3.6], [0.4, 3.6]], np.float32),
                       np.array([0.0, 2.0], np.float32))
    cs = C.build_cspace(w, vol)
    q = jnp.asarray(np.random.default_rng(5).uniform([0.5, 0.5, -3], [4.5, 3.5, 3], (64, 3)).astype(np.float32))
    direct = C._collision_words_jit.jitted(q, cs)
    with trace_cache.active(tmp_path):
        a = C._collision_words_jit(q, cs)
        b = _fresh(C._collision_words_jit)(q, cs)
        assert len(list(tmp_path.glob(f"*{trace_cache.SUFFIX}"))) == 1
    _same(a, direct)
    _same(b, direct)


def test_fresh_process_loads_the_file_bit_identical(tmp_path):
    grid, losers = G.sizes_of(64)
    args = _targets(6)
    with trace_cache.active(tmp_path / "traces"):
        G._placement(*args, grid=grid, losers=losers)
    direct = G._placement.jitted(*args, grid=grid, losers=losers)
    script = textwrap.dedent(f"""
        import numpy as np, jax
        import mdjax.generative as G
        from mdjax import trace_cache
        import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_trace_cache import _targets
        grid, losers = G.sizes_of(64)
        with trace_cache.active({str(tmp_path / 'traces')!r}):
            out = G._placement(*_targets(6), grid=grid, losers=losers)
        assert G._placement.jitted._cache_size() == 0   # loaded: the kernel itself was never traced here
        np.savez({str(tmp_path / 'out.npz')!r}, *[np.asarray(x) for x in jax.tree_util.tree_leaves(out)])
    """)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=Path(__file__).resolve().parents[1])
    got = np.load(tmp_path / "out.npz")
    leaves = jax.tree_util.tree_leaves(direct)
    assert len(got.files) == len(leaves)
    for i, x in enumerate(leaves):
        np.testing.assert_array_equal(got[f"arr_{i}"], np.asarray(x))


def test_for_compile_cache_and_env(tmp_path, monkeypatch):
    assert trace_cache.for_compile_cache(None) is None
    assert trace_cache.for_compile_cache(tmp_path) == tmp_path / "mdjax_traces"
    monkeypatch.setenv(trace_cache.ENV, "off")
    assert trace_cache.for_compile_cache(tmp_path) is None


def test_command_line_uses_it_for_the_command_only(tmp_path):
    """``mdjax --compile-cache DIR eval gen`` writes traces under DIR/mdjax_traces, reports the numbers of a
    run with the caches off, and leaves the trace cache off again once the command returns."""
    import json

    from typer.testing import CliRunner

    from mdjax.cli import app
    from mdjax.example import write_example

    write_example(tmp_path / "ex", num_tasks=2, num_worlds=4, density=15.0)
    runner = CliRunner()

    def run(cache: str, name: str) -> dict:
        out = tmp_path / name
        ex = tmp_path / "ex"
        res = runner.invoke(app, ["--compile-cache", cache, "eval", "gen", "--tasks", str(ex / "tasks.jsonl"),
                                  "--worlds", str(ex / "worlds.npz"), "--K", "1,2", "--tau", "0.5,1",
                                  "--out", str(out), "--no-progress"])
        assert res.exit_code == 0, res.output
        assert trace_cache.directory() is None
        return json.loads(out.read_text())

    with_traces = run(str(tmp_path / "cc"), "a.json")
    assert list((tmp_path / "cc" / "mdjax_traces").glob(f"*{trace_cache.SUFFIX}"))
    plain = run("off", "b.json")
    assert with_traces["aggregate"] == plain["aggregate"]
    assert with_traces["tasks"] == plain["tasks"]


def test_arrays_split_over_devices_are_not_cached(tmp_path):
    """On two host devices (a fresh process: this one has one), a call whose array is split over both goes
    to the jitted kernel and writes nothing; the same array on one device is cached."""
    script = textwrap.dedent(f"""
        import jax, jax.numpy as jnp, numpy as np
        import jax.sharding as shd
        import mdjax.collide as C
        from mdjax import trace_cache
        assert len(jax.devices()) == 2
        mesh = shd.Mesh(np.array(jax.devices()), ("t",))
        x = jnp.zeros((8, 3), jnp.float32)
        split = jax.device_put(x, shd.NamedSharding(mesh, shd.PartitionSpec("t")))
        d = {str(tmp_path / 'traces')!r}
        with trace_cache.active(d):
            C._edge_geometry_jit(split, jnp.zeros((4, 2), jnp.int32), 0.1, 0.2)
            assert not list(trace_cache.directory().glob("*" + trace_cache.SUFFIX))
            C._edge_geometry_jit(x, jnp.zeros((4, 2), jnp.int32), 0.1, 0.2)
            assert len(list(trace_cache.directory().glob("*" + trace_cache.SUFFIX))) == 1
        print("ok")
    """)
    env = {**os.environ, "MDJAX_CPU_DEVICES": "2"}
    env.pop("XLA_FLAGS", None)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                         cwd=Path(__file__).resolve().parents[1], timeout=300)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-2000:]
