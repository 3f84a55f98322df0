"""Benchmark of the perception lifting chain (issue 5, "Performance").

Times ``perception.chain.lift_samples`` — align + back-project + floor +
trim + voxel + outlier removal + pack — on batches of 16 samples at
768 × 768 px. Inputs: a ray-cast synthetic room (perception.synthetic) seen
by a 70° camera; each sample's predicted depth is the true depth under a
different planted affine bias plus 1 cm Gaussian noise and 5 % outlier
pixels; the reference (observed) depth is the true depth on the middle
third of the image (the doorway crop). Labels are the rendered labels.

The floor is fitted per sample (the most expensive variant) unless
``--scene-floor`` (one fit on the observation, reused for every sample, as
the paper does).

Reported: ``lift_ms_per_sample`` (median wall time of the timed batches /
batch size), ``lift_cpu_ms_per_sample`` (process CPU time, same), the
per-stage wall and CPU splits, points per world and the machine load
average at the start and the end (the timings are only comparable at
similar load; the CPU figures are the less load-sensitive ones).

Outlier backends, A/B in this process on the same clouds (the batch's
voxelised clouds before outlier removal, seed 1): ``outliers_ms_open3d`` and
``outliers_ms_grid`` (median per sample of ``--repeats`` interleaved runs of
``perception.filter.remove_statistical_outliers``), their ratio
``outlier_speedup_vs_open3d``, and ``outliers_grid_first_call_s``, the wall
time of the grid backend's first call in the process (numba compiles, or
loads its ``__pycache__``, then). The script fails if the kept points differ.

Usage:
  python experiments/bench_perception.py [--json PATH] [--threads 1] [--repeats 3] [--scene-floor]
      [--outlier-backend grid|open3d]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numba
import numpy as np
import torch

from perception.camera import Intrinsics
from perception.chain import LiftSettings, fit_scene_floor, lift_samples
from perception.filter import remove_statistical_outliers
from perception.pack import Cloud
from perception.synthetic import room_depth


def make_batch(batch: int, size: int, seed: int):
    k = Intrinsics.from_fov(size, size, 70.0)
    depth, labels = room_depth(size, size, k, cam_height=1.5, pitch_deg=20.0)
    rng = np.random.default_rng(seed)
    preds = []
    for i in range(batch):
        s, t = 1.0 + 0.05 * i, -0.3 + 0.04 * i
        p = (depth - t) / s + rng.normal(0.0, 0.01, depth.shape)
        out = rng.random(depth.shape) < 0.05
        p[out] = rng.uniform(0.5, 10.0, int(out.sum()))
        preds.append(p)
    ref = depth.copy()
    ref[:, : size // 3] = 0.0
    ref[:, 2 * size // 3:] = 0.0
    pred = torch.tensor(np.stack(preds), dtype=torch.float32)
    lab = torch.tensor(np.broadcast_to(labels, pred.shape).copy())
    return k, depth, labels, pred, lab, torch.tensor(ref)


def pre_outlier_cloud(pred, lab, k, ref, floor, settings):
    """The batch's voxelised clouds before outlier removal (seed 1), each point labelled with its own
    index, so the labels left after a removal are the kept indices."""
    res = lift_samples(pred, lab, k, reference=ref, floor=floor,
                       settings=dataclasses.replace(settings, outlier_neighbors=0), seed=1)
    n = res.counts.tolist()
    xyz = torch.cat([res.points[b, :c, :3] for b, c in enumerate(n)])
    sample = torch.cat([torch.full((c,), b, dtype=torch.int64) for b, c in enumerate(n)])
    return Cloud(xyz, torch.arange(xyz.shape[0]), sample, len(n))


def outlier_ab(cloud, settings, repeats):
    """Median ms per sample of each backend (runs interleaved); raises if their kept points differ."""
    times, kept = {"open3d": [], "grid": []}, {}
    for _ in range(max(repeats, 1)):
        for backend in times:
            t0 = time.perf_counter()
            out = remove_statistical_outliers(cloud, neighbors=settings.outlier_neighbors,
                                              std_ratio=settings.outlier_std_ratio, backend=backend)
            times[backend].append(1e3 * (time.perf_counter() - t0) / cloud.num_samples)
            kept[backend] = out.label
    if not torch.equal(kept["grid"], kept["open3d"]):
        diff = len(set(kept["grid"].tolist()) ^ set(kept["open3d"].tolist()))
        raise SystemExit(f"outlier backends disagree: {diff} points kept by only one of grid and open3d")
    return {b: statistics.median(v) for b, v in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch intra-op threads (Open3D's outlier removal runs single-threaded, GIL held)")
    ap.add_argument("--repeats", type=int, default=3, help="timed batches after one warm-up batch")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--size", type=int, default=768)
    ap.add_argument("--scene-floor", action="store_true", help="fit the floor once on the observation")
    ap.add_argument("--stride", type=int, default=LiftSettings.pixel_stride)
    ap.add_argument("--voxel", type=float, default=LiftSettings.voxel_size)
    ap.add_argument("--outlier-backend", default=LiftSettings.outlier_backend, help="grid | open3d")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    settings = LiftSettings(pixel_stride=args.stride, voxel_size=args.voxel, outlier_backend=args.outlier_backend)
    k, depth, labels, pred, lab, ref = make_batch(args.batch, args.size, seed=0)
    floor = fit_scene_floor(depth, labels, k, settings=settings) if args.scene_floor else None
    load_start = [round(v, 2) for v in os.getloadavg()]
    cloud = pre_outlier_cloud(pred, lab, k, ref, floor, settings)
    t0 = time.perf_counter()
    remove_statistical_outliers(cloud, neighbors=settings.outlier_neighbors, std_ratio=settings.outlier_std_ratio,
                                backend="grid")
    grid_first_s = time.perf_counter() - t0
    per_batch, cpu_batch, stages, cpu_stages, counts = [], [], {}, {}, []
    for r in range(args.repeats + 1):
        tm, cm = {}, {}
        t0, c0 = time.perf_counter(), time.process_time()
        res = lift_samples(pred, lab, k, reference=ref, floor=floor, settings=settings, seed=r, timings=tm,
                           cpu_timings=cm)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        if r == 0:
            continue  # warm-up (ray cache, allocator)
        per_batch.append(dt)
        cpu_batch.append(dc)
        counts.append(float(res.counts.float().mean()))
        for name, v in tm.items():
            stages.setdefault(name, []).append(v)
        for name, v in cm.items():
            cpu_stages.setdefault(name, []).append(v)
    ms = 1e3 * statistics.median(per_batch) / args.batch
    ab = outlier_ab(cloud, settings, args.repeats)
    out = {
        "lift_ms_per_sample": round(ms, 2),
        "lift_ms_per_sample_all": [round(1e3 * v / args.batch, 2) for v in per_batch],
        # CPU time of this process (all its threads): less inflated than wall time when other
        # jobs share the cores, but not a substitute for an idle machine
        "lift_cpu_ms_per_sample": round(1e3 * statistics.median(cpu_batch) / args.batch, 2),
        "stage_ms_per_sample": {n: round(1e3 * statistics.median(v) / args.batch, 2) for n, v in stages.items()},
        "stage_cpu_ms_per_sample": {n: round(1e3 * statistics.median(v) / args.batch, 2) for n, v in cpu_stages.items()},
        "points_per_world": round(statistics.mean(counts)),
        "outliers_ms_open3d": round(ab["open3d"], 2),
        "outliers_ms_grid": round(ab["grid"], 2),
        "outlier_speedup_vs_open3d": round(ab["open3d"] / ab["grid"], 2),
        "outliers_grid_first_call_s": round(grid_first_s, 3),
        "outliers_ab_points_per_sample": round(cloud.xyz.shape[0] / cloud.num_samples),
        "outliers_kept_equal": True,
        "batch": args.batch, "size_px": args.size, "repeats": args.repeats,
        "floor": "scene" if args.scene_floor else "per-sample",
        "settings": {"pixel_stride": settings.pixel_stride, "voxel_size": settings.voxel_size,
                     "outlier_neighbors": settings.outlier_neighbors, "outlier_std_ratio": settings.outlier_std_ratio,
                     "outlier_backend": settings.outlier_backend},
        "threads": {"torch": torch.get_num_threads(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
                    "cpu_count": os.cpu_count(), "numba": numba.get_num_threads()},
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "load_average_start": load_start,
        "versions": {"torch": torch.__version__, "python": platform.python_version(), "numba": numba.__version__},
        "fit_check": {"scale_err_max": float((res.fit.scale - torch.tensor([1.0 + 0.05 * i for i in range(args.batch)])).abs().max()),
                      "floor_height": [round(float(h), 4) for h in res.floor.height[:4]]},
    }
    print(json.dumps(out, indent=2))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
