"""Benchmark: end-to-end replay real-time factor and chunk transport over DDS

``g3t bench replay [--bag BAG | --frames N] [--transport-only] [--json]``

* realtime_factor: bag seconds / wall seconds from the first played message to the saved map,
  for ``g3t replay`` at ``--rate 0`` (as fast as the pipeline keeps up) with the rgbd backend on a
  30 Hz TUM-layout bag, keyframe every 5th frame (default: a synthetic bag of N frames);
  play_realtime_factor: the same for the player alone (bag seconds / seconds until its last
  message), phase_seconds: play, flush, mapper_catch_up, save_map (they add up to end_to_end);
  cpu_seconds: CPU seconds of each process (inference_node, mapper_node, replay: player and
  recorder) over the same window, cpu_seconds_total their sum, cpu_seconds_available the
  window times the CPU count (a replay that needs more than that cannot go faster).
* ``--input-floor``: input_floor, the same bag played (as fast as DDS takes it) into a process
  that only takes image, depth, IMU and /clock: player and taker CPU seconds.
* chunk_transport_median_ms: publish-to-receive latency of one 25-frame /g3t/chunk/points
  message (640x480 pointmaps at the default transport stride) between two processes; header
  stamp = wall-clock publish time (benchmark messages only).  chunk_message_bytes: its CDR size.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

_PUBLISHER = """
import sys, time
import numpy as np
import rclpy
from rclpy.serialization import serialize_message
from g3t_ros.bench.replay import bench_chunk
from g3t_ros.ros import convert
from g3t_ros.ros.runtime import reliable_qos
from sensor_msgs.msg import PointCloud2
count, stride, period = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
rclpy.init()
node = rclpy.create_node("g3t_bench_chunk_publisher")
pub = node.create_publisher(PointCloud2, "/g3t/bench/chunk_points", reliable_qos(10))
msg = convert.chunk_cloud_msg(bench_chunk(), stride)
print(len(serialize_message(msg)), flush=True)
deadline = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
for _ in range(count):
    msg.header.stamp = convert.ns_to_stamp(time.time_ns())
    pub.publish(msg)
    time.sleep(period)
time.sleep(1.0)
node.destroy_node()
rclpy.shutdown()
"""


_SINK = """
import json, os, sys, time
from g3t_ros.allocator import tune_process
tune_process()
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu
from g3t_ros.io.bag_layout import TUM_TOPICS
from g3t_ros.ros.replay import process_cpu_seconds
from g3t_ros.ros.runtime import input_qos, reliable_qos, subscription_events
rclpy.init()
node = rclpy.create_node("g3t_bench_input_sink")
taken = {"image": 0, "depth": 0, "imu": 0, "clock": 0}
def take(key):
    def count(msg):
        taken[key] += 1
    return count
lossless = input_qos("lossless", 1)
for key, msg_type, topic, qos in (("imu", Imu, "/imu", lossless), ("depth", Image, TUM_TOPICS.depth, lossless),
                                  ("image", Image, TUM_TOPICS.rgb, lossless),
                                  ("clock", Clock, "/clock", reliable_qos(10))):
    node.create_subscription(msg_type, topic, take(key), qos, event_callbacks=subscription_events())
executor = SingleThreadedExecutor()
executor.add_node(node)
expected = json.loads(sys.argv[1])  # messages per input that the player will send
print("ready", flush=True)
first_cpu, last, total = None, (time.monotonic(), 0.0), 0
while any(taken[k] < n for k, n in expected.items()) and time.monotonic() - last[0] < 30:
    executor.spin_once(timeout_sec=0.1)
    if sum(taken.values()) != total:
        total, last = sum(taken.values()), (time.monotonic(), process_cpu_seconds(os.getpid()))
        first_cpu = last[1] if first_cpu is None else first_cpu
print(json.dumps({"sink_cpu_seconds": round(last[1] - (first_cpu or 0.0), 3), "taken": taken}), flush=True)
"""


def measure_input_floor(bag: pathlib.Path) -> dict:
    """The bag played as fast as DDS delivers it into a process that only takes the inference
    node's input topics (image, depth, IMU, /clock): the CPU that moving the bag costs with rclpy."""
    import json

    import rclpy

    from g3t_ros.io.bag_layout import TUM_TOPICS
    from g3t_ros.ros.player import BagPlayer
    from g3t_ros.ros.replay import process_cpu_seconds
    from g3t_ros.ros.runtime import BackgroundSpinner

    rclpy.init()
    node = rclpy.create_node("g3t_bench_input_player")
    spinner = BackgroundSpinner(node)
    sink = None
    try:
        player = BagPlayer(node, bag, rate=1e9)  # no pacing: the reliable writers wait for the sink
        inputs = {"image": TUM_TOPICS.rgb, "depth": TUM_TOPICS.depth, "imu": TUM_TOPICS.imu}
        expected = {k: player.message_count(t) for k, t in inputs.items()}
        sink = subprocess.Popen([sys.executable, "-c", _SINK, json.dumps(expected)], stdout=subprocess.PIPE, text=True)
        if sink.stdout.readline().strip() != "ready":
            raise SystemExit("g3t bench replay: the input sink did not start")
        player.wait_for_subscribers(list(inputs.values()))
        cpu0 = process_cpu_seconds(os.getpid())
        stats = player.play()
        player_cpu = process_cpu_seconds(os.getpid()) - cpu0
        result = json.loads(sink.stdout.readline())  # the writers stay up until the sink has all
    finally:
        if sink is not None:
            sink.wait(timeout=60)
        spinner.close()
        node.destroy_node()
        rclpy.try_shutdown()
    sent = {k: stats.per_topic.get(t, 0) for k, t in inputs.items()}
    if sent != expected or any(result["taken"][k] != n for k, n in sent.items()):
        raise SystemExit(f"g3t bench replay: the sink took {result['taken']} of {sent}")
    return {"input_floor": {"bag_seconds": round(stats.bag_seconds, 3), "play_seconds": round(stats.wall_seconds, 3),
                            "player_cpu_seconds": round(player_cpu, 3), "sink_cpu_seconds": result["sink_cpu_seconds"],
                            "messages": stats.messages, "taken": result["taken"]}}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bag", type=pathlib.Path, help="TUM-layout bag to replay (default: synthesise one)")
    parser.add_argument("--frames", type=int, default=150, help="frames of the synthetic bag (default 150 = 5 s)")
    parser.add_argument("--transport-stride", type=int, default=4, help="chunk transport stride (default 4)")
    parser.add_argument("--messages", type=int, default=20, help="chunk messages for the transport figure")
    parser.add_argument("--transport-only", action="store_true", help="skip the end-to-end replay")
    parser.add_argument("--input-floor", action="store_true",
                        help="also play the bag into a process that only takes the input topics (input_floor: the "
                             "CPU that moving the bag over DDS costs the player and the taker)")


