"""Benchmark: rgbd backend time per 25-frame chunk at 640x480.

Frames come from ``--sequence`` (a TUM folder or bag: its first ``--frames`` frames) or, by
default, from the built-in synthetic scene (``g3t_ros.synth``) at 640x480 and 10 Hz.  The
backend takes the source's camera preset (``--camera`` to override) as ``g3t map`` does: a
freiburg1 sequence is tracked for its rolling shutter (bundle adjustment), the synthetic scene
for a global shutter (dense alignment).  The
chunk is predicted ``--repeats`` times after one warm-up, with the backend's feature cache off
(every prediction extracts all its frames, as a chunk of new frames would); the figures are
wall-clock seconds, plus the process CPU time (which other load on a shared machine does not
inflate as much) and the load average at the end.

``--stream SEQUENCE``: the whole inference pipeline (keyframe archive, loop detection, chunks of
25 with 7 overlap, loop chunks, the backend's feature cache) over every 5th frame of a
sequence, plus building the chunk messages: the CPU that inference_node's worker needs for it.
"""
from __future__ import annotations

import argparse
import itertools
import os
import time

TARGET_S = 0.75  # median seconds per 25-frame chunk on a 2-core machine (issue 4)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sequence", help="TUM folder or bag to take the frames from (default: synthetic)")
    parser.add_argument("--frames", type=int, default=25, help="frames per chunk (default 25)")
    parser.add_argument("--repeats", type=int, default=5, help="timed predictions (default 5)")
    parser.add_argument("--features", type=int, default=800,
                        help="ORB features per frame (default 800, the backend default)")
    parser.add_argument("--workers", type=int, default=2,
                        help="threads for the per-frame work (default 2, the backend default)")
    parser.add_argument("--stream", metavar="SEQUENCE",
                        help="instead: feed every --keyframe-every-th frame of this TUM folder or bag through the "
                             "inference pipeline (chunks, loops, keyframe archive), as inference_node's worker does, "
                             "and report its CPU time (no ROS)")
    parser.add_argument("--camera", help="camera preset or camera.yaml of the frames (default: the source's, "
                                         "g3t_synth for the synthetic scene)")
    parser.add_argument("--keyframe-every", type=int, default=5,
                        help="with --stream: keyframe every k-th frame (default 5)")


def _frames(args: argparse.Namespace) -> tuple[list, str]:
    if args.sequence:
        from g3t_ros.io.sources import open_sequence

        return list(itertools.islice(open_sequence(args.sequence), args.frames)), str(args.sequence)
    from g3t_ros.synth import SynthConfig, render_sequence

    return list(render_sequence(SynthConfig(frames=args.frames, fps=10.0))), "synthetic 640x480 @ 10 Hz"


def _backend(args: argparse.Namespace, source: str | None, **params):
    """The rgbd backend with the camera preset of ``source`` (None: the synthetic scene)."""
    from g3t_ros.backends import make_backend
    from g3t_ros.io.cameras import CAMERAS, camera_or_default, resolve_camera

    if args.camera:
        camera = resolve_camera(args.camera)
    else:
        camera = CAMERAS["g3t_synth"] if source is None else camera_or_default(source)
    return make_backend("rgbd", camera=camera, intrinsics=camera.K, n_features=args.features, workers=args.workers,
                        **params)


def measure_stream(args: argparse.Namespace) -> dict:
    """The pipeline's CPU time over a whole sequence: what the inference node's worker needs."""
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.io.sources import open_sequence
    from g3t_ros.ros import convert

    frames = [f for i, f in enumerate(open_sequence(args.stream)) if i % args.keyframe_every == 0]
    backend = _backend(args, args.stream)
    pipeline = InferencePipeline(backend, PipelineConfig(keyframe_every=1))
    t0, c0 = time.perf_counter(), time.process_time()
    predictions = [p for f in frames for p in pipeline.push(f)] + pipeline.flush()
    t1, c1 = time.perf_counter(), time.process_time()
    for p in predictions:  # the chunk messages the node would publish, at the default stride
        convert.chunk_cloud_msg(p, 4), convert.chunk_poses_msg(p), convert.chunk_info_msg(p, 4)
    c2 = time.process_time()
    return {
        "source": str(args.stream), "keyframes": len(frames), "keyframe_every": args.keyframe_every,
        "chunks": sum(p.kind == "sequential" for p in predictions),
            "loop_chunks": sum(p.kind == "loop" for p in predictions),
        "pipeline_wall_s": round(t1 - t0, 3), "pipeline_cpu_s": round(c1 - c0, 3),
        "chunk_messages_cpu_s": round(c2 - c1, 3),
        "cpu_ms_per_keyframe": round(1000 * (c2 - c0) / len(frames), 1),
        "stage_wall_s": {k: round(sum(p.info["timing_s"][k] for p in predictions), 3)
                         for k in predictions[0].info["timing_s"]} if predictions else {},
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def measure(args: argparse.Namespace) -> dict:
    import numpy as np

    if args.stream:
        return measure_stream(args)

    frames, source = _frames(args)
    if len(frames) < 2:
        raise SystemExit(f"g3t bench backend: need at least 2 frames, got {len(frames)}")
    backend = _backend(args, args.sequence, feature_cache=0)
    prediction = backend.predict(frames, 0)  # warm-up (ray grid cache, OpenCV allocations)
    times, cpu_times, stages = [], [], []
    for i in range(max(1, args.repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        prediction = backend.predict(frames, i + 1)
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
        stages.append(prediction.info["timing_s"])
    median = float(np.median(times))
    h, w = prediction.size_hw
    return {
        "median_s_per_chunk": round(median, 4),
        "min_s_per_chunk": round(float(np.min(times)), 4),
        "max_s_per_chunk": round(float(np.max(times)), 4),
        "median_cpu_s_per_chunk": round(float(np.median(cpu_times)), 4),
        "frames_per_chunk": len(frames),
        "frames_predicted": prediction.num_frames,
        "median_ms_per_frame": round(1000 * median / len(frames), 2),
        "stage_median_s": {k: round(float(np.median([s[k] for s in stages])), 4) for k in stages[0]},
        "image_size": f"{w}x{h}",
        "source": source,
        "repeats": len(times),
        "cpu_count": os.cpu_count(),
        "workers": backend.workers,
        "rolling_shutter_s": backend.rolling_shutter_s,
        "refinement": "dense alignment" if backend.dense else "bundle adjustment" if backend.bundle_adjust else "none",
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "target_s": TARGET_S,
        "meets_target": median <= TARGET_S,
    }
