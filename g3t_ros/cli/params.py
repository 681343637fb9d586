"""``g3t params [--out FILE]``: both nodes' parameters with their defaults and descriptions, as
the ROS 2 parameter file ``config/g3t.yaml`` (which is this command's output)."""
from __future__ import annotations

import argparse
import pathlib

from g3t_ros.ros.params import render_yaml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=pathlib.Path, help="write the file here instead of printing it")


def run(args: argparse.Namespace) -> int:
    if args.out is None:
        print(render_yaml(), end="")
    else:
        args.out.write_text(render_yaml())
    return 0
