"""Benchmark: soak run of the streaming pipeline and mapper over a long synthetic sequence.

Drives the ROS-free ``InferencePipeline`` and ``Mapper`` (the code both nodes run) over
``--keyframes`` frames of a ``g3t_ros.synth`` sequence (every frame a keyframe, so the keyframe
count equals the frame count; 160x120 by default, which keeps 2,000 keyframes to a few
minutes).  The camera path loops every 10 s, so the map revisits the same room again and again:
the fused map must stay bounded by the voxel grid and loop closure keeps finding old places.

The keyframe archive gets ``--archive-max-mb`` and the mapper's stored alignment pointmaps
``--align-store-max-mb`` (both scaled down with the images, so that they fill and thin within
the run).  Sampled at each checkpoint (default: every quarter of the run) after a garbage
collection: resident memory (``VmRSS`` of /proc/self/status), the C heap's bytes in use and
free (glibc ``mallinfo2``: what the allocator holds but does not return), map points and bytes,
chunks, the stored alignment pointmaps (bytes, thinning level, frames dropped), the keyframe
archive's size and bytes and the frames waiting in the pipeline's chunker (the only queue
between input and mapper in-process).  ``rss_ratio`` = RSS at the end / RSS at the first
checkpoint (issue bound: <= 1.2 from keyframe 500 to 2,000); ``heap_in_use_ratio`` the same for
the heap in use (the live data, without what the allocator keeps free).
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--keyframes", type=int, default=2000, help="frames of the sequence (all keyframes)")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--backend", default="rgbd", help="registered backend name")
    parser.add_argument("--voxel-size", type=float, default=0.02, help="map voxel edge, metres")
    parser.add_argument("--archive-max-mb", type=float, default=16.0,
                        help="keyframe archive budget (PipelineConfig.archive_max_mb, 0 = unbounded); the default "
                             "holds ~300 keyframes at 160x120, as the library's 256 MB does at 640x480")
    parser.add_argument("--align-store-max-mb", type=float, default=16.0,
                        help="budget of the mapper's stored alignment pointmaps (MapperConfig.align_store_max_mb, "
                             "0 = unbounded); scaled like --archive-max-mb from the library's 256 MB")
    parser.add_argument("--checkpoints", type=int, nargs="+", default=None,
                        help="keyframes at which to sample (default: each quarter of the run)")


def measure(args: argparse.Namespace) -> dict:
    checkpoints = args.checkpoints or [args.keyframes * q // 4 for q in (1, 2, 3, 4)]
    return soak(args.keyframes, checkpoints, width=args.width, height=args.height, backend=args.backend,
                voxel_size=args.voxel_size, archive_max_mb=args.archive_max_mb,
                align_store_max_mb=args.align_store_max_mb)


def rss_mb() -> float:
    """Resident set size of this process in MiB (Linux /proc/self/status VmRSS)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise OSError("no VmRSS in /proc/self/status")


