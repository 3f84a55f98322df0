"""Benchmark: generative metric kernels vs a plain numpy/scipy loop, Chamfer vs cKDTree.

Workload (issue 2): T = 184 tasks × N = 100 samples × M = 20 000 points.
Each world is a synthetic room (floor, walls, clutter of class "other") with
one to three instances of the queried class, jittered per sample; worlds are
generated per chunk of tasks so memory stays bounded. Both sides see exactly
the same arrays and produce the same numbers (checked in the run).

Two comparisons, both printed, side by side, in one run:

* ``end to end``: from the point arrays to the K × τ grid + energy + p_det:
  ours = target extraction from the host worlds (each world's rows of the queried label,
  :func:`mdjax.generative.target_rows`, timed as ours), 26-connected instances, d, centres (jitted
  calls over blocks of worlds) + the grid and energy (one jitted call). The placement no longer reads
  the whole worlds on the device; the copy of each chunk's numpy worlds into a jax array (what eval
  gen's other kernels read) is still timed apart, ``host_to_device_seconds``, and
  ``speedup_vs_numpy_with_transfer`` adds it. Reference = a
  Python loop over tasks and samples with numpy masks, ``scipy.ndimage.label``
  on the voxel grid, per-component AABB gaps, then Python loops over K and τ
  and a numpy energy per task.
* ``from d``: the K × τ grid + energy + p_det from the per-sample statistics
  (d, centres, detections), ours one jitted call vs the reference loops.

Ours runs as ``eval gen`` does: each chunk's task axis split over the JAX host devices (one per core,
:mod:`mdjax.devices`; ``host_devices`` in the JSON), and the same chunk is timed again on one device
(``speedup_vs_numpy_one_device``). The reference reads our per-sample ``d`` from one numpy copy made
before its timed loop (until 28c6351 it read a jax array per sample inside the loop, 0.1–0.4 ms a read,
which inflated the reference and every speedup published before).

The placement runs as ``eval gen`` runs it (:class:`mdjax.generative._Buffers`, ``placement_backend``
in the JSON: on CPU the compiled host twin, :mod:`mdjax_kernels.instances_numba`); ``--jitted-kernel``
also times the jitted XLA kernel (``backend="jax"``) on every chunk, alternating with ours in the same
process, checks that every placement output is the same bit for bit, and adds
``ours_us_per_sample_placement_jitted_kernel`` and ``speedup_vs_numpy_jitted_kernel`` (its compile and
growth are not timed).

Compile time is measured separately (first call minus a steady call); a later chunk that grows
a buffer (a recompile) is counted in ``placement_recompiles_after_first_chunk`` and re-timed at
steady state (its growth time is reported, not timed).
Chamfer (ms/sample, M = P = 20 000) comes from ``experiments/chamfer_timing.py``.

    python experiments/bench_metrics.py [--tasks 184 --samples 100 --points 20000] [--layout sorted]
        [--chamfer-samples 4 (0: skip)] [--placement-backend auto|jax|numba] [--jitted-kernel] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy import ndimage  # noqa: E402

from mdjax_kernels.energy import placement_energy  # noqa: E402
from mdjax_kernels.opr import opr_grid  # noqa: E402
from mdjax import devices  # noqa: E402  (importing mdjax gives one host device per core)
from mdjax import generative as G  # noqa: E402
from mdjax.generative import _Buffers  # noqa: E402


@jax.jit
def grid_energy_pdet(d, centre, detected, target, ks, taus):
    """Exactly what the reference computes: the K × τ grid, per-task energy, p_det."""
    mopr, bopr = opr_grid(d, ks, taus)
    energy = jax.vmap(placement_energy)(centre, detected, target)
    return mopr, bopr, energy, jnp.mean(detected.astype(jnp.float32))
from mdjax.registry import TaskContext  # noqa: E402

KS = (1, 2, 4, 8, 16, 32, 64, 100)
TAUS = (0.25, 0.5, 1.0)
VOXEL = 0.10


def make_chunk(rng, tasks: int, samples: int, points: int):
    """``(points f32[t N M 4], labels i32[t], gt f32[t 1 6])`` synthetic rooms."""
    out = np.zeros((tasks, samples, points, 4), np.float32)
    labels = rng.integers(1, 11, tasks).astype(np.int32)
    gt = np.zeros((tasks, 1, 6), np.float32)
    for t in range(tasks):
        w, d = rng.uniform(4, 7), rng.uniform(3.5, 6)
        size = rng.uniform([0.4, 0.4, 0.4], [1.6, 1.2, 1.2])
        c = np.r_[rng.uniform(1, w - 1), rng.uniform(1, d - 1), size[2] / 2]
        gt[t, 0] = np.r_[c - size / 2, c + size / 2]
        n_obj = 500
        base = np.empty((points - n_obj, 4), np.float32)
        nf = (points - n_obj) // 2
        base[:nf, :3] = np.c_[rng.uniform(0, w, nf), rng.uniform(0, d, nf), np.zeros(nf)]
        base[:nf, 3] = 11
        rest = points - n_obj - nf
        base[nf:, :3] = np.c_[rng.uniform(0, w, rest), rng.uniform(0, d, rest), rng.uniform(0, 2.6, rest)]
        base[nf:, 3] = 0
        for i in range(samples):
            world = out[t, i]
            world[: len(base)] = base
            k = int(rng.integers(0, 4))  # 0..3 instances (0: not detected)
            if k == 0:
                world[len(base):] = (0, 0, 0, -1)
                continue
            per = n_obj // k
            for j in range(k):
                cj = c + np.r_[rng.normal(0, 0.8, 2), 0] if j == 0 else np.r_[rng.uniform(0.5, w - 0.5),
                                                                              rng.uniform(0.5, d - 0.5), c[2]]
                pts = rng.uniform(cj - size / 2, cj + size / 2, (per, 3))
                lo = len(base) + j * per
                world[lo: lo + per, :3] = pts
                world[lo: lo + per, 3] = labels[t]
            world[len(base) + k * per:] = (0, 0, 0, -1)
    return out, labels, gt


# -- the reference: plain numpy / scipy loops ---------------------------------------


def ref_sample(world, label, gt_box):
    lab = np.round(world[:, 3]).astype(np.int64)
    x = world[lab == label, :3]
    if len(x) == 0:
        return math.inf, None
    v = np.floor(x / np.float32(VOXEL)).astype(np.int64)
    v -= v.min(0)
    grid = np.zeros(v.max(0) + 1, bool)
    grid[v[:, 0], v[:, 1], v[:, 2]] = True
    comp, n = ndimage.label(grid, np.ones((3, 3, 3), bool))
    pl = comp[v[:, 0], v[:, 1], v[:, 2]] - 1
    lo = np.full((n, 3), np.inf, np.float32)
    hi = np.full((n, 3), -np.inf, np.float32)
    np.minimum.at(lo, pl, x)
    np.maximum.at(hi, pl, x)
    gap = np.maximum(0, np.maximum(lo - gt_box[3:], gt_box[:3] - hi))
    d = np.sqrt((gap ** 2).sum(1))
    centres = 0.5 * (lo + hi)
    cd = np.linalg.norm(centres - 0.5 * (gt_box[:3] + gt_box[3:]), axis=1)
    best = min(range(n), key=lambda i: (d[i], cd[i]))
    return float(d[best]), centres[best]


def ref_from_stats(d, centres, target):
    t, n = d.shape
    mopr = np.zeros((len(KS), len(TAUS)))
    bopr = np.zeros((len(KS), len(TAUS)))
    for a, k in enumerate(KS):
        for c, tau in enumerate(TAUS):
            for i in range(t):
                mopr[a, c] += np.sum(d[i, :k] <= tau) / (k * t)
                bopr[a, c] += float(np.min(d[i, :k]) <= tau) / t
    energy = np.full(t, np.nan)
    for i in range(t):
        det = np.isfinite(d[i])
        if det.any():
            c = centres[i, det].astype(np.float64)
            energy[i] = np.linalg.norm(c - target[i], axis=1).mean() - \
                np.linalg.norm(c[:, None] - c[None], axis=2).sum() / (2 * len(c) ** 2)
    p_det = np.isfinite(d).mean()
    return mopr, bopr, energy, p_det


def ctx_for(labels, gt):
    t = len(labels)
    return TaskContext(label=jnp.asarray(labels), gt_boxes=jnp.asarray(gt), gt_mask=jnp.ones((t, 1), bool),
                       score_region=jnp.zeros((t, 6)), polygon=jnp.zeros((t, 4, 2)), z=jnp.zeros((t, 2)),
                       has_volume=jnp.zeros(t, bool), floor_label=jnp.full(t, 11, jnp.int32))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=184)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--ref-tasks", type=int, default=None,
                    help="tasks timed for the reference loop (scaled to all tasks); default all")
    ap.add_argument("--chamfer-samples", type=int, default=4)
    ap.add_argument("--layout", choices=("sorted", "unsorted"), default="sorted",
                    help="worlds stored label-sorted (the canonical layout: the task's class is a slice "
                         "found by binary search, presorted=True) or in generation order (prefix-sum "
                         "compaction over all M rows)")
    ap.add_argument("--placement-backend", choices=G.PLACEMENT_BACKENDS, default=G.PLACEMENT_BACKEND,
                    help="ours: the placement's backend (auto: the numba host twin on CPU)")
    ap.add_argument("--jitted-kernel", action="store_true",
                    help="also time the jitted placement kernel (backend jax) on every chunk, same process")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    presorted = args.layout == "sorted"
    global KS
    KS = tuple(k for k in KS if k <= args.samples) or (1,)
    rng = np.random.default_rng(0)
    ref_tasks = args.tasks if args.ref_tasks is None else min(args.ref_tasks, args.tasks)

    # ours: placement per chunk, then the grid + energy in one call
    t_ours_place = 0.0
    t_ref_place = 0.0
    ref_done = 0
    d_all, c_all, det_all, tgt_all = [], [], [], []
    compile_s = None
    buffers = None
    recompiles, growth_s = 0, 0.0
    t_transfer = 0.0
    mesh = devices.task_mesh() if args.chunk % max(len(jax.local_devices()), 1) == 0 else None
    ndev = devices.num_devices(mesh)
    t_one_place = 0.0  # the same chunks on one device (the pre-mesh layout), timed in the same run
    t_jit_place = 0.0  # --jitted-kernel: the same chunks by the jitted kernel (backend "jax")
    jit_buffers = None
    for lo in range(0, args.tasks, args.chunk):
        t = min(args.chunk, args.tasks - lo)
        pts, labels, gt = make_chunk(rng, args.chunk, args.samples, args.points)  # full chunk: fixed shapes
        if presorted:  # the storage layout, built when worlds are written (not timed); both sides read it
            pts = np.take_along_axis(pts, np.argsort(pts[..., 3], axis=-1, kind="stable")[..., None], axis=2)
        t0 = time.perf_counter()
        # host -> device (the task axis split over the host devices), timed apart
        jp, ctx = jax.block_until_ready(devices.put((pts, ctx_for(labels, gt)), mesh))
        t_transfer += (time.perf_counter() - t0) * t / args.chunk
        hctx = ctx_for(labels, gt)  # placement reads the host worlds: its targets are taken out on the host
        if buffers is None:  # size the buffers on the first chunk (growing on overflow), then keep them
            buffers = _Buffers(backend=args.placement_backend)
            t0 = time.perf_counter()
            jax.block_until_ready(buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted, mesh))
            first = time.perf_counter() - t0
        sizes = dict(G._PLACEMENT_SIZES)   # per capacity (grid, losers): a new or grown one is a recompile
        t0 = time.perf_counter()
        out = buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted, mesh)  # re-runs a chunk that overflows
        jax.block_until_ready(out)
        dt = time.perf_counter() - t0
        if dict(G._PLACEMENT_SIZES) != sizes:
            # the chunk grew a buffer (a recompile): counted, and the chunk re-timed at steady state
            recompiles += 1
            growth_s += dt
            t0 = time.perf_counter()
            out = jax.block_until_ready(buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted, mesh))
            dt = time.perf_counter() - t0
            growth_s -= dt
        if mesh is not None:  # the same chunk on one device: first a warm call, then the timed one
            jax.block_until_ready(buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted))
            t0 = time.perf_counter()
            out1 = jax.block_until_ready(buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted))
            t_one_place += (time.perf_counter() - t0) * t / args.chunk
            if not np.array_equal(np.asarray(out1.d), np.asarray(out.d)):
                raise SystemExit(f"chunk {lo // args.chunk}: one device and {ndev} devices differ")
            del out1
        else:
            t_one_place += dt * t / args.chunk
        if args.jitted_kernel:  # the jitted kernel on the same chunk (compile and growth untimed)
            if jit_buffers is None:
                jit_buffers = _Buffers(backend="jax")
            jax.block_until_ready(jit_buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted, mesh))
            t0 = time.perf_counter()
            outj = jax.block_until_ready(jit_buffers.placement(pts, hctx, jnp.float32(VOXEL), presorted, mesh))
            t_jit_place += (time.perf_counter() - t0) * t / args.chunk
            for name, a, b in zip(out._fields, out, outj):
                if np.asarray(a).tobytes() != np.asarray(b).tobytes():
                    raise SystemExit(f"chunk {lo // args.chunk}: {name} differs from the jitted kernel's")
            del outj
        if compile_s is None:
            compile_s = max(first - dt, 0.0)
        t_ours_place += dt * t / args.chunk
        d_all.append(np.asarray(out.d)[:t])
        c_all.append(np.asarray(out.centre)[:t])
        det_all.append(np.asarray(out.detected)[:t])
        tgt_all.append((0.5 * (gt[:, 0, :3] + gt[:, 0, 3:]))[:t])
        if ref_done < ref_tasks:
            n_ref = min(t, ref_tasks - ref_done)
            d_ours = np.asarray(out.d)  # one host copy (indexing a sharded array per sample is slow)
            t0 = time.perf_counter()
            for i in range(n_ref):
                for s in range(args.samples):
                    d_ref, _ = ref_sample(pts[i, s], labels[i], gt[i, 0])
                    ours = float(d_ours[i, s])
                    if not (math.isinf(d_ref) and math.isinf(ours)) and abs(d_ref - ours) > 1e-5:
                        raise SystemExit(f"mismatch task {lo + i} sample {s}: ours {ours} ref {d_ref}")
            t_ref_place += time.perf_counter() - t0
            ref_done += n_ref
        print(f"  chunk {lo // args.chunk + 1}/{math.ceil(args.tasks / args.chunk)}: placement {dt:.2f} s "
              f"(blocks per capacity {dict(sorted(buffers.used.items()))})", file=sys.stderr)
    t_ref_place *= args.tasks / ref_done
    d, c, det, tgt = (np.concatenate(a) for a in (d_all, c_all, det_all, tgt_all))
    ks, taus = jnp.asarray(KS, jnp.int32), jnp.asarray(TAUS, jnp.float32)
    args_j = (jnp.asarray(d), jnp.asarray(c), jnp.asarray(det), jnp.asarray(tgt), ks, taus)
    t0 = time.perf_counter()
    jax.block_until_ready(grid_energy_pdet(*args_j))
    first = time.perf_counter() - t0
    reps = 5
    t0 = time.perf_counter()
    for _ in range(reps):
        res = grid_energy_pdet(*args_j)
    jax.block_until_ready(res)
    t_ours_stats = (time.perf_counter() - t0) / reps
    compile_stats = max(first - t_ours_stats, 0.0)
    t0 = time.perf_counter()
    mopr_r, bopr_r, energy_r, pdet_r = ref_from_stats(d, c, tgt)
    t_ref_stats = time.perf_counter() - t0
    mopr, bopr, energy, pdet = (np.asarray(a) for a in res)
    np.testing.assert_allclose(mopr, mopr_r, atol=1e-5)
    np.testing.assert_allclose(bopr, bopr_r, atol=1e-5)
    np.testing.assert_allclose(pdet, pdet_r, atol=1e-6)
    np.testing.assert_allclose(energy, energy_r, rtol=1e-4, atol=1e-5, equal_nan=True)

    from experiments.chamfer_timing import measure

    cham = measure(args.chamfer_samples, args.points, args.points, 0) if args.chamfer_samples > 0 else {}
    ours_e2e = t_ours_place + t_ours_stats
    sizes = G._PLACEMENT_SIZES   # the hash grid per capacity (either backend: the twin follows the kernel's sizes)
    top = max(sizes) if sizes else max(buffers.used, default=None)
    ref_e2e = t_ref_place + t_ref_stats
    fig = {
        "tasks": args.tasks, "samples": args.samples, "points": args.points, "K": list(KS), "tau": list(TAUS),
        "layout": args.layout,
        "devices": [str(x) for x in jax.devices()], "cpu_count": os.cpu_count(),
        "ours_seconds_end_to_end": ours_e2e, "ref_seconds_end_to_end": ref_e2e,
        "ref_tasks_timed": ref_done,
        "speedup_vs_numpy": ref_e2e / ours_e2e,
        "host_devices": ndev,
        "ours_seconds_end_to_end_one_device": t_one_place + t_ours_stats,
        "speedup_vs_numpy_one_device": ref_e2e / (t_one_place + t_ours_stats),
        "ours_us_per_sample_placement_one_device": t_one_place / (args.tasks * args.samples) * 1e6,
        "host_to_device_seconds": t_transfer,
        "speedup_vs_numpy_with_transfer": ref_e2e / (ours_e2e + t_transfer),
        "ours_seconds_from_d": t_ours_stats, "ref_seconds_from_d": t_ref_stats,
        "speedup_vs_numpy_from_d": t_ref_stats / t_ours_stats,
        "ours_us_per_sample_placement": t_ours_place / (args.tasks * args.samples) * 1e6,
        "ref_us_per_sample_placement": t_ref_place / (args.tasks * args.samples) * 1e6,
        "placement_backend": args.placement_backend,
        "placement_host_twin": G._placement_twin(args.placement_backend) is not None,
        "compile_seconds_placement": compile_s, "capacity": top,
        "capacities": {str(c): {"hash_grid": list(g), "losers": l} for c, (g, l) in sorted(sizes.items())},
        "hash_grid": list(sizes[top][0]) if top in sizes else None,
        "losers": sizes[top][1] if top in sizes else None, "placement_recompiles_after_first_chunk": recompiles,
        "placement_growth_seconds_untimed": growth_s, "compile_seconds_grid_energy": compile_stats,
        "chamfer": cham,
        "chamfer_ratio_vs_ckdtree": cham.get("chamfer_ratio_vs_ckdtree"),
    }
    if args.jitted_kernel:
        fig["ours_us_per_sample_placement_jitted_kernel"] = t_jit_place / (args.tasks * args.samples) * 1e6
        fig["speedup_vs_numpy_jitted_kernel"] = ref_e2e / (t_jit_place + t_ours_stats)
        fig["placement_speedup_vs_jitted_kernel"] = t_jit_place / t_ours_place
    print(f"generative metrics, {args.tasks} tasks x {args.samples} samples x {args.points} points, "
          f"K={list(KS)}, tau={list(TAUS)}  (devices: {len(jax.devices())} CPU)")
    print(f"{'stage':<42}{'ours (s)':>12}{'numpy ref (s)':>15}{'speedup':>10}")
    print(f"{'end to end: points -> grid + energy + p_det':<42}{ours_e2e:>12.3f}{ref_e2e:>15.3f}"
          f"{ref_e2e / ours_e2e:>9.1f}x")
    print(f"{'from d: grid + energy + p_det':<42}{t_ours_stats:>12.4f}{t_ref_stats:>15.3f}"
          f"{t_ref_stats / t_ours_stats:>9.1f}x")
    print(f"host -> device copy of the worlds (not in the end-to-end time): {t_transfer:.2f} s; "
          f"speedup with it: {fig['speedup_vs_numpy_with_transfer']:.2f}x")
    print(f"one device (the same chunks): end to end {fig['ours_seconds_end_to_end_one_device']:.3f} s, "
          f"speedup {fig['speedup_vs_numpy_one_device']:.2f}x; ours on {ndev} host device(s) above")
    print(f"placement per sample: ours {fig['ours_us_per_sample_placement']:.0f} us, "
          f"ref {fig['ref_us_per_sample_placement']:.0f} us; compile: placement {compile_s:.1f} s, "
          f"grid+energy {compile_stats:.2f} s")
    if args.jitted_kernel:
        print(f"jitted placement kernel (the same chunks): {fig['ours_us_per_sample_placement_jitted_kernel']:.0f} us "
              f"per sample, end-to-end speedup {fig['speedup_vs_numpy_jitted_kernel']:.2f}x; ours "
              f"{fig['placement_speedup_vs_jitted_kernel']:.2f}x faster")
    if cham:
        print("chamfer ms/sample: " + ", ".join(f"{k}={v:.1f}" for k, v in cham.items() if k.endswith("_ms")))
    print(f"chamfer_ratio_vs_ckdtree: {fig['chamfer_ratio_vs_ckdtree']}")
    if args.json:
        from mdjax.io import write_json

        write_json(args.json, fig)
    return fig


if __name__ == "__main__":
    main()
