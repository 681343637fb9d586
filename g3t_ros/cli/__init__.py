"""The ``g3t`` command: one entry point with a subcommand per job.

Each subcommand is a module ``g3t_ros.cli.<name>`` providing ``add_arguments(parser)`` and
``run(args) -> int``; the library modules hold no command-line code.  Every module is imported
to build the parser, so they keep heavy imports (torch, rclpy, gtsam) inside ``run``.
"""
from __future__ import annotations

import argparse
import importlib

from g3t_ros.allocator import tune_process

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("g3t_ros.cli.demo", "synthesise the built-in sequence, replay it through both nodes, print metrics"),
    "replay": ("g3t_ros.cli.replay", "replay a bag through the inference and mapper nodes over DDS"),
    "map": ("g3t_ros.cli.map", "run backend + mapper over a TUM folder, bag, image folder or video without ROS"),
    "eval": ("g3t_ros.cli.eval", "evaluate an estimated trajectory against ground truth"),
    "report": ("g3t_ros.cli.report", "write figures and a Markdown summary of a run directory"),
    "view": ("g3t_ros.cli.view", "the map in 3-D in a web browser: a run folder, or live from the mapper (--live)"),
    "convert-tum": ("g3t_ros.cli.convert_tum", "write a TUM RGB-D folder as a bag in the official TUM layout"),
    "convert-bag": ("g3t_ros.cli.convert_bag", "decompress a bz2 ROS 1 bag once, on all cores (plain/lz4 or ROS 2)"),
    "params": ("g3t_ros.cli.params", "print both nodes' parameters with defaults and descriptions (config/g3t.yaml)"),
    "dds-profile": ("g3t_ros.cli.dds_profile", "print the path of the Fast DDS profile g3t_ros processes use"),
    "play": ("g3t_ros.cli.play", "play a bag over DDS (a ros2 bag play stand-in): rate, start, duration, loop"),
    "synth": ("g3t_ros.cli.synth", "render a synthetic TUM-layout RGB-D sequence with exact ground truth"),
    "calibrate-imu": ("g3t_ros.cli.calibrate_imu", "estimate the accelerometer-to-camera rotation from ground truth"),
    "convert-vggt": ("g3t_ros.cli.convert_vggt",
                     "a G3T initialisation checkpoint (published layout) from VGGT weights"),
    "infer": ("g3t_ros.cli.infer", "run G3T / VGGT feed-forward on images; the raw outputs and decoded poses as .npz"),
    "gravity-procrustes": ("g3t_ros.cli.gravity_procrustes",
                           "camera-to-gravity rotation by Procrustes-RANSAC between G3T and VGGT pointmaps"),
    "bench": ("g3t_ros.cli.bench", "benchmarks (align, bag, backend, graph, map, model, replay)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="g3t", description="g3t_ros: gravity-aligned 3-D mapping tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(cmd)
        cmd.set_defaults(run_command=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    tune_process()
    args = build_parser().parse_args(argv)
    return int(args.run_command(args) or 0)

