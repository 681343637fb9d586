"""``g3t convert-bag SRC OUT``: decompress a bz2 ROS 1 bag once, on all cores (see g3t_ros.io.convert_bag)."""
from __future__ import annotations

import argparse
import pathlib
import sys

from g3t_ros.io.bag_layout import ROS1, ROS2, STORAGES
from g3t_ros.io.convert_bag import convert_bag
from g3t_ros.io.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", type=pathlib.Path, metavar="IN", help="ROS 1 .bag (bz2, lz4 or plain chunks)")
    parser.add_argument("out", type=pathlib.Path, metavar="OUT", help="output: FILE.bag (ros1) or a new folder (ros2)")
    parser.add_argument("--format", choices=(ROS1, ROS2), default=ROS1, help="output format (default ros1)")
    parser.add_argument("--compression", choices=("none", "lz4", "zstd"), default="none",
                        help="ros1: none (default) or lz4 chunks; ros2: none or zstd messages")
    parser.add_argument("--storage", choices=STORAGES, default="sqlite3", help="ROS 2 storage plugin (default sqlite3)")


def run(args: argparse.Namespace) -> int:
    try:
        stats = convert_bag(args.src, args.out, fmt=args.format, compression=args.compression, storage=args.storage)
    except (InputError, OSError, ValueError) as err:
        print(f"g3t convert-bag: error: {err}", file=sys.stderr)
        return 2
    print(stats.summary(args.out))
    return 0
