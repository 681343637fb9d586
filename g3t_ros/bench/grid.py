"""Benchmark: refreshing the occupancy grid of a 1-million-point map (``MapGrid.refresh``, what
``Mapper.grid()`` runs after each optimisation).

The map: ``--chunks`` gravity chunks (default 50) of ``--frames`` keyframes (25), each a box room
of 4 m x 4 m x 2.6 m walked by its cameras along a 1.5 m arc at 1.2 m height, the rooms side by
side in 10 columns 5 m apart.  Each keyframe keeps a 120 x 160 pointmap (a 640 x 480 image at the
mapper's default 4-pixel stride: ray_stride 2 casts 4,800 rays a keyframe), and each chunk cloud
``--points / --chunks`` points.  Timed, each with its parts (``place``: the map points and cameras
into the map frame; ``floor``; ``obstacles``: layout and bincount; ``cast``; ``draw``; ``paste``;
``total``; ``total_cpu_ms``: this process's CPU time, which a busy machine does not inflate), median
of ``--repeats``:

* ``first``: the first refresh, every chunk cast (once);
* ``unchanged``: nothing moved;
* ``loop_closure``: every chunk turned by 0.1-0.5 deg and shifted by 2-10 cm in x, y (its
  segments drawn again where it is now);
* ``nudged``: every chunk shifted by 5 mm after that (its cells only pasted);
* ``lifted``: every odd chunk raised by 6 cm, then lowered again, and so on (more than half a cell
  against the floor, which the even chunks hold: half the chunks cast again each time).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

ROOM_LO = np.array([-2.0, -1.4, -1.0])  # gravity frame: x right, y down (floor at y = 1.2), z forward
ROOM_HI = np.array([2.0, 1.2, 3.0])
H, W = 120, 160
K = np.array([[130.0, 0.0, W / 2 - 0.5], [0.0, 130.0, H / 2 - 0.5], [0.0, 0.0, 1.0]])  # 63 deg wide


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--chunks", type=int, default=50)
    parser.add_argument("--frames", type=int, default=25)
    parser.add_argument("--repeats", type=int, default=5)


def room_chunk(frames: int):
    """(T_chunk_cam (N, 4, 4), points (N, H, W, 3) float32) of cameras walking an arc in the room."""
    T = np.tile(np.eye(4), (frames, 1, 1))
    for k in range(frames):
        a, yaw = -0.4 + 0.8 * k / max(frames - 1, 1), 0.9 * np.sin(2 * np.pi * k / frames)
        T[k, :3, :3] = [[np.cos(yaw), 0.0, np.sin(yaw)], [0.0, 1.0, 0.0], [-np.sin(yaw), 0.0, np.cos(yaw)]]
        T[k, :3, 3] = [1.5 * np.sin(a), 0.0, 0.5 * (1 - np.cos(a))]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
    points = np.empty((frames, H, W, 3), np.float32)
    for k in range(frames):
        d, o = rays_cam @ T[k, :3, :3].T, T[k, :3, 3]
        with np.errstate(divide="ignore"):
            t = np.where(d > 0, (ROOM_HI - o) / d, (ROOM_LO - o) / d)
        t = np.where(np.isfinite(t) & (t > 0), t, np.inf).min(axis=1)
        points[k] = (o + t[:, None] * d).reshape(H, W, 3)
    return T, points


def chunk_pose(cid: int) -> np.ndarray:
    """T_map_chunk of room ``cid``: 10 rooms a row, 5 m apart, each turned by its own yaw."""
    from g3t_ros.mapping.frames import R_MAP_GRAV

    yaw = 0.3 * cid
    T = np.eye(4)
    T[:3, :3] = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1]]) @ R_MAP_GRAV
    T[:3, 3] = [5.0 * (cid % 10), 5.0 * (cid // 10), 0.0]
    return T


def moved(poses: dict, yaw_deg: float, shift: float, lift: float = 0.0) -> dict:
    """Every pose turned about its own origin by up to ``yaw_deg`` and shifted in x, y by up to
    ``shift`` (chunk by chunk a fifth to all of it), every odd chunk lifted by ``lift`` (so that
    the floor, which the even chunks hold, stays)."""
    out = {}
    for cid, T in poses.items():
        a = np.radians(yaw_deg) * (1 + cid % 5) / 5
        T2 = T.copy()
        T2[:2, :3] = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ T[:2, :3]
        T2[:3, 3] += [shift * (1 + cid % 5) / 5, -shift * (1 + cid % 3) / 3, lift * (cid % 2)]
        out[cid] = T2
    return out


def build(args: argparse.Namespace):
    """(store, assembly, poses) of the synthetic map."""
    from g3t_ros.mapping.chunk_store import ChunkStore, StoredChunk
    from g3t_ros.mapping.map_assembly import MapAssembly, chunk_cloud

    T_chunk_cam, points = room_chunk(args.frames)
    conf = np.ones(points.shape[:3], np.float32)
    xyz, rgb = chunk_cloud(points, conf, np.zeros(points.shape, np.uint8), 0.02, 0.5, 0.0)
    per_chunk = args.points // args.chunks
    rng = np.random.default_rng(0)
    store, assembly = ChunkStore(0), MapAssembly(0.02)
    stamps = np.arange(args.frames, dtype=np.int64)
    for cid in range(args.chunks):
        store.add(StoredChunk(cid, "sequential", "gravity", True, stamps + cid * args.frames, T_chunk_cam,
                              np.tile(np.eye(3), (args.frames, 1, 1)), points, conf))  # pointmaps shared
        pick = rng.choice(len(xyz), per_chunk, replace=per_chunk > len(xyz))
        assembly.add(cid, xyz[pick], rgb[pick])
    return store, assembly, {cid: chunk_pose(cid) for cid in range(args.chunks)}


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.mapping.grid import GridConfig, MapGrid

    store, assembly, poses = build(args)
    grid = MapGrid(GridConfig(), conf_rel=0.5, conf_min=0.0)
    out: dict = {}

    def run(name: str, pose_sets: list[dict]) -> None:
        refreshes, cpu_ms = [], []
        for p in pose_sets:
            cpu = time.process_time()
            cells = grid.refresh(store, assembly, p).cells
            cpu_ms.append((time.process_time() - cpu) * 1e3)
            refreshes.append(dict(grid.last_refresh))
        parts = {k: statistics.median(r["timings"].get(k, 0.0) for r in refreshes)
                 for k in refreshes[0]["timings"]}
        out[name] = {**{k: round(v, 2) for k, v in parts.items()}, "total_cpu_ms": round(statistics.median(cpu_ms), 2),
                     "chunks_cast": refreshes[-1]["chunks_cast"], "chunks_drawn": refreshes[-1]["chunks_drawn"]}
        out["occupied_cells"], out["free_cells"] = int((cells == 100).sum()), int((cells == 0).sum())

    run("first", [poses])
    run("unchanged", [poses] * args.repeats)
    closures = [moved(poses, 0.5 * (r + 1) / args.repeats, 0.1 * (r + 1) / args.repeats) for r in range(args.repeats)]
    run("loop_closure", closures)
    run("nudged", [moved(closures[-1], 0.0, 0.005)] * args.repeats)
    run("lifted", [moved(closures[-1], 0.0, 0.0, 0.06 * ((r + 1) % 2)) for r in range(args.repeats)])
    info = grid.last_refresh
    out.update(points=info["points"], chunks=args.chunks, keyframes=args.chunks * args.frames,
               rays_cast_per_keyframe=(H // 2) * (W // 2), segments=info["segments"],
               grid_cells=f"{info['rows']} x {info['cols']}", kept_mb=round(grid.nbytes / 2**20, 1))
    return out
