"""``g3t calibrate-imu SEQUENCE``: the accelerometer-to-camera rotation, fit to ground truth."""
from __future__ import annotations

import argparse
import sys

from g3t_ros.backends.calibrate import CalibrationError, estimate_R_cam_imu


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", help="TUM RGB-D folder or bag with accelerometer and ground truth")
    parser.add_argument("--out", help="also write the YAML snippet to this file")
    parser.add_argument("--first-fraction", type=float, default=0.5,
                        help="fit on this leading fraction of the frames (default 0.5)")
    parser.add_argument("--axes", default="tum", help="accelerometer axis convention (default tum)")
    parser.add_argument("--world-up", type=float, nargs=3, default=(0.0, 0.0, 1.0), metavar=("X", "Y", "Z"),
                        help="up in the ground-truth world frame (default 0 0 1: TUM motion capture)")


def run(args: argparse.Namespace) -> int:
    from g3t_ros.io.errors import InputError
    from g3t_ros.io.sources import open_sequence

    try:
        calib = estimate_R_cam_imu(open_sequence(args.sequence), first_fraction=args.first_fraction,
                                   axes=args.axes, world_up=args.world_up)
    except (InputError, CalibrationError) as err:
        print(f"g3t calibrate-imu: {err}", file=sys.stderr)
        return 1
    text = calib.yaml(args.sequence)
    print(text, end="")
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    return 0
