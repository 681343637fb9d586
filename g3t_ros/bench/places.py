"""Benchmark: place detection and verification per keyframe against a 10-robot, 1,000-keyframe database.

Real places first: the two robots of the README's example (the large room, path seeds 1 and 2,
started 1.3 m and 90 deg apart; ``--frames`` frames at 30 Hz, 640x480, exact sensor) mapped by the
rgbd pipeline, which makes one place per keyframe.  The database: robot A's places copied to each
of ``--robots`` robots (``--keyframes`` per robot, cycling through A's), each copy's descriptors
with ``--flips`` random bits flipped (so no two share their words exactly, as two views of one
place do not) and its points moved by a random yaw and shift (another robot's map frame).  Each
robot's fleet mapper holds one chunk so that its places are indexed.  Then robot B's places go in
one at a time (``Fleet.add_places``, what the mapper does per keyframe): retrieval of the top-k
(``place_top_k``) from the database, verification of each candidate (mutual-nearest ORB matches,
2-point RANSAC, GA-Procrustes refit), the merge gate and, once merged, the robot graph.

Figures per query keyframe (ms, median and p90): ``retrieval_ms`` (``PlaceDatabase.query``),
``verify_ms`` (one candidate), ``per_keyframe_ms`` (all of ``add_places``); the database's size
(places, keypoints), the matches accepted (robot B sees part of what robot A saw, so it merges
with the robots) and the size of one place message as it goes over DDS (``place_msg_bytes``:
its serialised CDR, 48 bytes a keypoint plus the header and field list; needs rclpy).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, default=10, help="robots in the database")
    parser.add_argument("--keyframes", type=int, default=100, help="keyframes (places) per robot in the database")
    parser.add_argument("--frames", type=int, default=300, help="frames of each source sequence (30 Hz)")
    parser.add_argument("--flips", type=int, default=12, help="descriptor bits flipped in each database copy")
    parser.add_argument("--queries", type=int, default=0, help="query keyframes (0: all of robot B's)")


def _real_places(frames: int):
    """Robot A's and robot B's places, as their pipelines make them, with their points moved into
    their robot's first gravity frame (through its mapper's chunk poses): each robot's places then
    stand in one chunk (0) of the benchmark's one-chunk mappers."""
    from g3t_ros.backends.choice import BackendChoice
    from g3t_ros.inference.pipeline import InferencePipeline
    from g3t_ros.mapping.frames import R_MAP_GRAV
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.synth import SynthConfig, render_sequence

    choice = BackendChoice(camera="g3t_synth")
    out = {}
    for robot, path_seed, start in (("a", 1, (-0.6, 0.2, 0.0)), ("b", 2, (0.6, -0.3, 90.0))):
        seq = render_sequence(SynthConfig(frames=frames, seed=2, path_seed=path_seed, start=start, room="large"))
        pipeline, mapper = InferencePipeline(choice.make(choice.camera_preset())), Mapper()
        for frame in seq:
            for pred in pipeline.push(frame):
                mapper.add_chunk(pred)
        for pred in pipeline.flush():
            mapper.add_chunk(pred)
        poses = mapper.chunk_poses()  # T_map_chunk; the map is the first gravity frame turned z-up
        out[robot] = [dataclasses.replace(
            p, chunk_id=0, xyz_chunk=((p.xyz_chunk @ poses[p.chunk_id][:3, :3].T + poses[p.chunk_id][:3, 3])
                                      @ R_MAP_GRAV).astype(np.float32))
            for p in pipeline.take_places() if p.chunk_id in poses]
    return out


