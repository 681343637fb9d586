"""Benchmark: the accuracy of mapped sequences as distributions over runs, with the error budget
(``g3t_ros.eval.budget``) of each run.

``g3t bench accuracy [SEQUENCE ...] [--starts 0-5] [--keyframe-intervals 0.1 0.15 0.3] [--json]``
maps each sequence once per start offset (that many frames skipped at its start) and keyframe
interval, each run as ``g3t map`` runs with its defaults (``g3t_ros.offline.set_up_mapping``: the
source's camera, 25/7 chunks, loops, Sim_y(3)), and prints per keyframe interval and over all
runs the mean, worst and spread (std, min-max) of APE_t after SE(3) and after Sim(3) alignment
and of delta_y (``g3t_ros.eval.metrics``, as ``g3t eval``), and the budget stages of the worst
run (tracking within chunks, chunk-frame gravity, alignment tilt).  One run depends on where a
sequence starts: freiburg1_rpy's keyframe sets of odd and even starts map to 0.016-0.032 m.

Without a SEQUENCE it maps the demo's synthetic sequence (``g3t demo``: 330 frames, seed 0, the
exact sensor); ``--synth-kinect --seeds 0 1 2 3`` maps Kinect-like synthetic sequences
(``g3t_ros.synth.sensor_config("kinect")`` in freiburg1_rpy's conditions, ``RPY_LIKE``: its motion,
scene depths and 10 Hz; rendered into a temporary folder) and adds their
distribution over all seeds.  Runs are independent and spread over ``--workers`` processes.
"""
from __future__ import annotations

import argparse
import multiprocessing
import pathlib
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

DEMO_FRAMES = 330  # g3t demo's sequence
STARTS = list(range(6))
KEYFRAME_INTERVALS_S = [0.1, 0.15, 0.3]
SEEDS = [0, 1, 2, 3]  # --synth-kinect
SYNTH_FRAMES = 240  # 24 s at 10 Hz, as the freiburg1_rpy folder
METRICS = ("APE_t_se3", "APE_t_sim3", "delta_y_se3", "delta_y_sim3")


def start_offsets(text: str) -> list[int]:
    """'3' -> [3], '0-5' -> [0, 1, 2, 3, 4, 5] (argparse type of ``--starts``)."""
    first, sep, last = text.partition("-")
    try:
        lo, hi = int(first), int(last) if sep else int(first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a start is N or A-B (frames skipped), got {text!r}") from None
    if lo < 0 or hi < lo:
        raise argparse.ArgumentTypeError(f"starts must be >= 0 and ranges increasing, got {text!r}")
    return list(range(lo, hi + 1))


def positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"a keyframe interval is seconds > 0, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequences", nargs="*",
                        help="TUM folders or bags with ground truth (default: the demo's synthetic sequence, "
                             "unless --synth-kinect)")
    parser.add_argument("--starts", type=start_offsets, nargs="+", default=None, metavar="N|A-B",
                        help="frames skipped at the start, one run each (default 0-5)")
    parser.add_argument("--keyframe-intervals", type=positive_seconds, nargs="+", default=None, metavar="S",
                        help="keyframe intervals in seconds, one run each (default 0.1 0.15 0.3)")
    parser.add_argument("--keyframe-every", type=int, default=0,
                        help="as g3t map's: every N-th frame a keyframe instead of the intervals (default 0: by time)")
    parser.add_argument("--backend-params", default="{}", metavar="JSON|FILE", help="as g3t map's")
    parser.add_argument("--synth-kinect", action="store_true",
                        help="also map Kinect-like synthetic sequences (g3t synth --sensor kinect, fast path), one "
                             "per --seeds")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds of --synth-kinect (default 0 1 2 3)")
    parser.add_argument("--synth-frames", type=int, default=None,
                        help=f"frames of each --synth-kinect sequence (default {SYNTH_FRAMES}: 24 s at 10 Hz)")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel processes (default %(default)s)")


@dataclass(frozen=True)
class RunSpec:
    """One ``g3t map`` run: the sequence with its first ``start`` frames skipped."""

    sequence: str
    start: int = 0
    keyframe_interval_s: float = 0.15
    keyframe_every: int = 0
    backend_params: str = "{}"


