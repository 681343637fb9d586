"""``g3t bench NAME [--json]``: run the benchmark ``g3t_ros.bench.<name>`` and print its figures."""
from __future__ import annotations

import argparse
import importlib
import json

# name -> one-line help; module g3t_ros.bench.<name> provides add_arguments(parser), measure(args) -> dict
# and may provide report(figures) -> str, its table (else the figures are printed key by key)
BENCHMARKS = {
    "accuracy": "APE_t and delta_y over start offsets and keyframe intervals, with the error budget of each run",
    "align": "Sim(3) and Sim_y(3) IRLS alignment of 7 overlapping 392x518 pointmaps",
    "bag": "bz2 bag: g3t convert-bag and the chunk read-ahead against the floor (one core's bz2 rate x cores)",
    "backend": "rgbd backend time per 25-frame chunk at 640x480",
    "delivery": "how much of a 30 Hz RGB-D stream reaches another process, with and without g3t_ros's DDS profile",
    "graph": "iSAM2 update per chunk on a 1,000-chunk graph; batch solve of 300 chunks",
    "grid": "occupancy grid refresh of a 1-million-point map: unchanged, after a loop closure, all chunks cast",
    "map": "re-placing and packing a 1-million-point map",
    "model": "G3T / VGGT network time and peak memory",
    "places": "place retrieval and verification per keyframe against a 10-robot, 1,000-keyframe database",
    "realism": "the Kinect-like synthetic sensor against freiburg1_rpy: error budget per 100 deg of motion",
    "replay": "end-to-end replay real-time factor and chunk transport over DDS",
    "soak": "2,000-keyframe soak of pipeline + mapper: resident memory, map size, queues",
    "synth": "synthetic scene rendering speed at 640x480",
    "view": "g3t view --live: server-side cost and bytes of a map update, 100 k and 1 M points",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="NAME", required=True)
    for name, help_text in BENCHMARKS.items():
        module = importlib.import_module(f"g3t_ros.bench.{name}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
        module.add_arguments(p)
        p.set_defaults(measure_benchmark=module.measure, report_benchmark=getattr(module, "report", None))


def run(args: argparse.Namespace) -> int:
    figures = args.measure_benchmark(args)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
    elif args.report_benchmark is not None:
        print(args.report_benchmark(figures))
    else:
        _print_table(figures)
    return 0


def _print_table(figures: dict, prefix: str = "") -> None:
    for key, value in figures.items():
        if isinstance(value, dict):
            _print_table(value, prefix=f"{prefix}{key}.")
        else:
            print(f"{prefix}{key:<32} {value}")
