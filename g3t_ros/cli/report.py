"""``g3t report RUN_DIR``: figures and a Markdown summary of a run directory (see g3t_ros.eval.report)."""
from __future__ import annotations

import argparse
import pathlib
import sys

from g3t_ros.eval.align import ALIGN_MODES
from g3t_ros.eval.report import write_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", help="run directory (trajectory.txt, optional groundtruth.txt, map.ply, "
                                        "chunks.json, metrics.json)")
    parser.add_argument("--out", default=None, help="where to write report.md and the PNGs (default: RUN_DIR)")
    parser.add_argument("--align", choices=ALIGN_MODES, default="sim3", help="trajectory alignment (default: sim3)")
    parser.add_argument("--vertical-axis", choices=("x", "y", "z"), default="z",
                        help="the ground-truth world's up axis (default: z, as TUM)")
    parser.add_argument("--max-diff", type=float, default=0.02, metavar="SECONDS",
                        help="largest stamp difference of an associated pair (default: 0.02)")
    parser.add_argument("--max-map-points", type=int, default=2_000_000,
                        help="random subset of the map drawn in the top-down render (default: 2e6)")
    parser.add_argument("--voxel", type=float, default=0.02,
                        help="voxel size for ACC/COMP/NC when gt_cloud.ply exists, metres (default: 0.02)")


def run(args: argparse.Namespace) -> int:
    from g3t_ros.io.errors import InputError

    try:
        result = write_report(args.run_dir, args.out, args.align, args.vertical_axis,
                              int(round(args.max_diff * 1e9)), args.max_map_points, args.voxel)
    except (OSError, InputError, ValueError) as err:  # ValueError: ReportError, EvalError, bad JSON
        print(f"g3t report: error: {err}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out or args.run_dir)
    print(f"wrote {out / 'report.md'} and {', '.join(result['figures'])}")
    return 0