def run_one(spec: RunSpec) -> dict:
    """Map ``spec`` as ``g3t map`` does and score it: APE_t, APE_R and delta_y after SE(3) and Sim(3)
    alignment, the error budget, counters and wall time.  Raises ValueError without ground truth."""
    import itertools

    from g3t_ros.backends.choice import BackendChoice
    from g3t_ros.eval.budget import error_budget
    from g3t_ros.eval.metrics import evaluate_trajectories
    from g3t_ros.inference.pipeline import PipelineConfig
    from g3t_ros.offline import map_sequence, set_up_mapping

    setup = set_up_mapping(spec.sequence, BackendChoice(backend_params=spec.backend_params),
                           PipelineConfig(keyframe_every=spec.keyframe_every,
                                          keyframe_interval_s=spec.keyframe_interval_s))
    mapped = map_sequence(itertools.islice(setup.frames, spec.start, None), setup.pipeline, setup.mapper)
    if mapped.ground_truth is None:
        raise ValueError(f"{spec.sequence} has no ground truth")
    record = asdict(spec)
    for align in ("se3", "sim3"):
        m = evaluate_trajectories(setup.mapper.trajectory(), mapped.ground_truth, align=align)
        record.update({f"APE_t_{align}": m["APE_t"], f"APE_R_{align}": m["APE_R"], f"delta_y_{align}": m["delta_y"],
                       "pairs": m["pairs"]})
    stats = setup.pipeline.stats
    record.update(camera=None if setup.camera is None else setup.camera.name,
                  first_stamp_ns=int(setup.mapper.trajectory().stamps_ns[0]), keyframes=stats["keyframes"],
                  chunks=stats["chunks"], loop_chunks=stats["loop_chunks"], seconds=round(mapped.seconds, 1),
                  budget=error_budget(mapped.chunks, setup.mapper, mapped.ground_truth))
    return record


def run_all(specs: list[RunSpec], workers: int) -> list[dict]:
    """``run_one`` of every spec, in order, on ``workers`` processes (1: in this one)."""
    return parallel_map(run_one, workers, specs)


def parallel_map(function, workers: int, *arguments: list) -> list:
    """[function(*a) for a in zip(*arguments)] on ``workers`` processes (1: in this one), in order."""
    jobs = list(zip(*arguments))
    if workers <= 1 or len(jobs) <= 1:
        return [function(*job) for job in jobs]
    # spawn: the backend's thread pools (OpenCV, GTSAM) do not survive a fork
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(function, *arguments))


def worst_run_stages(run: dict) -> dict:
    """The budget stages of a run that the distribution reports (metres, degrees)."""
    b = run["budget"]
    seq = b["alignment"]["sequential"]
    return {"start": run["start"], "keyframe_interval_s": run["keyframe_interval_s"],
            "APE_t_se3": run["APE_t_se3"],
            "tracking_translation_rmse_m": b["tracking"]["translation_m"].get("rmse"),
            "tracking_chunk_translation_rmse_median_m": b["tracking"]["chunk_translation_rmse_median_m"],
            "tracking_rotation_rmse_deg": b["tracking"]["rotation_deg"].get("rmse"),
            "chunk_frame_gravity_rmse_deg": b["gravity"]["chunk_frame_deg"].get("rmse"),
            "alignment_tilt_rmse_deg": seq["tilt_deg"].get("rmse"),
            "alignment_translation_rmse_m": seq["translation_m"].get("rmse")}


def distribution(runs: list[dict]) -> dict:
    """Mean, std, min, max and the worst (largest) value of each metric over ``runs``, and the
    budget stages of the run with the largest SE(3) APE_t."""
    out: dict = {"runs": len(runs)}
    for key in METRICS:
        v = np.array([r[key] for r in runs], dtype=np.float64)
        out[key] = {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "max": float(v.max())}
    out["worst_run"] = worst_run_stages(max(runs, key=lambda r: r["APE_t_se3"]))
    return out


def summarise(runs: list[dict]) -> dict:
    """The runs of one sequence (or of several seeds), by keyframe interval and over all."""
    intervals = sorted({r["keyframe_interval_s"] for r in runs})
    return {"by_keyframe_interval": {f"{s:g}": distribution([r for r in runs if r["keyframe_interval_s"] == s])
                                     for s in intervals},
            "overall": distribution(runs), "starts": sorted({r["start"] for r in runs}), "runs": runs}


def synthetic_config(seed: int | None = None, frames: int = DEMO_FRAMES):
    """The demo's synthetic sequence (seed None: 330 frames, seed 0, the exact sensor) or a
    Kinect-like one in freiburg1_rpy's conditions (``synth.RPY_LIKE``) of ``seed``."""
    from g3t_ros.synth import RPY_LIKE, SynthConfig, sensor_config

    return SynthConfig(frames=DEMO_FRAMES) if seed is None else sensor_config("kinect", seed=seed, frames=frames,
                                                                              **RPY_LIKE)


