"""Benchmark: re-placing and packing a 1-million-point map.

``--chunks`` chunk clouds of ``--points / --chunks`` points each (chunk frame) are re-placed by new
chunk poses (one vectorised similarity per chunk, written straight into the (M,) x, y, z, rgb
record array a PointCloud2 carries: ``MapAssembly.packed``, ``replace_1m_ms``).  Also timed:
inserting one more chunk (voxels already occupied are skipped: ``insert_chunk_into_1m_ms``), the
full voxel merge that prunes the chunk clouds after an optimisation (``merge_1m_ms``) and the
memory of the stored map.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--chunks", type=int, default=100)
    parser.add_argument("--voxel-size", type=float, default=0.02)
    parser.add_argument("--repeats", type=int, default=5)


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.geometry.simy3 import matrix as simy3_matrix
    from g3t_ros.mapping.map_assembly import MapAssembly

    rng = np.random.default_rng(0)
    per_chunk = args.points // args.chunks
    assembly = MapAssembly(args.voxel_size)
    poses = {}
    for cid in range(args.chunks):
        # a 4 m x 3 m x 4 m room per chunk, chunks 1 m apart: distinct voxels, nothing merges
        xyz = rng.uniform([0, 0, 0], [4, 3, 4], (per_chunk, 3)).astype(np.float32)
        assembly.add(cid, xyz, rng.integers(0, 255, (per_chunk, 3), dtype=np.uint8))
        poses[cid] = simy3_matrix([cid * 1.0, 0.0, 0.0, 0.01 * cid, 0.0])
    replace = []
    for r in range(args.repeats):
        moved = {cid: T @ simy3_matrix([0.001 * r, 0, 0, 0.0001 * r, 0]) for cid, T in poses.items()}
        t0 = time.perf_counter()
        packed = assembly.packed(moved)
        replace.append((time.perf_counter() - t0) * 1e3)
    extra = rng.uniform([0, 0, 0], [4, 3, 4], (per_chunk, 3)).astype(np.float32)
    poses[args.chunks] = simy3_matrix([args.chunks * 0.5, 0.0, 0.0, 0.0, 0.0])  # inside chunks 50-53
    t0 = time.perf_counter()
    kept = assembly.insert(args.chunks, extra, np.zeros((per_chunk, 3), np.uint8), poses)
    insert_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    merged, _ = assembly.merge(poses)
    merge_ms = (time.perf_counter() - t0) * 1e3
    stored = sum(x.nbytes + c.nbytes for x, c in assembly.clouds.values())
    return {
        "replace_1m_ms": float(np.median(replace)),
        "replace_1m_min_ms": float(np.min(replace)),
        "insert_chunk_into_1m_ms": insert_ms,
        "insert_kept_points": kept,
        "merge_1m_ms": merge_ms,
        "points": int(packed.shape[0]),
        "points_after_merge": int(merged.shape[0]),
        "stored_bytes_per_point": stored / max(assembly.num_points(), 1),
        "packed_bytes": int(packed.nbytes),
    }
