"""Scaling of the generative path: time vs N (worlds per task), M (points per world), T (tasks).

The workload is :func:`experiments.bench_metrics.make_chunk` (synthetic rooms, 500 points of the
queried class per world, label-sorted layout). One "generative path" call is what
``mdjax eval gen`` runs per chunk and then once on the statistics: placement
(:class:`mdjax.generative._Buffers`, target extraction + instances + d + centres), class presence
for D_sem, and from the statistics the K × τ grid, the energies and p_det
(``mdjax.generative._summaries``); ``--chamfer`` adds the grid Chamfer against a fixed room cloud.
Each point of a sweep changes one of N, M, T (the others at their defaults); every shape is run
once untimed (compile, reported) and then timed ``--repeats`` times (best kept). The log-log slope
of time against the swept size (least squares over the sweep) is printed per axis: ≤ 1 means the
cost grows at most linearly.

    python experiments/bench_gen_scaling.py [--json F] [--png F] [--tasks 8 --samples 32 --points 10000]
        [--n 8,16,32,64 --m 5000,10000,20000,40000 --t 2,4,8,16] [--repeats 3] [--chamfer]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from experiments.bench_metrics import VOXEL, ctx_for, make_chunk  # noqa: E402
from mdjax import generative as G  # noqa: E402
from mdjax.vocab import DEFAULT_VOCAB  # noqa: E402

KS = (1, 2, 4, 8)
TAUS = (0.25, 0.5, 1.0)


def workload(t: int, n: int, m: int, seed: int = 0):
    pts, labels, gt = make_chunk(np.random.default_rng(seed), t, n, m)
    pts = np.take_along_axis(pts, np.argsort(pts[..., 3], axis=-1, kind="stable")[..., None], axis=2)
    return jnp.asarray(pts), ctx_for(labels, gt), gt


def path(pts, ctx, gt, gt_cloud=None):
    """One generative-path call; returns the arrays (blocked on)."""
    voxel = jnp.float32(VOXEL)
    buffers = G._Buffers()
    pl = buffers.placement(pts, G.placement_context(ctx, "instance"), voxel, True)
    pres = G._presence(pts, object_labels=DEFAULT_VOCAB.object_labels)
    target = jnp.asarray(0.5 * (gt[:, 0, :3] + gt[:, 0, 3:]))
    ks = jnp.asarray([k for k in KS if k <= pts.shape[1]] or [1], jnp.int32)
    summ = G._summaries(pl.d, pl.centre, pl.detected, target, ks, jnp.asarray(TAUS, jnp.float32))
    out = [pl, pres, summ]
    if gt_cloud is not None:
        from mdjax_kernels import chamfer as C

        g = jnp.broadcast_to(gt_cloud, (pts.shape[0],) + gt_cloud.shape)
        out.append(C.chamfer_batch(pts, g, mode="grid", voxel=0.2, form="diff"))
    return jax.block_until_ready(out)


def time_point(t, n, m, repeats, gt_cloud):
    pts, ctx, gt = workload(t, n, m)
    t0 = time.perf_counter()
    path(pts, ctx, gt, gt_cloud)
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        path(pts, ctx, gt, gt_cloud)
        best = min(best, time.perf_counter() - t0)
    return {"T": t, "N": n, "M": m, "seconds": best, "first_call_seconds": first,
            "compile_seconds": max(first - best, 0.0), "us_per_world": best / (t * n) * 1e6}


def slope(xs, ys):
    """Least-squares slope of log y against log x."""
    return float(np.polyfit(np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float)), 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--points", type=int, default=10000)
    ap.add_argument("--n", default="8,16,32,64")
    ap.add_argument("--m", default="5000,10000,20000,40000")
    ap.add_argument("--t", default="2,4,8,16")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chamfer", action="store_true", help="include the grid Chamfer (h = 0.2 m)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--png", type=Path, default=None)
    args = ap.parse_args(argv)
    gt_cloud = None
    if args.chamfer:
        from experiments.chamfer_timing import room_cloud

        gt_cloud = jnp.asarray(room_cloud(np.random.default_rng(1), 8192))
    sweeps = {"N": [int(x) for x in args.n.split(",")], "M": [int(x) for x in args.m.split(",")],
              "T": [int(x) for x in args.t.split(",")]}
    res = {"defaults": {"T": args.tasks, "N": args.samples, "M": args.points}, "repeats": args.repeats,
           "chamfer": bool(args.chamfer), "devices": [str(d) for d in jax.devices()], "sweeps": {}, "slopes": {}}
    for axis, values in sweeps.items():
        rows = []
        for v in values:
            kw = {"t": args.tasks, "n": args.samples, "m": args.points}
            kw[{"N": "n", "M": "m", "T": "t"}[axis]] = v
            row = time_point(kw["t"], kw["n"], kw["m"], args.repeats, gt_cloud)
            rows.append(row)
            print(f"  {axis}={v}: {row['seconds']:.3f} s ({row['us_per_world']:.0f} us/world, "
                  f"compile {row['compile_seconds']:.1f} s)", file=sys.stderr)
        res["sweeps"][axis] = rows
        res["slopes"][axis] = slope(values, [r["seconds"] for r in rows])
    for axis, s in res["slopes"].items():
        print(f"log-log slope of time vs {axis}: {s:.2f}")
    res["at_most_linear"] = all(s <= 1.1 for s in res["slopes"].values())
    print(f"at_most_linear (every slope <= 1.1): {res['at_most_linear']}")
    if args.json:
        from mdjax.io import write_json

        write_json(args.json, res)
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
        for ax, (axis, rows) in zip(axes, res["sweeps"].items()):
            x = np.asarray([r[axis] for r in rows], float)
            y = np.asarray([r["seconds"] for r in rows], float)
            ax.loglog(x, y, "o-", label=f"measured (slope {res['slopes'][axis]:.2f})")
            ax.loglog(x, y[0] * x / x[0], "k--", lw=0.8, label="linear")
            ax.minorticks_off()
            ax.set_xticks(x)
            ax.set_xticklabels([str(int(v)) for v in x])
            ax.set_xlabel(axis)
            ax.set_ylabel("seconds")
            ax.legend(fontsize=8)
        fig.suptitle("generative path: time vs N, M, T (others fixed)")
        fig.tight_layout()
        fig.savefig(args.png, dpi=120)
    return res


if __name__ == "__main__":
    main()
