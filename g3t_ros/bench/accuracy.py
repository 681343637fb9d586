"""Benchmark: the error budget of mapped sequences (``g3t_ros.eval.budget``).

``g3t bench accuracy [SEQUENCE ...] [--json]`` maps each sequence as ``g3t map`` does with its
defaults (the source's camera preset, keyframes by time, 25/7 chunks, loops, Sim_y(3)) and prints,
stage by stage against the ground truth: tracking within chunks, chunk-frame gravity, alignment
between chunks, and the graph (optimised, chained sequential edges only, the paper's chunk poses).
Without a SEQUENCE it renders the demo's synthetic sequence (``g3t demo``: 330 frames, seed 0)
into a temporary folder.  ``--backend-params`` and ``--keyframe-every`` change the defaults for an
experiment.
"""
from __future__ import annotations

import argparse
import pathlib
import tempfile

DEMO_FRAMES = 330  # g3t demo's sequence


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequences", nargs="*",
                        help="TUM folders or bags with ground truth (default: the demo's synthetic sequence)")
    parser.add_argument("--backend-params", default="{}", metavar="JSON|FILE", help="as g3t map's")
    parser.add_argument("--keyframe-every", type=int, default=0, help="as g3t map's (default 0: by time)")


def budget_of(sequence: pathlib.Path, backend_params: dict, keyframe_every: int) -> dict:
    from g3t_ros.backends import make_backend
    from g3t_ros.eval.budget import error_budget
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.io.cameras import camera_of_source
    from g3t_ros.io.sources import open_sequence
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.offline import map_sequence

    camera = camera_of_source(sequence)
    pipeline = InferencePipeline(make_backend("rgbd", camera=camera, **backend_params),
                                 PipelineConfig(keyframe_every=keyframe_every))
    mapped = map_sequence(open_sequence(sequence), pipeline, Mapper())
    if mapped.ground_truth is None:
        raise SystemExit(f"g3t bench accuracy: {sequence} has no ground truth")
    budget = error_budget(mapped.chunks, mapped.mapper, mapped.ground_truth)
    budget.update(sequence=str(sequence), camera=None if camera is None else camera.name,
                  keyframes=pipeline.stats["keyframes"], chunks=pipeline.stats["chunks"],
                  loop_chunks=pipeline.stats["loop_chunks"], seconds=round(mapped.seconds, 1))
    return budget


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.backends.choice import parse_backend_params

    params = parse_backend_params(args.backend_params)
    if args.sequences:
        return {pathlib.Path(s).name: budget_of(pathlib.Path(s), params, args.keyframe_every) for s in args.sequences}
    from g3t_ros.synth import SynthConfig, render_sequence
    from g3t_ros.synth.tum_writer import write_tum_folder

    with tempfile.TemporaryDirectory(prefix="g3t_bench_accuracy_") as tmp:
        folder = write_tum_folder(render_sequence(SynthConfig(frames=DEMO_FRAMES)), pathlib.Path(tmp) / "g3t_synth")
        return {"demo_synthetic": budget_of(folder, params, args.keyframe_every)}
