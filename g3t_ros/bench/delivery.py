"""Benchmark: how much of a 30 Hz RGB-D stream reaches another process on this host.

``g3t bench delivery [--bag BAG | --frames N] [--seconds S] [--json]``: ``g3t play BAG --rate 1``
(one process, camera-driver publishers: ``--qos sensor_data`` best effort and ``reliable``
keep-last) into a subscriber process, the received colour, depth and IMU messages counted:

* ``subscriber`` ``counter``: a bare rclpy process with sensor-data QoS that only counts (the
  floor: what DDS delivers), and ``inference_node`` with ``config/g3t.yaml`` (its
  ``images_received`` / ``depth_received`` / ``imu_received``);
* ``profiles``: Fast DDS's defaults on both sides (a profiles file that changes nothing), g3t_ros's profile
  (``g3t_ros.ros.dds_profile``) on the subscriber only, and on both sides (the default of every
  g3t_ros process, ``g3t play`` included).

Default bag: a synthetic 640x480 TUM-layout bag (``g3t synth``), 20 s at 30 Hz, IMU at 100 Hz.
Every process keeps DDS on loopback and gets a domain of its own.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

STREAMS = {"image": "/camera/rgb/image_color", "depth": "/camera/depth/image", "imu": "/imu"}
# A profiles file that changes no default (an unused participant profile): Fast DDS as it comes
_EMPTY_PROFILE = ('<?xml version="1.0" encoding="UTF-8" ?>\n<dds xmlns="http://www.eprosima.com"><profiles>'
                  '<participant profile_name="unused"><rtps/></participant></profiles></dds>\n')

_COUNTER = """
import json, signal, sys, threading, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Image, Imu
from g3t_ros.ros.dds_profile import use_default_profile
from g3t_ros.ros.runtime import sensor_qos
topics, seconds = json.loads(sys.argv[1]), float(sys.argv[2])
use_default_profile()  # as every g3t_ros process (the environment may name other profiles)
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *_: stop.set())  # sent once the player is done
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("g3t_bench_delivery_counter")
counts = {k: 0 for k in topics}
def counter(key):
    def take(msg):
        counts[key] += 1
    return take
for key, topic in topics.items():
    imu = key == "imu"
    node.create_subscription(Imu if imu else Image, topic, counter(key), sensor_qos(50 if imu else 10))
executor = SingleThreadedExecutor()
executor.add_node(node)
print("ready", flush=True)
end = time.monotonic() + seconds
while time.monotonic() < end and not stop.is_set():
    executor.spin_once(timeout_sec=0.1)
print(json.dumps(counts), flush=True)
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bag", type=pathlib.Path, help="TUM-layout bag (default: a synthetic one)")
    parser.add_argument("--frames", type=int, default=600, help="frames of the synthetic bag (default 600: 20 s)")
    parser.add_argument("--subscribers", nargs="+", choices=("counter", "inference_node"),
                        default=["counter", "inference_node"])
    parser.add_argument("--qos", nargs="+", choices=("sensor_data", "reliable"), default=["sensor_data", "reliable"])


def _env(profile: str | None, domain: int) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    for name in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        env.pop(name, None)
    if profile is not None:  # None: g3t_ros's own, which every g3t_ros process picks itself
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = profile
    return env


def _inference_status(env: dict, timeout_s: float = 10.0) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("g3t_bench_delivery_status", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        status: dict = {}
        node.create_subscription(String, "/g3t/status", lambda m: status.update(json.loads(m.data)), 10)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not status:
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()
        return status
    finally:
        rclpy.shutdown(context=context)


def deliver(bag: pathlib.Path, subscriber: str, qos: str, publisher_profile, subscriber_profile, domain: int,
            seconds: float) -> dict:
    """One run: counts received by ``subscriber`` of what ``g3t play`` sent."""
    bin_dir = pathlib.Path(sys.executable).parent
    sub_env, pub_env = _env(subscriber_profile, domain), _env(publisher_profile, domain)
    if subscriber == "counter":
        sub = subprocess.Popen([sys.executable, "-c", _COUNTER, json.dumps(STREAMS), str(seconds + 30)],
                               env=sub_env, stdout=subprocess.PIPE, text=True)
        assert sub.stdout.readline().strip() == "ready"
    else:
        config = pathlib.Path(__file__).resolve().parents[2] / "config" / "g3t.yaml"
        sub = subprocess.Popen([str(bin_dir / "inference_node"), "--ros-args", "--params-file", str(config),
                                "-p", "intrinsics:=[517.3, 516.5, 318.6, 255.3]"],
                               env=sub_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        play = subprocess.run([str(bin_dir / "g3t"), "play", str(bag), "--rate", "1", "--qos", qos,
                               "--wait-for", *STREAMS.values()], env=pub_env, capture_output=True, text=True,
                              timeout=seconds + 120)
        if play.returncode != 0:
            raise SystemExit(f"g3t bench delivery: g3t play failed: {play.stderr.strip()[-500:]}")
        time.sleep(2.0)
        if subscriber == "counter":
            sub.send_signal(2)
            received = json.loads(sub.stdout.readline() or "{}")
        else:
            status = _inference_status(sub_env)
            received = {k: status.get(f"{'images' if k == 'image' else k}_received", 0) for k in STREAMS}
    finally:
        if sub.poll() is None:
            sub.send_signal(2)
        sub.wait(timeout=30)
    return received


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.io.bags import open_reader
    from g3t_ros.ros.dds_profile import PROFILE_PATH

    with tempfile.TemporaryDirectory(prefix="g3t_bench_delivery_") as tmp:
        bag = args.bag
        if bag is None:
            from g3t_ros.synth.config import SynthConfig
            from g3t_ros.synth.dataset import write_dataset

            bag = write_dataset(pathlib.Path(tmp) / "seq", SynthConfig(frames=args.frames)).bag
        reader = open_reader(bag)
        sent = {k: sum(c.msgcount for c in reader.connections if c.topic == t) for k, t in STREAMS.items()}
        seconds = (reader.end_time - reader.start_time) * 1e-9
        reader.close()
        empty = pathlib.Path(tmp) / "fastdds_defaults.xml"
        empty.write_text(_EMPTY_PROFILE)
        profiles = {"fastdds_defaults": (str(empty), str(empty)),
                    "g3t_subscriber_only": (str(empty), str(PROFILE_PATH)),
                    "g3t_both": (None, None)}
        runs, domain = [], 60 + os.getpid() % 30
        for subscriber in args.subscribers:
            for qos in args.qos:
                for name, (pub_profile, sub_profile) in profiles.items():
                    got = deliver(bag, subscriber, qos, pub_profile, sub_profile, domain, seconds)
                    domain += 1
                    runs.append({"subscriber": subscriber, "publisher_qos": qos, "profiles": name, "received": got,
                                 "received_percent": {k: round(100.0 * got.get(k, 0) / max(sent[k], 1), 1)
                                                      for k in STREAMS}})
    return {"bag": str(args.bag or f"synthetic, {args.frames} frames"), "bag_seconds": round(seconds, 2),
            "sent": sent, "runs": runs, "load_average": [round(x, 2) for x in os.getloadavg()]}
