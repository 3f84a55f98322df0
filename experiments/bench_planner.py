"""Planner benchmark (issue 3 "Performance"): one task, every edge × every world.

One task: N sampled worlds (synthetic rooms: walls, floor, boxes) of about
``--points`` points each, a convex search polygon, a PRM of ``--nodes``
configurations (about 5·10⁴ edges). Timed (median of ``--repeats`` after one
compile run; every stage synchronised with ``block_until_ready``):

* ``cspace_s``: occupancy grids (+ per-bin C-space for ``--method cspace``);
* ``roadmap_build_s``: node sampling, k-NN, edge list;
* ``edge_checks_s``: all edges × all worlds (and per-node goal bits);
* ``search_s``: greedy max-success search (``kernels.search`` if present;
  ``--no-search`` skips it).

Side by side, python-fcl checks a random sample of the *same* interpolated
edge poses, sequentially, in the fastest representation we found (one
``BVHModel`` mesh of the occupied band columns, one narrow-phase call per
pose; the per-voxel box manager is timed too) and the per-check times are
compared: ``speedup_per_check_vs_fcl = fcl_s_per_check / ours_s_per_check``
with ``ours_s_per_check = edge_checks_s / (checked poses × N)``. The FCL
sample's verdicts are compared with ours (``fcl_sample_unsound`` must be 0).

Same-run reference of the all-edge kernel: ``edge_checks_one_call_s`` times
:func:`kernels.roadmap.edge_free_words` in one call over every chunk (the
pre-issue-11 layout, one compile per edge/chunk count) on the same roadmap
and checks its bits equal ours; ``edge_checks_vs_one_call`` is
``edge_checks_s / edge_checks_one_call_s`` (< 1: faster). ``compiles_new_roadmap``
counts XLA compiles while a second "task" is built after the compile run: the
C-space of the worlds cut to 70 % of their points in a polygon shrunk by 0.3 m,
and its roadmap (same node count, another seed, so another edge and chunk
count); bounded shapes (grid buckets, fixed-size scatter and edge-kernel calls)
keep it near 0.

Scaling rows time the all-edge kernel (and the occupancy build) for
N ∈ ``--scaling-n`` (worlds tiled from the base set) and E ∈ ``--scaling-e``
(edges sub-sampled / repeated from the base roadmap) and report ns per
pose-world check; the cost is linear in N·E when that figure is flat.

Usage::

    python experiments/bench_planner.py --json runs/bench_planner.json
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import planner_worlds as pw  # noqa: E402

from mdjax_kernels import occupancy as ko  # noqa: E402
from mdjax import collide as C  # noqa: E402
from mdjax.tasks import SearchVolume  # noqa: E402

TARGET = 7
POLYGON = [[0.4, 0.4], [5.6, 0.4], [5.6, 4.6], [3.0, 4.6], [0.4, 3.0]]


def _timed(fn, repeats):
    """(first-call seconds incl. compile, median of ``repeats`` further calls, last result)."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), out


def _start(cs, rng, polygon=POLYGON):
    """A start pose free in as many worlds as possible (from 400 candidates)."""
    poly = np.asarray(polygon, np.float32)
    lo, hi = poly.min(0), poly.max(0)
    cand = np.concatenate([lo + rng.random((400, 2)) * (hi - lo), rng.uniform(-math.pi, math.pi, (400, 1))], 1)
    cand = cand[C._inside_polygon_np(cand[:, :2].astype(np.float64), poly.astype(np.float64))].astype(np.float32)
    free = (~C.collides(cand, cs)).sum(1)
    return cand[int(np.argmax(free))]


def _search(rm, cs, start):
    try:
        from mdjax_kernels import search as ks
    except ImportError:
        return None
    e = rm.num_edges
    edges = np.asarray(rm.edges)[:e]
    nbr, eid = ks.adjacency(edges, num_nodes=rm.num_nodes)
    init = np.asarray(~C.collision_words(start, cs)[0] & ko.world_mask_words(num_worlds=cs.num_worlds))
    edge_bits = np.asarray(rm.edge_free)[:e]
    length = np.asarray(rm.length)[:e]
    goal = np.asarray(rm.goal)
    return ks.greedy_search(nbr, eid, edge_bits, length, goal, init, start=0)