def bench_chunk(n: int = 25, h: int = 480, w: int = 640):
    """A 25-frame chunk of 640x480 pointmaps (random values; only sizes matter here)."""
    import numpy as np

    from g3t_ros.chunk import ChunkPrediction

    rng = np.random.default_rng(0)
    return ChunkPrediction(
        chunk_id=0, kind="sequential", stamps=np.arange(n, dtype=np.int64) + 1, frame="gravity",
        points=rng.normal(size=(n, h, w, 3)).astype(np.float32), conf=np.ones((n, h, w), np.float32),
        colors=rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8), T_chunk_cam=np.repeat(np.eye(4)[None], n, 0),
        R_grav_cam=np.repeat(np.eye(3)[None], n, 0), intrinsics=np.repeat(np.eye(3)[None], n, 0), metric=True)


def measure_transport(stride: int, messages: int) -> dict:
    import numpy as np
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from g3t_ros.ros.convert import stamp_to_ns
    from g3t_ros.ros.runtime import reliable_qos

    latencies_ms: list[float] = []
    rclpy.init()
    node = rclpy.create_node("g3t_bench_chunk_subscriber")
    node.create_subscription(PointCloud2, "/g3t/bench/chunk_points",
                             lambda m: latencies_ms.append((time.time_ns() - stamp_to_ns(m.header.stamp)) * 1e-6),
                             reliable_qos(10))
    pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(messages), str(stride), "0.3"],
                           stdout=subprocess.PIPE, text=True)
    try:
        size = int(pub.stdout.readline())
        deadline = time.monotonic() + 60 + messages
        while len(latencies_ms) < messages and time.monotonic() < deadline and pub.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        pub.wait(timeout=30)
        node.destroy_node()
        rclpy.shutdown()
    if not latencies_ms:
        raise SystemExit("g3t bench replay: no chunk message arrived")
    return {"chunk_transport_median_ms": float(np.median(latencies_ms)),
            "chunk_transport_max_ms": float(np.max(latencies_ms)), "chunk_message_bytes": size,
            "chunk_messages_received": len(latencies_ms), "chunk_points_per_frame": (480 // stride) * (640 // stride)}


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.ros.dds_profile import use_default_profile

    use_default_profile()  # the DDS settings of the replay, for both figures (before rclpy.init)
    figures = {"transport_stride": args.transport_stride}
    figures.update(measure_transport(args.transport_stride, args.messages))
    if args.transport_only:
        return figures
    from g3t_ros.ros.replay import replay
    from g3t_ros.synth.config import SynthConfig
    from g3t_ros.synth.dataset import write_dataset

    with tempfile.TemporaryDirectory(prefix="g3t_bench_replay_") as tmp:
        bag = args.bag
        if bag is None:
            bag = write_dataset(pathlib.Path(tmp) / "seq", SynthConfig(frames=args.frames)).bag
        if args.input_floor:
            figures.update(measure_input_floor(bag))
        metrics = replay(bag, pathlib.Path(tmp) / "run",
                         inference_params={"keyframe_every": 5, "transport_stride": args.transport_stride},
                         log=lambda line: print(line, file=sys.stderr))
    r, inf = metrics["replay"], metrics["inference"]
    figures.update(realtime_factor=r["realtime_factor"], bag_seconds=r["bag_seconds"],
                   end_to_end_seconds=r["end_to_end_seconds"], startup_seconds=r["startup_seconds"],
                   play_realtime_factor=r["bag_seconds"] / r["play_seconds"], phase_seconds=r["phase_seconds"],
                   cpu_seconds=r["cpu_seconds"], cpu_seconds_total=round(sum(r["cpu_seconds"].values()), 2),
                   cpu_seconds_available=round(r["end_to_end_seconds"] * (os.cpu_count() or 1), 2),
                   keyframes=inf["frames_processed"], chunks=inf["chunks_published"],
                   frames_dropped=inf["frames_dropped"], inference_worker_seconds=inf["worker_seconds"],
                   APE_t=metrics.get("eval", {}).get("APE_t"))
    return figures