def _copy(place, stamp: int, flips: int, T: np.ndarray, rng):
    """``place`` as robot k saw it: its bits ``flips`` off, its points in robot k's frame (``T``)."""
    from g3t_ros.places.place import Place
    from g3t_ros.places.words import words_of

    bits = np.unpackbits(place.desc, axis=1)
    rows = np.repeat(np.arange(len(bits)), flips)
    bits[rows, rng.integers(0, 256, rows.size)] ^= 1
    desc = np.packbits(bits, axis=1)
    xyz = (place.xyz_chunk @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    return Place(stamp, 0, xyz, desc, words_of(desc))


def _one_chunk(stamps: list[int]):
    from g3t_ros.chunk import ChunkPrediction

    n = len(stamps)
    points = np.zeros((n, 2, 2, 3), np.float32) + [0, 0, 2]
    eye3 = np.tile(np.eye(3), (n, 1, 1))
    return ChunkPrediction(0, "sequential", np.array(stamps, np.int64), "gravity", points,
                           np.ones((n, 2, 2), np.float32), np.zeros((n, 2, 2, 3), np.uint8),
                           np.tile(np.eye(4), (n, 1, 1)), eye3, eye3, metric=True)


def measure(args: argparse.Namespace) -> dict:
    from rclpy.serialization import serialize_message

    from g3t_ros.geometry import simy3
    from g3t_ros.mapping.fleet import Fleet
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.places.verify import PlaceRejected, verify_places
    from g3t_ros.ros.places_msg import place_msg

    started = time.perf_counter()
    real = _real_places(args.frames)
    setup_s = time.perf_counter() - started
    rng = np.random.default_rng(0)
    robots = [f"robot{k}" for k in range(args.robots)]
    t0 = time.perf_counter()
    mappers = {}
    for robot in robots:  # a robot's mapper holding one chunk and its places (indexed, as a prior map's)
        T = simy3.matrix(np.array([*rng.uniform(-3, 3, 3), rng.uniform(-np.pi, np.pi)]))  # its map frame
        stamps = list(range(1, args.keyframes + 1))
        mappers[robot] = Mapper()
        mappers[robot].add_chunk(_one_chunk(stamps))
        mappers[robot].add_places([_copy(real["a"][i % len(real["a"])], s, args.flips, T, rng)
                                   for i, s in enumerate(stamps)])
    fleet = Fleet([*robots, "query"], mappers=mappers)
    build_s = time.perf_counter() - t0
    queries = real["b"][: args.queries or None]
    fleet.add_chunk("query", _one_chunk(sorted({int(p.stamp_ns) for p in queries})))

    cfg = fleet.config.place
    retrieval, verification, per_keyframe = [], [], []
    for place in queries:
        t = time.perf_counter()
        hits = fleet.database.query(place.words, cfg.top_k, exclude_group="query", min_score=cfg.min_score)
        retrieval.append((time.perf_counter() - t) * 1e3)
        for hit in hits:
            t = time.perf_counter()
            try:
                verify_places(place, fleet.mappers[hit.group].places[hit.key], cfg, False, np.random.default_rng(0))
            except PlaceRejected:
                pass
            verification.append((time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        fleet.add_places("query", [place])  # retrieval, verification, merge gate, robot graph
        per_keyframe.append((time.perf_counter() - t) * 1e3)
    keypoints = [p.count for p in real["a"] + real["b"]]
    msg = place_msg(real["b"][len(real["b"]) // 2])

    def dist(x):
        return {"median": round(float(np.median(x)), 3), "p90": round(float(np.percentile(x, 90)), 3)} if x else None

    return {"database_places": len(fleet.database), "database_robots": args.robots,
            "query_keyframes": len(queries), "per_keyframe_ms": dist(per_keyframe),
            "retrieval_ms": dist(retrieval), "verify_ms": dist(verification),
            "candidates_per_keyframe": round(len(verification) / max(len(queries), 1), 2),
            "keypoints_per_place": {"median": int(np.median(keypoints)), "min": int(min(keypoints)),
                                    "max": int(max(keypoints))},
            "place_msg_bytes": len(serialize_message(msg)), "place_msg_keypoints": msg.width,
            "database_build_s": round(build_s, 2), "real_places_s": round(setup_s, 1),
            "matches_accepted": fleet.stats["matches_accepted"], "matches_rejected": fleet.stats["matches_rejected"],
            "merged_robots": fleet.stats["merged_robots"]}
