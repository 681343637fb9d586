"""Benchmark: does the Kinect-like synthetic sensor fail as the real Kinect does?

``g3t bench realism REAL_SEQUENCE [--starts 0-5] [--seeds 0 1 2 3] [--synth-frames 240] [--json]``
maps the real sequence (TUM freiburg1_rpy's folder of every 3rd frame) at each start offset, and
Kinect-like synthetic sequences in its conditions (``g3t_ros.synth.RPY_LIKE``: its motion, scene
depths and 10 Hz; one per seed), each as ``g3t map`` with its defaults, and compares their error
budgets per 100 degrees of motion (``g3t_ros.eval.budget.per_100_deg``): tracking translation
(mm) and rotation (deg) within chunks, chunk-frame gravity (deg) and the tilt of sequential
alignments (deg).  A stage matches when the synthetic mean is within a factor of 2 of the real one.
"""
from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import numpy as np

from g3t_ros.bench.accuracy import (
    SEEDS,
    SYNTH_FRAMES,
    RunSpec,
    parallel_map,
    run_all,
    start_offsets,
    synthetic_config,
    write_synthetic,
)

FACTOR = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", help="the real sequence, e.g. ../shared/data/tum/rgbd_dataset_freiburg1_rpy_every3")
    parser.add_argument("--starts", type=start_offsets, nargs="+", default=None, metavar="N|A-B",
                        help="start offsets of the real sequence, one run each (default 0-5)")
    parser.add_argument("--seeds", type=int, nargs="+", default=SEEDS, help="synthetic sequences, one run each")
    parser.add_argument("--synth-frames", type=int, default=SYNTH_FRAMES, help="frames of each (default %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel processes (default %(default)s)")


def side(runs: list[dict]) -> dict:
    """Mean over runs of the per-100-degree stages, of the stages themselves and of the motion; and
    each run's per-100-degree stages."""
    from g3t_ros.eval.budget import per_100_deg

    def mean(values) -> float | None:
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else None

    per_run = [per_100_deg(r["budget"]) for r in runs]
    stages = [r["budget"] for r in runs]
    return {"runs": len(runs), "per_run": [{"sequence": r.get("sequence"), "start": r.get("start"),
                                             "APE_t_se3": r["APE_t_se3"], **p} for r, p in zip(runs, per_run)],
            "per_100_deg": {k: mean(p[k] for p in per_run) for k in per_run[0]},
            "chunk_rotation_deg": mean(b["motion"]["chunk_rotation_deg"].get("mean") for b in stages),
            "chunk_distance_m": mean(b["motion"]["chunk_distance_m"].get("mean") for b in stages),
            "tracking_translation_rmse_m": mean(b["tracking"]["translation_m"].get("rmse") for b in stages),
            "tracking_rotation_rmse_deg": mean(b["tracking"]["rotation_deg"].get("rmse") for b in stages),
            "chunk_frame_gravity_rmse_deg": mean(b["gravity"]["chunk_frame_deg"].get("rmse") for b in stages),
            "alignment_tilt_rmse_deg": mean(b["alignment"]["sequential"]["tilt_deg"].get("rmse") for b in stages),
            "APE_t_se3": mean(r["APE_t_se3"] for r in runs), "delta_y_se3": mean(r["delta_y_se3"] for r in runs)}


def measure(args: argparse.Namespace) -> dict:
    if args.workers < 1 or args.synth_frames < 2 or min(args.seeds) < 0:
        raise SystemExit("g3t bench realism: --workers must be >= 1, --synth-frames >= 2 and --seeds >= 0")
    starts = sorted({s for group in (args.starts or [list(range(6))]) for s in group})
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="g3t_bench_realism_") as tmp:
        synthetic = parallel_map(write_synthetic, args.workers,
                                 [pathlib.Path(tmp) / f"kinect_synthetic_seed{seed}" for seed in args.seeds],
                                 [synthetic_config(seed, args.synth_frames) for seed in args.seeds])
        specs = [RunSpec(args.sequence, start) for start in starts] + [RunSpec(path) for path in synthetic]
        runs = run_all(specs, args.workers)
    real, synth = side(runs[:len(starts)]), side(runs[len(starts):])
    return {"real": {**real, "sequence": args.sequence, "starts": starts},
            "synthetic": {**synth, "seeds": list(args.seeds), "frames": args.synth_frames},
            "comparison": compare(real, synth), "factor": FACTOR, "workers": args.workers,
            "wall_s": round(time.perf_counter() - started, 1)}


def compare(real: dict, synth: dict) -> dict:
    """Per stage: both per-100-degree values, synthetic / real, and whether that is within FACTOR."""
    out = {}
    for stage, value in real["per_100_deg"].items():
        other = synth["per_100_deg"][stage]
        ratio = None if not value or other is None else other / value
        out[stage] = {"real": value, "synthetic": other, "ratio": ratio,
                      "matches": ratio is not None and 1 / FACTOR <= ratio <= FACTOR}
    return out


def report(figures: dict) -> str:
    real, synth = figures["real"], figures["synthetic"]
    lines = [f"real {pathlib.Path(real['sequence']).name} (starts {real['starts']}) against Kinect-like synthetic "
             f"(seeds {synth['seeds']}, {synth['frames']} frames), per 100 deg of motion within a chunk "
             f"(real {real['chunk_rotation_deg']:.0f} deg / {real['chunk_distance_m']:.2f} m per chunk, synthetic "
             f"{synth['chunk_rotation_deg']:.0f} deg / {synth['chunk_distance_m']:.2f} m)",
             f"  {'stage':<26} {'real':>8} {'synthetic':>10} {'ratio':>7}  within {figures['factor']:g}x"]
    for stage, c in figures["comparison"].items():
        lines.append(f"  {stage:<26} {_num(c['real']):>8} {_num(c['synthetic']):>10} {_num(c['ratio']):>7}  "
                     f"{'yes' if c['matches'] else 'no'}")
    lines.append(f"  APE_t SE(3) mean: real {real['APE_t_se3'] * 1e3:.1f} mm, synthetic "
                 f"{synth['APE_t_se3'] * 1e3:.1f} mm; delta_y {real['delta_y_se3'] * 1e3:.1f} / "
                 f"{synth['delta_y_se3'] * 1e3:.1f} mm")
    lines.append(f"{figures['workers']} workers, {figures['wall_s']} s")
    return "\n".join(lines)


def _num(value) -> str:
    return "-" if value is None else f"{value:.2f}"
