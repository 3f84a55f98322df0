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

Usage:
  python experiments/bench_perception.py [--json PATH] [--threads 1] [--repeats 3] [--scene-floor]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from perception.camera import Intrinsics
from perception.chain import LiftSettings, fit_scene_floor, lift_samples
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
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    settings = LiftSettings(pixel_stride=args.stride, voxel_size=args.voxel)
    k, depth, labels, pred, lab, ref = make_batch(args.batch, args.size, seed=0)
    floor = fit_scene_floor(depth, labels, k, settings=settings) if args.scene_floor else None
    load_start = [round(v, 2) for v in os.getloadavg()]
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
    out = {
        "lift_ms_per_sample": round(ms, 2),
        "lift_ms_per_sample_all": [round(1e3 * v / args.batch, 2) for v in per_batch],
        # CPU time of this process (all its threads): less inflated than wall time when other
        # jobs share the cores, but not a substitute for an idle machine
        "lift_cpu_ms_per_sample": round(1e3 * statistics.median(cpu_batch) / args.batch, 2),
        "stage_ms_per_sample": {n: round(1e3 * statistics.median(v) / args.batch, 2) for n, v in stages.items()},
        "stage_cpu_ms_per_sample": {n: round(1e3 * statistics.median(v) / args.batch, 2) for n, v in cpu_stages.items()},
        "points_per_world": round(statistics.mean(counts)),
        "batch": args.batch, "size_px": args.size, "repeats": args.repeats,
        "floor": "scene" if args.scene_floor else "per-sample",
        "settings": {"pixel_stride": settings.pixel_stride, "voxel_size": settings.voxel_size,
                     "outlier_neighbors": settings.outlier_neighbors, "outlier_std_ratio": settings.outlier_std_ratio},
        "threads": {"torch": torch.get_num_threads(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
                    "cpu_count": os.cpu_count()},
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "load_average_start": load_start,
        "versions": {"torch": torch.__version__, "python": platform.python_version()},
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
