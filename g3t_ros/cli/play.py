"""``g3t play BAG``: play a bag over DDS, a stand-in for ``ros2 bag play`` (see g3t_ros.ros.player)."""
from __future__ import annotations

import argparse
import pathlib
import sys

from g3t_ros.io.bag_selection import BagSelection
from g3t_ros.io.errors import InputError
from g3t_ros.ros.player import PUBLISHER_QOS, BagPlayer


def _bounded(minimum: float, inclusive: bool):
    """argparse type: a float >= (or >) ``minimum``."""
    def parse(text: str) -> float:
        value = float(text)
        if not (value >= minimum if inclusive else value > minimum):
            raise argparse.ArgumentTypeError(f"must be {'>=' if inclusive else '>'} {minimum:g}, got {text}")
        return value
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=pathlib.Path, help="ROS 1 .bag file or ROS 2 bag folder / .mcap / .db3")
    parser.add_argument("--rate", type=_bounded(0, True), default=1.0,
                        help="multiple of real time (default 1); 0 = as fast as the inference node keeps up "
                             "(its /g3t/status; without one, as fast as the subscribers take the messages)")
    parser.add_argument("--start", type=_bounded(0, True), default=0.0, metavar="S",
                        help="begin S seconds after the bag's first message (default 0)")
    parser.add_argument("--duration", type=_bounded(0, False), default=None, metavar="D",
                        help="play D seconds of bag from --start (default: to the end)")
    parser.add_argument("--loop", action="store_true", help="play again from --start after each pass, until Ctrl-C")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics (default: all)")
    parser.add_argument("--clock", action="store_true",
                        help="publish /clock (bag time, 40 Hz) for nodes with use_sim_time (default off, as ros2 bag "
                             "play)")
    parser.add_argument("--wait-for", nargs="+", default=[], metavar="TOPIC",
                        help="before playing, wait (up to 30 s) until each of these topics has a subscriber "
                             "(with --rate 0 also for the inference node's /g3t/status)")
    parser.add_argument("--qos", choices=tuple(PUBLISHER_QOS), default="lossless",
                        help="publishers: lossless (reliable, keep all: every message reaches a reliable "
                             "subscriber; default), reliable (keep last 10, as rclcpp's default) or sensor_data "
                             "(best effort, keep last 5, as most camera drivers)")
    parser.add_argument("--workers", type=int, default=None,
                        help="threads decompressing bz2/lz4 chunks ahead (default: the usable cores; 0 = none)")
    parser.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                        help="the rest goes to the player node as ROS arguments (e.g. -r /imu:=/my/imu)")


def run(args: argparse.Namespace) -> int:
    """``g3t play BAG [options]``: see ``add_arguments``; bad input is one line and exit code 2."""
    import rclpy

    from g3t_ros.ros.dds_profile import use_default_profile
    from g3t_ros.ros.runtime import BackgroundSpinner

    try:  # the bag and the selection are checked before DDS starts
        selection = BagSelection(args.bag, topics=args.topics, start_s=args.start, duration_s=args.duration,
                                 workers=args.workers)
    except (InputError, ValueError) as exc:
        print(f"g3t play: error: {exc}", file=sys.stderr)
        return 2
    use_default_profile()
    rclpy.init(args=["--ros-args", *args.ros_args] if args.ros_args else None)
    node = rclpy.create_node("g3t_player")
    spinner = BackgroundSpinner(node)
    try:
        player = BagPlayer(node, selection, rate=args.rate, publish_clock=args.clock, loop=args.loop, qos=args.qos)
        for topic, reason in player.stats.skipped_topics.items():
            print(f"skipping {topic}: {reason}", file=sys.stderr)
        if args.wait_for:
            unplayed = [t for t in args.wait_for if t not in player.topics]
            if unplayed:
                raise ValueError(f"--wait-for {unplayed[0]}: not a played topic ({', '.join(player.topics)})")
            player.wait_for_subscribers(args.wait_for)
        try:
            player.play(progress=lambda s, _: print(f"{s.messages} messages, {s.bag_seconds:.1f} s of bag",
                                                    file=sys.stderr))
            if node.context.ok() and not player.wait_for_acks():  # (not after a shutdown by signal)
                print("g3t play: warning: a subscriber had not taken every message after 10 s", file=sys.stderr)
        finally:  # also after Ctrl-C
            s = player.stats
            passes = f"{s.passes} pass{'es' * (s.passes != 1)}"
            print(f"played {s.messages} messages ({s.bag_seconds:.1f} s of bag, {passes}) "
                  f"in {s.wall_seconds:.1f} s: {s.realtime_factor:.2f}x real time", flush=True)
        return 0
    except (InputError, ValueError, TimeoutError) as exc:
        print(f"g3t play: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        selection.close()
        spinner.close()
        node.destroy_node()
        rclpy.try_shutdown()
