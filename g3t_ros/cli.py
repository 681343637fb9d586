"""The ``g3t`` command: one entry point with a subcommand per job.

Each subcommand lives in its own module, which provides ``add_arguments(parser)`` and
``run(args) -> int``.  Modules are imported only to build their parser, and must keep heavy
imports (torch, rclpy, gtsam) inside ``run``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("g3t_ros.ros.demo", "synthesise the built-in sequence, replay it through both nodes, print metrics"),
    "replay": ("g3t_ros.ros.replay", "replay a bag through the inference and mapper nodes over DDS"),
    "map": ("g3t_ros.mapping.offline", "run backend + mapper over a TUM folder, bag, image folder or video without ROS"),
    "eval": ("g3t_ros.eval.cli", "evaluate an estimated trajectory against ground truth"),
    "report": ("g3t_ros.eval.report", "write figures and a Markdown summary of a run directory"),
    "convert-tum": ("g3t_ros.io.convert", "write a TUM RGB-D folder as a bag in the official TUM layout"),
    "convert-bag": ("g3t_ros.io.convert_bag", "decompress a bz2 ROS 1 bag once (plain/lz4 ROS 1, or ROS 2), on all cores"),
    "dds-profile": ("g3t_ros.ros.dds_profile", "print the path of the Fast DDS profile g3t_ros processes use (for a camera driver)"),
    "play": ("g3t_ros.ros.player", "play a bag over DDS (a ros2 bag play stand-in): rate, start, duration, loop, topics"),
    "synth": ("g3t_ros.synth.cli", "render a synthetic TUM-layout RGB-D sequence with exact ground truth"),
    "calibrate-imu": ("g3t_ros.backends.calibrate", "estimate the accelerometer-to-camera rotation from ground truth"),
    "convert-vggt": ("g3t_ros.model.convert", "build a G3T initialisation checkpoint (published layout) from VGGT weights"),
    "infer": ("g3t_ros.model.infer", "run G3T / VGGT feed-forward on images; the raw outputs and decoded poses as .npz"),
    "gravity-procrustes": ("g3t_ros.model.gravity_ransac", "camera-to-gravity rotation by Procrustes-RANSAC between G3T and VGGT pointmaps"),
    "bench": ("g3t_ros.bench.cli", "benchmarks (align, bag, backend, graph, map, model, replay)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="g3t", description="g3t_ros: gravity-aligned 3-D mapping tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from g3t_ros.allocator import keep_freed_memory

    keep_freed_memory()
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
