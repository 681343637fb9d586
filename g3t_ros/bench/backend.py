"""Benchmark: rgbd backend time per 25-frame chunk at 640x480.

Frames come from ``--sequence`` (a TUM folder or bag: its first ``--frames`` frames) or, by
default, from the built-in synthetic scene (``g3t_ros.synth``) at 640x480 and 10 Hz.  The
chunk is predicted ``--repeats`` times after one warm-up, with the backend's feature cache off
(every prediction extracts all its frames, as a chunk of new frames would); the figures are
wall-clock seconds, plus the process CPU time (which other load on a shared machine does not
inflate as much) and the load average at the end.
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
    parser.add_argument("--features", type=int, default=800, help="ORB features per frame (default 800, the backend default)")
    parser.add_argument("--workers", type=int, default=2, help="threads for the per-frame work (default 2, the backend default)")


def _frames(args: argparse.Namespace) -> tuple[list, str]:
    if args.sequence:
        from g3t_ros.io.sources import open_sequence

        return list(itertools.islice(open_sequence(args.sequence), args.frames)), str(args.sequence)
    from g3t_ros.synth import SynthConfig, render_sequence

    return list(render_sequence(SynthConfig(frames=args.frames, fps=10.0))), "synthetic 640x480 @ 10 Hz"


def measure(args: argparse.Namespace) -> dict:
    import numpy as np

    from g3t_ros.backends.rgbd import RgbdBackend

    frames, source = _frames(args)
    if len(frames) < 2:
        raise SystemExit(f"g3t bench backend: need at least 2 frames, got {len(frames)}")
    backend = RgbdBackend(intrinsics="freiburg1", n_features=args.features, workers=args.workers, feature_cache=0)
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
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "target_s": TARGET_S,
        "meets_target": median <= TARGET_S,
    }