def _fcl_sample(worlds, cs, rm, *, checks, rng, voxel_checks):
    """Per-check seconds of python-fcl on a sample of the same edge poses, and agreement."""
    ids = rng.choice(rm.num_edges, size=min(rm.num_edges, 4000), replace=False)
    poses = np.concatenate(C.edge_poses(rm, ids), 0)
    n = worlds.shape[0]
    picked = rng.choice(n, size=min(n, 5), replace=False)
    per_world = max(1, checks // len(picked))
    t_bvh, t_vox, cnt_bvh, cnt_vox, unsound, false, agree = 0.0, 0.0, 0, 0, 0, 0, 0
    occ = cs.occupied_mask()
    for w in picked:
        sample = poses[rng.choice(len(poses), size=per_world, replace=False)]
        ours = C.collides(sample, cs, check_volume=False)[:, w]
        ref = pw.FclColumns(occ[w], cs)
        t = time.perf_counter()
        truth = np.array([ref.collides(p) for p in sample])
        t_bvh += time.perf_counter() - t
        cnt_bvh += len(sample)
        unsound += int(np.sum(truth & ~ours))
        false += int(np.sum(~truth & ours))
        agree += int(np.sum(truth == ours))
        if voxel_checks:
            centres, _ = pw.voxels_3d(worlds[w], cs)
            vref = pw.FclWorld(centres, cs)
            sub = sample[:voxel_checks]
            t = time.perf_counter()
            for p in sub:
                vref.collides(p)
            t_vox += time.perf_counter() - t
            cnt_vox += len(sub)
    return {
        "fcl_bvh_s_per_check": t_bvh / cnt_bvh,
        "fcl_voxel_boxes_s_per_check": (t_vox / cnt_vox) if cnt_vox else None,
        "fcl_sample_checks": cnt_bvh,
        "fcl_sample_unsound": unsound,
        "fcl_sample_false_collisions": false,
        "fcl_sample_agreement": agree / cnt_bvh,
    }


def _one_call_reference(rm, cs, repeats):
    """(median seconds, bits equal) of kernels.roadmap.edge_free_words in one jitted call over all chunks."""
    from mdjax_kernels import roadmap as kr

    mask = np.asarray(rm.edge_mask)
    ce, cst, table = kr.chunk_table(np.asarray(rm.steps), mask, chunk=C.CHUNK, block=C.EDGE_BUCKET)
    fn = jax.jit(lambda nodes, edges, m, a, b, t, cs: kr.edge_free_words(
        nodes, edges, m, a, b, t, check=cs.check_words, chunk=C.CHUNK, trans_step=rm.trans_step,
        rot_step=rm.rot_step, num_worlds=cs.num_worlds, block=C.CHUNK_BLOCK))
    call = lambda: fn(rm.nodes, rm.edges, jnp.asarray(mask), jnp.asarray(ce), jnp.asarray(cst), jnp.asarray(table), cs)
    _, med, out = _timed(call, repeats)
    return med, bool((np.asarray(out) == np.asarray(rm.edge_free)).all())


def _compiles_new_roadmap(worlds, args):
    """XLA compiles while building another task's C-space and roadmap (see the module docstring)."""
    import logging

    count = [0]

    class _Count(logging.Handler):
        def emit(self, record):
            count[0] += record.getMessage().startswith("Compiling ")

    log = logging.getLogger("jax")
    h, level, prop = _Count(), log.level, log.propagate
    log.addHandler(h)
    log.setLevel(logging.WARNING)
    log.propagate = False
    jax.config.update("jax_log_compiles", True)
    poly = np.asarray(POLYGON, np.float32)
    poly = poly + 0.3 * np.sign(poly.mean(0) - poly)
    vol = SearchVolume(poly, np.array([0.0, 2.0], np.float32))
    try:
        cs = C.build_cspace(worlds[:, : int(worlds.shape[1] * 0.7)], vol, label=TARGET)
        start = _start(cs, np.random.default_rng(args.seed + 1), poly)
        jax.block_until_ready(C.build_roadmap(cs, start, num_nodes=args.nodes, seed=args.seed + 1).edge_free)
    finally:
        jax.config.update("jax_log_compiles", False)
        log.removeHandler(h)
        log.setLevel(level)
        log.propagate = prop
    return count[0]


def _edges_only(rm, cs, edges, repeats):
    """Seconds of the all-edge kernel for an arbitrary edge list of the roadmap's nodes."""
    e = edges.shape[0]
    ep = -(-e // C.EDGE_BUCKET) * C.EDGE_BUCKET
    edges_p = np.concatenate([edges, np.zeros((ep - e, 2), np.int32)], 0)
    mask = np.arange(ep) < e
    n, _, _ = (np.asarray(x) for x in C._edge_geometry_jit(rm.nodes, jnp.asarray(edges_p), rm.trans_step,
                                                           rm.rot_step))
    n = np.where(mask, n, 1)
    fn = lambda: C.check_edges(rm.nodes, edges_p, mask, n, cs, trans_step=rm.trans_step, rot_step=rm.rot_step)[0]
    first, med, _ = _timed(fn, repeats)
    return first, med, int((n[:e] + 1).sum())


def run(args) -> dict:
    rng = np.random.default_rng(args.seed)
    t = time.perf_counter()
    worlds = pw.worlds(args.seed, args.worlds, num_points=args.points, num_boxes=8, size=(6.0, 5.0))
    gen_s = time.perf_counter() - t
    vol = SearchVolume(np.asarray(POLYGON, np.float32), np.array([0.0, 2.0], np.float32))
    out = {"device": str(jax.devices()[0]), "cpu_count": os.cpu_count(), "load_avg_1m": os.getloadavg()[0],
           "num_worlds": args.worlds, "points_per_world": args.points, "num_nodes": args.nodes,
           "worlds_generation_s": gen_s, "methods": {}}
    pts = jnp.asarray(worlds)
    for method in args.methods:
        grid = C.GridConfig(method=method)
        first_cs, cs_s, cs = _timed(lambda: C.build_cspace(pts, vol, label=TARGET, grid=grid), args.repeats)
        start = _start(cs, rng)
        # compile run, then repeats with the per-stage split
        C.build_roadmap(cs, start, num_nodes=args.nodes, seed=args.seed)
        splits = []
        for _ in range(args.repeats):
            tm = {}
            rm = C.build_roadmap(cs, start, num_nodes=args.nodes, seed=args.seed, timings=tm)
            splits.append(tm)
        build_s = statistics.median(s["roadmap_build"] for s in splits)
        edge_s = statistics.median(s["edge_checks"] for s in splits)
        search_s = None
        search_found = None
        if args.search:
            res = _search(rm, cs, start)
            if res is not None:
                _, search_s, res = _timed(lambda: _search(rm, cs, start), args.repeats)
                search_found = int(res.count)
        one_s, one_equal = _one_call_reference(rm, cs, args.repeats)
        compiles = _compiles_new_roadmap(worlds, args) if method == args.methods[0] else None
        steps = np.asarray(rm.steps)[: rm.num_edges]
        poses = int((steps + 1).sum())
        checks = poses * cs.num_worlds
        ours = edge_s / checks
        row = {"cspace_s": cs_s, "cspace_first_call_s": first_cs, "roadmap_build_s": build_s,
               "edge_checks_s": edge_s, "search_s": search_s, "search_worlds_succeeding": search_found,
               "num_edges": rm.num_edges, "checked_poses": poses,
               "padded_poses": int(C.CHUNK * np.ceil((steps + 1) / C.CHUNK).sum()),
               "pose_world_checks": checks, "ours_s_per_check": ours,
               "edge_free_fraction": float(rm.edge_free_mask().mean()),
               "task_seconds": cs_s + build_s + edge_s + (search_s or 0.0),
               "edge_checks_one_call_s": one_s, "edge_checks_vs_one_call": edge_s / one_s,
               "one_call_bits_equal": one_equal, "compiles_new_roadmap": compiles}
        if args.fcl_checks:
            row.update(_fcl_sample(worlds, cs, rm, checks=args.fcl_checks, rng=rng, voxel_checks=args.voxel_checks))
            row["speedup_per_check_vs_fcl"] = row["fcl_bvh_s_per_check"] / ours
            if row["fcl_voxel_boxes_s_per_check"]:
                row["speedup_per_check_vs_fcl_voxel_boxes"] = row["fcl_voxel_boxes_s_per_check"] / ours
        out["methods"][method] = row
        _print_row(method, row)
        if method == args.methods[0]:
            out.update({k: row[k] for k in ("task_seconds",)})
            if "speedup_per_check_vs_fcl" in row:
                out["speedup_per_check_vs_fcl"] = row["speedup_per_check_vs_fcl"]
            base_rm, base_cs = rm, cs
    if args.scaling:
        out["scaling"] = _scaling(args, worlds, vol, base_rm, base_cs)
    return out


def _scaling(args, worlds, vol, rm, cs):
    rows = []
    grid = cs.grid
    base_edges = np.asarray(rm.edges)[: rm.num_edges]
    rng = np.random.default_rng(args.seed + 1)
    for n in args.scaling_n:
        w = jnp.asarray(np.resize(worlds, (n,) + worlds.shape[1:]))
        _, cs_s, csn = _timed(lambda: C.build_cspace(w, vol, label=TARGET, grid=grid), 1)
        first, s, poses = _edges_only(rm, csn, base_edges, 1)
        rows.append(_scale_row("N", n, base_edges.shape[0], s, poses, n, cs_s))
        del w, csn
    for e in args.scaling_e:
        idx = rng.choice(base_edges.shape[0], size=e, replace=e > base_edges.shape[0])
        first, s, poses = _edges_only(rm, cs, base_edges[idx], 1)
        rows.append(_scale_row("E", cs.num_worlds, e, s, poses, cs.num_worlds, None))
    return rows


def _scale_row(axis, n, e, s, poses, worlds, cs_s):
    row = {"vary": axis, "N": n, "E": e, "edge_checks_s": s, "checked_poses": poses,
           "ns_per_pose_world": 1e9 * s / (poses * worlds), "cspace_s": cs_s}
    print(f"  scaling {axis}: N={n:5d} E={e:7d} edge_checks {s:8.3f}s  {row['ns_per_pose_world']:.3f} ns/pose-world"
          + (f"  occupancy {cs_s:.3f}s" if cs_s is not None else ""))
    return row


def _print_row(method, r):
    print(f"[{method}] occupancy/C-space {r['cspace_s']:.3f}s | roadmap build {r['roadmap_build_s']:.3f}s | "
          f"edge checks {r['edge_checks_s']:.3f}s ({r['num_edges']} edges, {r['checked_poses']} poses, "
          f"{r['pose_world_checks']:.3g} pose-world checks, {1e9 * r['ours_s_per_check']:.2f} ns each) | "
          f"search {r['search_s'] if r['search_s'] is None else round(r['search_s'], 3)}s | "
          f"task_seconds {r['task_seconds']:.3f}")
    print(f"   one-call edge kernel (same run) {r['edge_checks_one_call_s']:.3f}s: ours/one-call "
          f"{r['edge_checks_vs_one_call']:.2f}, bits equal {r['one_call_bits_equal']} | "
          f"compiles for a new roadmap size {r['compiles_new_roadmap']}")
    if "fcl_bvh_s_per_check" in r:
        vb = r["fcl_voxel_boxes_s_per_check"]
        print(f"   python-fcl BVH mesh {1e6 * r['fcl_bvh_s_per_check']:.1f} us/check"
              + (f", voxel-box manager {1e6 * vb:.1f} us/check" if vb else "")
              + f" | speedup_per_check_vs_fcl {r['speedup_per_check_vs_fcl']:.0f}x"
              + f" | FCL sample: {r['fcl_sample_checks']} checks, unsound {r['fcl_sample_unsound']}, "
              f"false collisions {r['fcl_sample_false_collisions']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--worlds", type=int, default=100)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--nodes", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods", default="exact,cspace", help="comma list of exact,cspace (first one is headline)")
    ap.add_argument("--fcl-checks", type=int, default=2000)
    ap.add_argument("--voxel-checks", type=int, default=100, help="per world, for the per-voxel box manager")
    ap.add_argument("--no-search", dest="search", action="store_false")
    ap.add_argument("--no-scaling", dest="scaling", action="store_false")
    ap.add_argument("--scaling-n", default="1,10,100,1000")
    ap.add_argument("--scaling-e", default="10000,50000,200000")
    args = ap.parse_args(argv)
    args.methods = [m for m in args.methods.split(",") if m]
    args.scaling_n = [int(x) for x in args.scaling_n.split(",") if x]
    args.scaling_e = [int(x) for x in args.scaling_e.split(",") if x]
    out = run(args)
    print(f"speedup_per_check_vs_fcl {out.get('speedup_per_check_vs_fcl', float('nan')):.0f}  "
          f"task_seconds {out['task_seconds']:.3f}")
    if args.json:
        from mdjax.io import write_json

        write_json(args.json, out)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
