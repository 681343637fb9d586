"""Benchmark: the server side of a ``g3t view --live`` map update, for 100 k and 1 M points.

The map is what the mapper publishes: a ``/g3t/map`` PointCloud2 (x, y, z, rgb) of M points,
here spread over a floor area that grows with M (about 2,500 points per m^2, 3 m high).  Per
size, on a real viser server without a browser (no client: nothing is serialised for a
socket; ``bytes`` are the point payload the changed tiles put on the wire, 9 bytes a point):

* ``decode_ms``: PointCloud2 -> numpy (``convert.cloud_to_xyz_rgb``);
* ``first``: the first map (every tile new; includes the point-size estimate);
* ``grown``: the map after one without its last 1 % of points, which lie in a 2 m x 2 m corner
  (a new chunk appended);
* ``moved``: every point moved by 1 cm (an optimisation that moves the whole map);
* ``same``: the same map again (nothing sent).

Each update: ``*_ms`` (median of ``--repeats``, decode excluded), ``*_bytes`` and
``*_tiles_sent``; ``shown``: the points drawn (at most the ``--max-points`` cap).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from g3t_ros.view.tiles import MAX_POINTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=int, nargs="+", default=[100_000, 1_000_000],
                        help="map sizes (default 100000 1000000)")
    parser.add_argument("--max-points", type=int, default=MAX_POINTS,
                        help=f"the viewer's point cap (default {MAX_POINTS})")
    parser.add_argument("--repeats", type=int, default=3)


def synthetic_map(points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) float32 points over a square floor area of M / 2,500 m^2, 3 m high; (M, 3) uint8."""
    rng = np.random.default_rng(seed)
    side = np.sqrt(points / 2500.0)
    xyz = rng.uniform([0.0, 0.0, 0.0], [side, side, 3.0], (points, 3)).astype(np.float32)
    return xyz, rng.integers(0, 256, (points, 3), dtype=np.uint8)


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - started))
    return float(np.median(times))


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.ros.convert import cloud_to_xyz_rgb, map_cloud_msg
    from g3t_ros.view.scene import ViewScene
    from g3t_ros.view.server import start_server, stop_server

    server = start_server("127.0.0.1", 0, "g3t bench view")
    figures: dict = {"max_points": args.max_points}
    try:
        for m in args.points:
            extra_xyz, extra_rgb = synthetic_map(max(1, m // 100), seed=1)
            extra_xyz *= np.array([2.0, 2.0, 3.0], np.float32) / extra_xyz.max(axis=0)  # a 2 m x 2 m corner
            base_xyz, base_rgb = synthetic_map(m - len(extra_xyz))
            xyz, rgb = np.concatenate([base_xyz, extra_xyz]), np.concatenate([base_rgb, extra_rgb])
            moved = xyz + np.float32(0.01)
            msg = map_cloud_msg(xyz, rgb, 0)
            row: dict = {"decode_ms": _median_ms(lambda msg=msg: cloud_to_xyz_rgb(msg), args.repeats)}
            for name, before, after in (("first", None, (xyz, rgb)), ("grown", (base_xyz, base_rgb), (xyz, rgb)),
                                        ("moved", (xyz, rgb), (moved, rgb)), ("same", (xyz, rgb), (xyz, rgb))):
                times, update = [], None
                for _ in range(args.repeats):
                    scene = ViewScene(server, args.max_points)
                    if before is not None:
                        scene.show_map(*before)
                    started = time.perf_counter()
                    update = scene.show_map(*after)
                    times.append(1e3 * (time.perf_counter() - started))
                    server.scene.reset()
                    server.gui.reset()
                row[f"{name}_ms"] = float(np.median(times))
                row[f"{name}_bytes"] = update.bytes
                row[f"{name}_tiles_sent"] = len(update.changed)
            row["shown"] = update.points_shown
            figures[f"points_{m}"] = row
    finally:
        stop_server(server)
    return figures
