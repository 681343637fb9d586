"""Two complete pipelines side by side on one DDS domain, each under its own namespace.

For each of ``/robot1`` and ``/robot2``: ``inference_node`` and ``mapper_node`` (the executables,
the shipped ``config/g3t.yaml``, ``-r __ns:=/robotN -p frame_prefix:=robotN/``) and ``g3t play``
of that robot's own synthetic sequence (``--ros-args -r __ns:=/robotN``), both players at once,
at half real time (two pipelines on two cores).  The sequences share their stamps (both start
at the synthetic default), so only the namespaces keep the robots apart.

Asserted: each saved trajectory matches its own ground truth (and not the other robot's), each
map is in its own prefixed frame, and each namespace's services act on its own nodes only: a
reset of ``/robot2/mapper_node`` empties robot2's map and leaves robot1's as it was.
"""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BIN = pathlib.Path(sys.executable).parent
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config" / "g3t.yaml"
ROBOTS = ("robot1", "robot2")
FRAMES = 180  # 6 s at 30 Hz, 320x240: 40 keyframes, two 25/7 chunks and the flushed rest


@pytest.fixture(scope="module")
def sequences(tmp_path_factory) -> dict[str, pathlib.Path]:
    from g3t_ros.synth import SynthConfig
    from g3t_ros.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("robots")
    return {robot: write_dataset(root / robot, SynthConfig(frames=FRAMES, seed=seed, width=320, height=240)).bag
            for robot, seed in zip(ROBOTS, (3, 4))}


def _latched_map(node, topic: str, procs):
    import ros_helpers as rh
    from sensor_msgs.msg import PointCloud2

    from g3t_ros.ros.runtime import reliable_qos

    got = []
    subscription = node.create_subscription(PointCloud2, topic, got.append, reliable_qos(1, latched=True))
    rh.spin_until(node, lambda: bool(got), 30, f"the latched {topic}", procs)
    node.destroy_subscription(subscription)
    return got[-1]


def test_two_namespaced_pipelines_map_each_robot_alone(sequences, ros_env, tmp_path):
    import rclpy
    import ros_helpers as rh

    from g3t_ros.eval.metrics import evaluate_trajectories
    from g3t_ros.io.trajectory import read_tum_trajectory

    procs = []
    for robot in ROBOTS:
        ros_args = ["--ros-args", "--params-file", str(CONFIG), "-r", f"__ns:=/{robot}",
                    "-p", f"frame_prefix:={robot}/"]
        procs.append(rh.start_process([str(BIN / "mapper_node"), *ros_args, "-p", f"save_dir:={tmp_path / robot}"],
                                      ros_env, tmp_path / f"{robot}_mapper.log"))
        procs.append(rh.start_process([str(BIN / "inference_node"), *ros_args], ros_env,
                                      tmp_path / f"{robot}_inference.log"))
    rclpy.init()
    node = rclpy.create_node("two_robots_test")
    try:
        players = [rh.start_process([str(BIN / "g3t"), "play", str(sequences[robot]), "--rate", "0.5", "--wait-for",
                           "/camera/rgb/image_color", "/camera/depth/image", "/imu", "--ros-args", "-r",
                           f"__ns:=/{robot}"], ros_env, tmp_path / f"{robot}_play.log") for robot in ROBOTS]
        for player in players:
            assert player.wait(timeout=240) == 0, (tmp_path / "robot1_play.log").read_text()[-2000:]
        status = {robot: json.loads(rh.trigger(node, f"/{robot}/inference_node/flush", procs)) for robot in ROBOTS}
        for robot in ROBOTS:
            assert status[robot]["images_received"] >= 0.99 * FRAMES, status[robot]
            rh.trigger(node, f"/{robot}/mapper_node/save_map", procs)
        maps = {robot: _latched_map(node, f"/{robot}/g3t/map", procs) for robot in ROBOTS}
        rh.trigger(node, "/robot2/mapper_node/reset", procs)
        after = {robot: _latched_map(node, f"/{robot}/g3t/map", procs) for robot in ROBOTS}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for proc in procs:
            rh.stop_node(proc, timeout=20)

    gt = {robot: read_tum_trajectory(sequences[robot].parent / "groundtruth.txt") for robot in ROBOTS}
    for robot, other in zip(ROBOTS, reversed(ROBOTS)):
        traj = read_tum_trajectory(tmp_path / robot / "trajectory.txt")
        assert len(traj) == status[robot]["frames_processed"]  # every keyframe of its own stream, no more
        own = evaluate_trajectories(traj, gt[robot], align="se3")["APE_t"]
        crossed = evaluate_trajectories(traj, gt[other], align="se3")["APE_t"]
        print(f"{robot}: APE_t {own:.4f} m against its own ground truth, {crossed:.3f} m against {other}'s")
        assert own < 0.01 and crossed > 10 * own
        assert maps[robot].header.frame_id == f"{robot}/map" and maps[robot].width * maps[robot].height > 5000
    assert after["robot2"].width * after["robot2"].height == 0  # reset acted on robot2's mapper ...
    np.testing.assert_array_equal(np.frombuffer(bytes(after["robot1"].data), np.uint8),  # ... and only on it
                                  np.frombuffer(bytes(maps["robot1"].data), np.uint8))
