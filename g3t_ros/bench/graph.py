"""Benchmark: iSAM2 update per chunk on a 1,000-chunk graph; batch solve of 300 chunks.

The graph is synthetic: a random walk of chunk poses (about 0.5 m and 5 deg of yaw per chunk),
sequential edges with noisy measurements and a loop edge (robust kernel) every ``--loop-every``
chunks back to a chunk ``--loop-span`` earlier.  Timings are wall-clock per call.
"""
from __future__ import annotations

import argparse
import functools
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--chunks", type=int, default=1000, help="chunks in the incremental run")
    parser.add_argument("--batch-chunks", type=int, default=300, help="chunks in the batch solve")
    parser.add_argument("--loop-every", type=int, default=20)
    parser.add_argument("--loop-span", type=int, default=15, help="how far back a loop edge reaches")
    parser.add_argument("--group", choices=("simy3", "sim3", "both"), default="both")
    parser.add_argument("--fix-scale", action="store_true", help="hold scale at 1 (4-DoF / 6-DoF)")
    parser.add_argument("--loop-kernel-param", type=float, default=None,
                        help="Cauchy parameter of loop edges (default: the mapper's)")
    parser.add_argument("--seed", type=int, default=0)


def synthetic_problem(n: int, group: str, fix_scale: bool, loop_every: int, loop_span: int, seed: int = 0):
    """Ground-truth poses (n, 4, 4) and edges [(i, j, T_i_j measured, kind)] of a random walk."""
    from scipy.spatial.transform import Rotation

    from g3t_ros.geometry import Sim3, simy3

    rng = np.random.default_rng(seed)
    poses = [np.eye(4)]
    for _ in range(n - 1):
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec([0.0, rng.normal(0, 0.08), 0.0]).as_matrix()
        step[:3, 3] = [rng.normal(0, 0.1), rng.normal(0, 0.02), 0.5]
        poses.append(poses[-1] @ step)
    poses = np.array(poses)

    def noisy(T):
        if group == "simy3":
            v = np.concatenate([rng.normal(0, 0.01, 3), [rng.normal(0, 0.005)]]
                               + ([] if fix_scale else [[rng.normal(0, 0.002)]]))
            return T @ simy3.matrix(v)
        noise = np.eye(4)
        noise[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.005, 3)).as_matrix()
        if not fix_scale:
            noise[:3, :3] *= np.exp(rng.normal(0, 0.002))
        noise[:3, 3] = rng.normal(0, 0.01, 3)
        return T @ noise

    def relative(i, j):  # T_i_j from T_world_i, T_world_j
        return (Sim3.from_matrix(poses[i]).inverse() @ Sim3.from_matrix(poses[j])).matrix()

    edges = []
    for j in range(1, n):
        edges.append((j - 1, j, noisy(relative(j - 1, j)), "sequential"))
        if j % loop_every == 0 and j - loop_span >= 0:
            i = j - loop_span
            edges.append((i, j, noisy(relative(i, j)), "loop"))
    return poses, edges


def _sigmas(group: str, fix_scale: bool) -> np.ndarray:
    if group == "simy3":
        return np.array([0.01, 0.01, 0.01, 0.005] + ([] if fix_scale else [0.002]))
    return np.array([0.005] * 3 + [0.01] * 3 + ([] if fix_scale else [0.002]))


def _build(group, fix_scale, n, args):
    from g3t_ros.mapping.mapper import MapperConfig
    from g3t_ros.mapping.pose_graph import PoseGraph

    poses, edges = synthetic_problem(n, group, fix_scale, args.loop_every, args.loop_span, args.seed)
    graph = PoseGraph(group, fix_scale=fix_scale)
    cfg = MapperConfig()  # the mapper's default loop kernel
    k = cfg.loop_kernel_param if args.loop_kernel_param is None else args.loop_kernel_param
    graph.add_edge = functools.partial(graph.add_edge, kernel=cfg.loop_kernel, kernel_param=k)
    sig = _sigmas(group, fix_scale)
    by_j: dict[int, list] = {}
    for e in edges:
        by_j.setdefault(e[1], []).append(e)
    return poses, graph, sig, by_j


def measure_group(group: str, fix_scale: bool, args) -> dict:
    from g3t_ros.mapping.pose_graph import TIGHT_PRIOR_SIGMA

    # incremental: one iSAM2 update per arriving chunk (node + its edges)
    poses, graph, sig, by_j = _build(group, fix_scale, args.chunks, args)
    graph.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    graph.update()
    times, loop_times = [], []
    guess = np.eye(4)
    for j in range(1, args.chunks):
        seq = [e for e in by_j[j] if e[3] == "sequential"][0]
        guess = graph.raw_pose(j - 1) @ seq[2]
        t0 = time.perf_counter()
        graph.add_node(j, guess)
        for i, jj, Z, kind in by_j[j]:
            graph.add_edge(i, jj, Z, sig, robust=(kind == "loop"), kind=kind)
        graph.update()
        dt = (time.perf_counter() - t0) * 1e3
        (loop_times if len(by_j[j]) > 1 else times).append(dt)
    all_times = np.array(times + loop_times)

    # batch: LM over batch-chunks nodes from a chained (odometry) initial guess
    poses_b, graph_b, sig, by_j = _build(group, fix_scale, args.batch_chunks, args)
    graph_b.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    chained = np.eye(4)
    for j in range(1, args.batch_chunks):
        seq = [e for e in by_j[j] if e[3] == "sequential"][0]
        chained = chained @ seq[2]
        graph_b.add_node(j, chained)
        for i, jj, Z, kind in by_j[j]:
            graph_b.add_edge(i, jj, Z, sig, robust=(kind == "loop"), kind=kind)
    t0 = time.perf_counter()
    iterations = graph_b.optimize()
    batch_ms = (time.perf_counter() - t0) * 1e3
    return {
        "isam2_update_median_ms": float(np.median(all_times)),
        "isam2_update_p90_ms": float(np.percentile(all_times, 90)),
        "isam2_update_max_ms": float(all_times.max()),
        "isam2_loop_update_median_ms": float(np.median(loop_times)) if loop_times else None,
        f"batch_{args.batch_chunks}_ms": batch_ms,
        "batch_iterations": iterations,
        "chunks": args.chunks,
        "dof": graph.dof,
    }


def measure(args: argparse.Namespace) -> dict:
    groups = ("simy3", "sim3") if args.group == "both" else (args.group,)
    results = {g: measure_group(g, args.fix_scale, args) for g in groups}
    first = results[groups[0]]
    out = {
        "isam2_update_median_ms": first["isam2_update_median_ms"],
        f"batch_{args.batch_chunks}_ms": first[f"batch_{args.batch_chunks}_ms"],
        "group": groups[0],
    }
    out.update(results)
    return out
