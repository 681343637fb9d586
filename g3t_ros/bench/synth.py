"""Benchmark of the synthetic renderer, in the ``g3t bench`` module shape
(``add_arguments(parser)``, ``measure(args) -> dict``): render-only frames/s at 640x480, with the
exact sensor (one render per frame) or the Kinect-like one (row bands, blur, depth effects)."""
from __future__ import annotations

import argparse

from g3t_ros.synth.config import SynthConfig, sensor_config
from g3t_ros.synth.sensor import SENSORS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=90, help="frames to render (default 90)")
    defaults = SynthConfig()
    parser.add_argument("--boxes", type=int, default=defaults.boxes, help="furniture boxes (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="scene / path seed (default %(default)s)")
    parser.add_argument("--sensor", choices=tuple(SENSORS), default="exact", help="as g3t synth's (default exact)")


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.synth.sequence import benchmark_render

    return benchmark_render(sensor_config(args.sensor, boxes=args.boxes, seed=args.seed), frames=args.frames)