def write_synthetic(out: pathlib.Path, config) -> str:
    """Render the sequence of ``config`` (a SynthConfig) into the TUM folder ``out``; its path."""
    from g3t_ros.synth import render_sequence, write_tum_folder

    return str(write_tum_folder(render_sequence(config), out))


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.backends.choice import parse_backend_params

    parse_backend_params(args.backend_params)  # a bad value fails here, not in every worker
    problems = [text for bad, text in (
        (args.workers < 1, "--workers must be >= 1"),
        (args.keyframe_every < 0, "--keyframe-every must be >= 0"),
        (bool(args.keyframe_every and args.keyframe_intervals), "--keyframe-every and --keyframe-intervals exclude "
                                                                "each other"),
        ((args.seeds is not None or args.synth_frames is not None) and not args.synth_kinect,
         "--seeds and --synth-frames go with --synth-kinect"),
        (args.synth_frames is not None and args.synth_frames < 2, "--synth-frames must be >= 2"),
        (args.seeds is not None and min(args.seeds) < 0, "--seeds must be >= 0")) if bad]
    if problems:
        raise SystemExit("g3t bench accuracy: " + "; ".join(problems))
    starts = sorted({s for group in (args.starts or [STARTS]) for s in group})
    intervals = [0.15] if args.keyframe_every else sorted(set(args.keyframe_intervals or KEYFRAME_INTERVALS_S))
    seeds = (args.seeds or SEEDS) if args.synth_kinect else []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="g3t_bench_accuracy_") as tmp:
        sequences = {pathlib.Path(s).name: s for s in args.sequences}
        synthetic = {f"kinect_synthetic_seed{seed}": synthetic_config(seed, args.synth_frames or SYNTH_FRAMES)
                     for seed in seeds}
        if not sequences and not synthetic:
            synthetic["demo_synthetic"] = synthetic_config()
        paths = parallel_map(write_synthetic, args.workers, [pathlib.Path(tmp) / name for name in synthetic],
                             list(synthetic.values()))
        sequences.update(zip(synthetic, paths))
        specs = [RunSpec(path, start, interval, args.keyframe_every, args.backend_params)
                 for path in sequences.values() for interval in intervals for start in starts]
        runs = run_all(specs, args.workers)
    figures: dict = {name: summarise([r for r in runs if r["sequence"] == path]) for name, path in sequences.items()}
    if len(seeds) > 1:
        kinect_paths = {sequences[name] for name in synthetic}
        figures["kinect_synthetic"] = {**summarise([r for r in runs if r["sequence"] in kinect_paths]), "seeds": seeds}
    figures["workers"] = args.workers
    figures["wall_s"] = round(time.perf_counter() - started, 1)
    return figures


def _cell(d: dict) -> str:
    return f"{d['mean'] * 1e3:5.1f} +- {d['std'] * 1e3:4.1f} [{d['min'] * 1e3:4.1f} - {d['max'] * 1e3:4.1f}]"


def report(figures: dict) -> str:
    """The distributions as text tables (millimetres: mean +- std [best - worst])."""
    lines = []
    for name, seq in figures.items():
        if not isinstance(seq, dict):
            continue
        lines.append(f"{name}: starts {seq['starts']} x keyframe intervals "
                     f"{list(seq['by_keyframe_interval'])} s, {seq['overall']['runs']} runs")
        lines.append(f"  {'interval':<9} {'runs':>4}  " + "  ".join(f"{k:<30}" for k in METRICS)
                     + "  (mm: mean +- std [best - worst])")
        rows = [*seq["by_keyframe_interval"].items(), ("all", seq["overall"])]
        for label, d in rows:
            lines.append(f"  {label:<9} {d['runs']:>4}  " + "  ".join(f"{_cell(d[k]):<30}" for k in METRICS))
        for label, d in rows if len(rows) > 2 else rows[-1:]:
            w = d["worst_run"]
            lines.append(f"  worst run of {label} (start {w['start']}, {w['keyframe_interval_s']:g} s, APE_t "
                         f"{w['APE_t_se3'] * 1e3:.1f} mm): tracking {_mm(w['tracking_translation_rmse_m'])} mm / "
                         f"{_deg(w['tracking_rotation_rmse_deg'])} deg RMSE, chunk-frame gravity "
                         f"{_deg(w['chunk_frame_gravity_rmse_deg'])} deg, alignment tilt "
                         f"{_deg(w['alignment_tilt_rmse_deg'])} deg")
    lines.append(f"{figures['workers']} workers, {figures['wall_s']} s")
    return "\n".join(lines)


def _mm(value) -> str:
    return "-" if value is None else f"{value * 1e3:.1f}"


def _deg(value) -> str:
    return "-" if value is None else f"{value:.2f}"
