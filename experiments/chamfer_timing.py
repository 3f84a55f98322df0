"""Chamfer timing: ms/sample of kernels.chamfer (exact, grid) vs scipy cKDTree.

N generated room-like worlds of M points against one GT room of P points
(synthetic, fixed seed; see :func:`room_cloud`), grouped as one task per JAX
host device (:mod:`mdjax.devices`; two on the 2-core machine), each task
with the same GT. Our kernels build the GT-side structure once per task; so
does the cKDTree baseline (one GT tree per task, then per sample: build the
sample's tree and query both directions). Our main figures are ``eval gen``'s
chunk function (:func:`mdjax.generative.chamfer_chunk`: the task axis split
over the host devices) end to end, so grid mode includes its voxel-count pass
that sizes the capacity; ``*_one_device`` figures are the kernel's host entry
point ``chamfer_batch`` on one device (the layout before the host devices).
Compile time is measured separately from run time (first call minus the best
later call). The timed rounds interleave cKDTree and each of our modes, and
each figure is its best over ``repeats`` rounds, so all figures see the same
load. The CPU is shared: compare figures from one run.

    python experiments/chamfer_timing.py --samples 4 --m 20000 --p 20000 [--dense] [--json out.json]

Prints ``chamfer_ratio_vs_ckdtree`` = ckdtree_ms / ours_ms per mode, against
cKDTree using all cores (``workers=-1``, the same cores JAX uses) and, for
reference, its single-threaded default (``workers=1``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mdjax  # noqa: E402,F401  (one JAX host device per core: mdjax.devices)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from mdjax import devices  # noqa: E402
from mdjax.generative import GenConfig, chamfer_chunk  # noqa: E402
from mdjax_kernels import chamfer as C  # noqa: E402


def room_cloud(rng, n, *, size=(6.0, 5.0, 2.7), jitter=0.01, objects=6):
    """``f32[n 4]`` points on the floor, walls, ceiling and a few boxes of a room.

    Area-uniform samples on the room's six faces and on ``objects`` random
    furniture-sized boxes, plus Gaussian jitter (m); label 0 (structure).
    """
    size = np.asarray(size, float)
    boxes = [(np.zeros(3), size)]
    for _ in range(objects):
        ext = rng.uniform([0.4, 0.4, 0.4], [1.5, 1.5, 1.8])
        lo = rng.uniform(0, 1, 3) * (size - ext)
        lo[2] = 0.0
        boxes.append((lo, lo + ext))
    faces = []
    for lo, hi in boxes:
        e = hi - lo
        for ax in range(3):
            for side in (lo[ax], hi[ax]):
                u, v = [k for k in range(3) if k != ax]
                faces.append((ax, side, u, v, lo, e, e[u] * e[v]))
    area = np.array([f[-1] for f in faces])
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    xyz = np.empty((n, 3))
    for i, (ax, side, u, v, lo, e, _) in enumerate(faces):
        sel = pick == i
        k = int(sel.sum())
        xyz[sel, ax] = side
        xyz[sel, u] = lo[u] + rng.uniform(0, e[u], k)
        xyz[sel, v] = lo[v] + rng.uniform(0, e[v], k)
    xyz += rng.normal(0, jitter, xyz.shape)
    return np.c_[xyz, np.zeros(n)].astype(np.float32)


def _ckdtree_ms(samples, gt, workers, repeats, tasks=1):
    """cKDTree: per task one GT tree, then per sample its own tree and both queries."""
    g = gt[:, :3].astype(np.float64)
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = []
        for part in np.array_split(np.arange(len(samples)), tasks):
            gtree = cKDTree(g)
            for s in samples[part]:
                a = s[:, :3].astype(np.float64)
                atree = cKDTree(a)
                out.append(gtree.query(a, workers=workers)[0].mean() + atree.query(g, workers=workers)[0].mean())
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best / len(samples), np.asarray(out)


def _eval_gen_path(pts, g, mesh, *, mode, voxel, form):
    """``f32[N]``: the samples as ``tasks`` tasks of the same GT through ``eval gen``'s chunk function
    (:func:`mdjax.generative.chamfer_chunk`, the task axis split over the host devices)."""
    t = devices.num_devices(mesh)
    n = pts.shape[0]
    pts_t = pts.reshape(t, n // t, *pts.shape[1:])
    gt_t = jnp.broadcast_to(g, (t, *g.shape))
    region = jnp.tile(jnp.array([-np.inf] * 3 + [np.inf] * 3, jnp.float32), (t, 1))
    cfg = GenConfig(chamfer=mode, chamfer_voxel=voxel, chamfer_form=form)
    return chamfer_chunk(*devices.put((pts_t, gt_t, region), mesh), cfg, mesh).reshape(-1)


def measure(num_samples=4, m=20000, p=20000, seed=0, *, voxel=C.DEFAULT_VOXEL, repeats=2,
            modes=("exact", "grid"), form="diff", dense=False):
    """Times exact, grid and cKDTree on one synthetic task.

    Args:
      num_samples: N generated worlds.
      m: points per generated world.
      p: GT points.
      seed: RNG seed.
      voxel: grid-mode voxel edge (m).
      repeats: timed repetitions (best is kept) after the compile call.
      modes: which of our modes to time.
      form: squared-distance form of our kernels (``"diff"`` is what ``mdjax
        eval gen`` uses by default).
      dense: also time the all-pairs exact search (``search="dense"``) as
        ``exact_dense``.

    Returns:
      dict of figures: ``{mode}_ms`` (run ms/sample), ``{mode}_compile_ms``,
      ``ckdtree_ms`` (workers=-1), ``ckdtree_1thread_ms``,
      ``chamfer_ratio_vs_ckdtree`` {mode: ckdtree_ms / {mode}_ms},
      ``chamfer_ratio_vs_ckdtree_1thread``, ``{mode}_max_abs_err_m`` vs
      cKDTree, ``grid_bound_m`` (a priori), ``grid_capacity`` (voxel slots
      used), and the sizes.
    """
    rng = np.random.default_rng(seed)
    mesh = devices.task_mesh()
    if mesh is not None and num_samples % devices.num_devices(mesh):
        mesh = None
    tasks = devices.num_devices(mesh)
    gt = room_cloud(rng, p)
    samples = np.stack([room_cloud(rng, m, jitter=0.03) for _ in range(num_samples)])
    res = dict(num_samples=num_samples, m=m, p=p, seed=seed, voxel=voxel, form=form,
               search="pruned", device=str(jax.devices()[0]), grid_bound_m=C.grid_bound(voxel),
               grid_capacity=C.grid_capacity(jnp.asarray(samples), jnp.asarray(gt), voxel=voxel),
               timing="best of `repeats` rounds; each round times cKDTree and every mode back to back",
               host_devices=tasks,
               layout=(f"the samples as {tasks} task(s) of the same GT (one GT-side structure per task, "
                       "cKDTree too); ours = eval gen's chunk function, the task axis over the host devices; "
                       "'*_one_device' = the kernel's host entry point chamfer_batch on one device, one task"),
               chamfer_ratio_vs_ckdtree={},
               chamfer_ratio_vs_ckdtree_1thread={})
    pts, g = jnp.asarray(samples), jnp.asarray(gt)
    calls = {}
    for mode in modes:
        calls[mode] = lambda mode=mode: _eval_gen_path(pts, g, mesh, mode=mode, voxel=voxel, form=form)
        if mesh is not None:
            calls[f"{mode}_one_device"] = lambda mode=mode: C.chamfer_batch(pts, g, voxel=voxel, form=form, mode=mode)
    if dense:
        calls["exact_dense"] = lambda: C.chamfer_batch(pts, g, voxel=voxel, form=form, mode="exact", search="dense")
    first = {}
    for mode, call in calls.items():  # compile (and the first run)
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        first[mode] = 1e3 * (time.perf_counter() - t0)
    ck_ms = ck1_ms = np.inf
    best = {mode: np.inf for mode in calls}
    out = {}
    for _ in range(repeats):  # interleaved, so that every figure sees the same load
        t, ref = _ckdtree_ms(samples, gt, -1, 1, tasks)
        ck_ms = min(ck_ms, t)
        ck1_ms = min(ck1_ms, _ckdtree_ms(samples, gt, 1, 1, tasks)[0])
        for mode, call in calls.items():
            t0 = time.perf_counter()
            out[mode] = np.asarray(jax.block_until_ready(call()))
            best[mode] = min(best[mode], 1e3 * (time.perf_counter() - t0) / num_samples)
    res.update(ckdtree_ms=ck_ms, ckdtree_1thread_ms=ck1_ms)
    for mode in calls:
        ms = best[mode]
        res[f"{mode}_ms"] = ms
        res[f"{mode}_compile_ms"] = max(first[mode] - ms * num_samples, 0.0)
        res[f"{mode}_max_abs_err_m"] = float(np.max(np.abs(out[mode] - ref)))
        res["chamfer_ratio_vs_ckdtree"][mode] = ck_ms / ms
        res["chamfer_ratio_vs_ckdtree_1thread"][mode] = ck1_ms / ms
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--m", type=int, default=20000)
    ap.add_argument("--p", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--voxel", type=float, default=C.DEFAULT_VOXEL)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--form", default="diff", choices=("diff", "dot"))
    ap.add_argument("--dense", action="store_true", help="also time the all-pairs exact search")
    ap.add_argument("--json", default=None, help="write the figures to this path")
    args = ap.parse_args(argv)
    res = measure(args.samples, args.m, args.p, args.seed, voxel=args.voxel, repeats=args.repeats,
                  form=args.form, dense=args.dense)
    for k, v in res.items():
        print(f"{k}: {v}")
    if args.json:
        from mdjax.io import write_json

        write_json(args.json, res)


if __name__ == "__main__":
    main()
