"""``g3t synth OUT``: render the synthetic sequence as a TUM folder at OUT plus a bag in the TUM layout."""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

from g3t_ros.io.errors import InputError
from g3t_ros.synth.config import SynthConfig
from g3t_ros.synth.dataset import DEFAULT_NAME, write_dataset
from g3t_ros.synth.sequence import benchmark_render

D = SynthConfig()  # defaults of every option


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", nargs="?", type=pathlib.Path, help="output folder (TUM layout); the bag goes inside")
    parser.add_argument("--frames", type=int, default=D.frames,
                        help="number of frames (default %(default)s: one 10 s loop at 30 Hz)")
    parser.add_argument("--seed", type=int, default=D.seed,
                        help="random seed of scene, path and noise (default %(default)s)")
    parser.add_argument("--fps", type=float, default=D.fps, help="frame rate, Hz (default %(default)s, like TUM)")
    parser.add_argument("--format", choices=("ros1", "ros2"), default="ros1",
                        help="bag format: OUT/<name>.bag (ros1) or OUT/<name>_ros2/ (ros2)")
    parser.add_argument("--name", default=DEFAULT_NAME, help=f"bag name (default {DEFAULT_NAME})")
    parser.add_argument("--no-bag", action="store_true", help="write only the TUM folder")
    parser.add_argument("--boxes", type=int, default=D.boxes,
                        help="furniture boxes in the room (default %(default)s)")
    parser.add_argument("--loop-seconds", type=float, default=D.loop_seconds,
                        help="period of the camera loop: back at the start pose after this (default %(default)s)")
    parser.add_argument("--accel-noise", type=float, default=D.accel_noise,
                        help="accelerometer noise std, m/s^2 (default %(default)s)")
    parser.add_argument("--accel-bias", type=float, nargs=3, default=D.accel_bias, metavar=("BX", "BY", "BZ"),
                        help="accelerometer bias in the sensor axes, m/s^2")
    parser.add_argument("--imu-misalignment-deg", type=float, default=D.imu_misalignment_deg,
                        help="rotation of the accelerometer against the camera, degrees (default %(default)s)")
    parser.add_argument("--image-noise", type=float, default=D.image_noise,
                        help="colour noise std, 8-bit levels (default %(default)s)")
    parser.add_argument("--benchmark", action="store_true",
                        help="only measure render speed (frames/s at 640x480, no PNG writing) and print it")


def _config(args: argparse.Namespace) -> SynthConfig:
    return SynthConfig(frames=args.frames, seed=args.seed, fps=args.fps, boxes=args.boxes,
                       loop_seconds=args.loop_seconds, accel_noise=args.accel_noise,
                       accel_bias=tuple(args.accel_bias), imu_misalignment_deg=args.imu_misalignment_deg,
                       image_noise=args.image_noise)


def run(args: argparse.Namespace) -> int:
    try:
        config = _config(args)
    except ValueError as err:
        print(f"g3t synth: {err}", file=sys.stderr)
        return 2
    if args.benchmark:
        figures = benchmark_render(config, frames=min(args.frames, 90))
        print(f"render {figures['width']}x{figures['height']}, {figures['boxes']} boxes: "
              f"{figures['fps']:.1f} frames/s ({figures['ms_per_frame']:.1f} ms/frame over {figures['frames']} "
              f"frames)")
        return 0
    if args.out is None:
        print("g3t synth: OUT is required (unless --benchmark)", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        dataset = write_dataset(args.out, config, bag_name=None if args.no_bag else args.name, fmt=args.format)
    except (InputError, OSError, ValueError) as err:
        print(f"g3t synth: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {dataset.frames} frames to {dataset.folder} in {time.perf_counter() - started:.1f} s")
    if dataset.bag is not None:
        print(f"wrote {args.format} bag {dataset.bag}")
    return 0
