"""``g3t synth OUT``: render the synthetic sequence as a TUM folder at OUT plus a bag in the TUM layout."""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

from g3t_ros.io.errors import InputError
from g3t_ros.synth.config import FAST_PATH, KINECT_FIELDS, SynthConfig, sensor_config
from g3t_ros.synth.dataset import DEFAULT_NAME, write_dataset
from g3t_ros.synth.scene import ROOMS
from g3t_ros.synth.sensor import SENSORS
from g3t_ros.synth.sequence import benchmark_render

D = SynthConfig()  # defaults of every option
# flags whose default depends on --sensor or --fast (None: not given)
LAYERED = (*KINECT_FIELDS, *FAST_PATH)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", nargs="?", type=pathlib.Path, help="output folder (TUM layout); the bag goes inside")
    parser.add_argument("--frames", type=int, default=D.frames,
                        help="number of frames (default %(default)s: one 10 s loop at 30 Hz)")
    parser.add_argument("--seed", type=int, default=D.seed,
                        help="random seed of scene, path and noise (default %(default)s)")
    parser.add_argument("--path-seed", type=int, default=None,
                        help="random seed of the camera path alone (default: --seed): another robot's path "
                             "through the same room")
    parser.add_argument("--start", type=float, nargs="+", default=None, metavar="M",
                        help="X Y [YAW_DEG]: start the path with the camera at x, y metres (room centre 0, 0) and "
                             "optionally its optical axis at yaw degrees from world +x towards +y; the path must "
                             "stay 0.3 m inside the room's furniture-free area")
    parser.add_argument("--room", choices=tuple(ROOMS), default=D.room,
                        help="room size: standard (about 6 x 5 m, free area 2.9 x 2.4 m) or large (about 9 x 8 m, "
                             "free area 5.4 x 4.6 m, for paths started apart)")
    parser.add_argument("--sensor", choices=tuple(SENSORS), default="exact",
                        help="exact (exact depth, global shutter, no blur; the default) or kinect (a Kinect v1 as on "
                             "TUM freiburg1: depth noise, disparity steps and holes, 30 ms rolling shutter, motion "
                             "blur, auto-exposure, clock offsets, its accelerometer; camera.yaml says "
                             "rolling_shutter_s 0.03)")
    parser.add_argument("--fps", type=float, default=D.fps, help="frame rate, Hz (default %(default)s, like TUM)")
    parser.add_argument("--format", choices=("ros1", "ros2"), default="ros1",
                        help="bag format: OUT/<name>.bag (ros1) or OUT/<name>_ros2/ (ros2)")
    parser.add_argument("--name", default=DEFAULT_NAME, help=f"bag name (default {DEFAULT_NAME})")
    parser.add_argument("--no-bag", action="store_true", help="write only the TUM folder")
    parser.add_argument("--boxes", type=int, default=D.boxes,
                        help="furniture boxes in the room (default %(default)s)")
    parser.add_argument("--fast", action="store_true",
                        help=f"a path as fast as TUM freiburg1_rpy's: a {FAST_PATH['loop_seconds']:g} s loop, at most "
                             f"{FAST_PATH['max_angular_rate_deg']:g} deg/s and {FAST_PATH['max_speed']:g} m/s")
    parser.add_argument("--loop-seconds", type=float, default=None,
                        help=f"period of the camera loop: back at the start pose after this (default {D.loop_seconds}, "
                             f"--fast {FAST_PATH['loop_seconds']})")
    parser.add_argument("--max-speed", type=float, default=None,
                        help=f"the path is scaled down to stay below this speed, m/s (default {D.max_speed}, --fast "
                             f"{FAST_PATH['max_speed']:g})")
    parser.add_argument("--max-angular-rate-deg", type=float, default=None,
                        help=f"and below this angular rate, deg/s (default {D.max_angular_rate_deg:g}, --fast "
                             f"{FAST_PATH['max_angular_rate_deg']:g})")
    parser.add_argument("--accel-noise", type=float, default=None,
                        help=f"accelerometer noise std, m/s^2 (default {D.accel_noise}, kinect "
                             f"{KINECT_FIELDS['accel_noise']})")
    parser.add_argument("--accel-bias", type=float, nargs=3, default=None, metavar=("BX", "BY", "BZ"),
                        help="accelerometer bias in the sensor axes, m/s^2 (default 0, kinect "
                             f"{' '.join(map(str, KINECT_FIELDS['accel_bias']))})")
    parser.add_argument("--accel-quantum", type=float, default=None,
                        help="accelerometer readings in steps of this, m/s^2 (default 0: none, kinect g / 819)")
    parser.add_argument("--imu-misalignment-deg", type=float, default=None,
                        help=f"rotation of the accelerometer against the camera, degrees (default "
                             f"{D.imu_misalignment_deg}, kinect {KINECT_FIELDS['imu_misalignment_deg']})")
    parser.add_argument("--imu-calibration-error-deg", type=float, default=None,
                        help="camera.yaml's accelerometer mounting is off the true one by this, degrees (default "
                             f"{D.imu_calibration_error_deg}, kinect {KINECT_FIELDS['imu_calibration_error_deg']})")
    parser.add_argument("--image-noise", type=float, default=None,
                        help=f"colour noise std, 8-bit levels (default {D.image_noise}, kinect "
                             f"{KINECT_FIELDS['image_noise']})")
    parser.add_argument("--benchmark", action="store_true",
                        help="only measure render speed (frames/s at 640x480 with the --sensor's effects, no PNG "
                             "writing) and print it")


def _config(args: argparse.Namespace) -> SynthConfig:
    """The sensor's config with --fast's path, then every flag given.  Raises ValueError."""
    fields = {**(FAST_PATH if args.fast else {}),
              **{name: getattr(args, name) for name in LAYERED if getattr(args, name) is not None}}
    if args.accel_bias is not None:
        fields["accel_bias"] = tuple(args.accel_bias)
    start = None if args.start is None else tuple(args.start)
    return sensor_config(args.sensor, frames=args.frames, seed=args.seed, path_seed=args.path_seed, start=start,
                         room=args.room, fps=args.fps, boxes=args.boxes, **fields)


def run(args: argparse.Namespace) -> int:
    try:
        config = _config(args)
    except ValueError as err:
        print(f"g3t synth: {err}", file=sys.stderr)
        return 2
    if args.benchmark:
        figures = benchmark_render(config, frames=min(args.frames, 90))
        print(f"render {figures['width']}x{figures['height']}, {figures['boxes']} boxes, {figures['sensor']} sensor: "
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
