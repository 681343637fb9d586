"""``g3t convert-tum FOLDER OUT``: a TUM RGB-D folder as a bag in the official TUM layout."""
from __future__ import annotations

import argparse
import logging
import pathlib
import sys

from g3t_ros.io.bag_layout import ROS1, ROS2, STORAGES
from g3t_ros.io.convert import convert_tum_folder
from g3t_ros.io.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", type=pathlib.Path, help="TUM RGB-D folder (rgb.txt, depth.txt, ...)")
    parser.add_argument("out", type=pathlib.Path, help="output: FILE.bag (ros1) or a new folder (ros2)")
    parser.add_argument("--format", choices=(ROS1, ROS2), default=ROS1, help="bag format (default ros1)")
    parser.add_argument("--compress", action="store_true",
                        help="bz2 chunks (ros1, as the official bags) / zstd messages (ros2)")
    parser.add_argument("--storage", choices=STORAGES, default="sqlite3",
                        help="ROS 2 storage plugin (default sqlite3)")
    parser.add_argument("--intrinsics", default=None,
                        help="camera_info preset freiburg1|2|3 (default: from the folder name)")
    parser.add_argument("--max-frames", type=int, default=None, help="convert only the first N colour images")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        out = convert_tum_folder(args.folder, args.out, args.format, args.compress, args.storage,
                                 intrinsics=args.intrinsics, max_frames=args.max_frames)
    except (InputError, OSError, ValueError) as err:
        print(f"g3t convert-tum: error: {err}", file=sys.stderr)
        return 2
    print(out)
    return 0