def soak(keyframes: int, checkpoints: list[int], width: int = 160, height: int = 120, backend: str = "rgbd",
         voxel_size: float = 0.02, archive_max_mb: float = 16.0, align_store_max_mb: float = 16.0) -> dict:
    """Run ``keyframes`` synthetic keyframes through pipeline and mapper; figures at ``checkpoints``."""
    from g3t_ros.allocator import release_free_heap
    from g3t_ros.backends import make_backend
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.mapping.mapper import Mapper, MapperConfig
    from g3t_ros.synth import SynthConfig, render_sequence

    checkpoints = sorted(set(checkpoints) | {keyframes})
    if checkpoints[0] < 1 or checkpoints[-1] > keyframes:
        raise ValueError(f"checkpoints must lie in [1, {keyframes}], got {checkpoints}")
    seq = render_sequence(SynthConfig(frames=keyframes, width=width, height=height))
    pipeline = InferencePipeline(make_backend(backend), PipelineConfig(keyframe_every=1, archive_max_mb=archive_max_mb))
    mapper = Mapper(MapperConfig(voxel_size=voxel_size, align_store_max_mb=align_store_max_mb))
    samples, pending_max, rejected = [], 0, 0
    started, cpu_started = time.perf_counter(), time.process_time()

    def add(preds) -> None:
        nonlocal rejected
        for pred in preds:
            rejected += not mapper.add_chunk(pred).accepted
            release_free_heap()  # as the mapper node does after each chunk

    for i in range(keyframes):
        add(pipeline.push(seq[i]))
        pending_max = max(pending_max, pipeline.stats["pending_keyframes"])
        if i + 1 in checkpoints:
            samples.append(_sample(i + 1, pipeline, mapper, time.perf_counter() - started))
    add(pipeline.flush())
    first, last = samples[0], samples[-1]
    stats = mapper.stats
    return {
        **{f"rss_mb_at_{s['keyframe']}": s["rss_mb"] for s in samples},
        "keyframes": keyframes,
        "size": f"{width}x{height}",
        "backend": backend,
        "seconds": round(time.perf_counter() - started, 1),
        "cpu_seconds": round(time.process_time() - cpu_started, 1),
        "first_checkpoint": first["keyframe"],
        "rss_mb_at_end": last["rss_mb"],
        "rss_ratio": round(last["rss_mb"] / first["rss_mb"], 3),
        "heap_in_use_ratio": first["heap_in_use_mb"] and round(last["heap_in_use_mb"] / first["heap_in_use_mb"], 3),
        "map_points": stats["map_points"],
        "map_points_at_first_checkpoint": first["map_points"],
        "chunks": stats["chunks"],
        "loops_accepted": stats["loops_accepted"],
        "loops_rejected": stats["loops_rejected"],
        "chunks_rejected": rejected,
        "pending_keyframes_max": pending_max,
        "archive_keyframes": last["archive_keyframes"],
        "archive_mb": last["archive_mb"],
        "archive_spacing": pipeline.stats["archive_spacing"],
        "archive_max_mb": archive_max_mb,
        "align_store_mb": last["align_store_mb"],
        "align_store_max_mb": align_store_max_mb,
        "align_store_level": stats["align_store_level"],
        "align_frames_dropped": stats["align_frames_dropped"],
        "align_frames_coarsened": stats["align_frames_coarsened"],
        "samples": {str(s["keyframe"]): s for s in samples},
    }


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                      "fsmblks", "uordblks", "fordblks", "keepcost")]


def heap_mb() -> tuple[float, float] | None:
    """(in use, free) MiB of the C heap (glibc ``mallinfo2``; None elsewhere)."""
    try:
        mallinfo2 = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None
    mallinfo2.restype = _MallInfo2
    info = mallinfo2()
    return (info.uordblks + info.hblkhd) / 2**20, info.fordblks / 2**20


def _sample(keyframe: int, pipeline, mapper, seconds: float) -> dict:
    gc.collect()
    stats, mstats = pipeline.stats, mapper.stats
    heap = heap_mb()
    map_bytes = sum(xyz.nbytes + rgb.nbytes for xyz, rgb in mapper.assembly.clouds.values())
    return {"keyframe": keyframe, "seconds": round(seconds, 1), "rss_mb": round(rss_mb(), 1),
            "heap_in_use_mb": heap and round(heap[0], 1), "heap_free_mb": heap and round(heap[1], 1),
            "map_points": mstats["map_points"], "map_mb": round(map_bytes / 2**20, 1), "chunks": mstats["chunks"],
            "align_store_mb": round(mstats["align_store_bytes"] / 2**20, 1),
            "align_store_level": mstats["align_store_level"], "align_frames_dropped": mstats["align_frames_dropped"],
            "archive_keyframes": stats["archive_keyframes"], "archive_mb": round(stats["archive_bytes"] / 2**20, 1),
            "pending_keyframes": stats["pending_keyframes"]}

