"""The path the README gives a robotics user, run as a user runs it, over real DDS on loopback.

Both node executables start as separate processes with the shipped ``config/g3t.yaml`` and only
the intrinsics set; ``g3t play`` (another process) plays a synthetic 30 Hz 640x480 TUM-layout bag
at real time with camera-driver publishers (best effort, and reliable keep-last); this test
process calls ``~/flush`` and ``~/save_map`` over DDS and then, as a late subscriber, decodes the
latched ``/g3t/map``.  Every process uses the shipped Fast DDS profile (none is set by hand).

Asserted: at least 99 % of the colour and depth images reach the inference node, every keyframe
is mapped (no chunk skipped, every keyframe pose in the saved trajectory), the map is non-empty
and z-up, and the trajectory matches the exact ground truth.
"""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FRAMES = 240  # 8 s at 30 Hz: 48 keyframes, three 25/7 chunks with the flush
TOPICS = ("/camera/rgb/image_color", "/camera/depth/image", "/imu")
BIN = pathlib.Path(sys.executable).parent
REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def synth_30hz(tmp_path_factory) -> pathlib.Path:
    from g3t_ros.cli import main

    out = tmp_path_factory.mktemp("user_path") / "seq"
    assert main(["synth", str(out), "--frames", str(FRAMES)]) == 0
    return out


def _call(node, executor, service: str, timeout_s: float) -> str:
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=30), f"{service} never appeared"
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    assert future.done(), f"{service} did not answer within {timeout_s} s"
    assert future.result().success, future.result().message
    return future.result().message


def _latched_map(node, executor, timeout_s: float = 20.0):
    """Subscribe late, as a user's software does, and take the map the mapper holds."""
    from sensor_msgs.msg import PointCloud2

    from g3t_ros.ros.runtime import reliable_qos

    got = []
    node.create_subscription(PointCloud2, "/g3t/map", got.append, reliable_qos(1, latched=True))
    deadline = time.monotonic() + timeout_s
    while not got and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert got, "no /g3t/map for a late subscriber"
    msg = got[-1]
    fields = {f.name: f.offset for f in msg.fields}
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(-1, msg.point_step)
    xyz = np.stack([rows[:, fields[a]:fields[a] + 4].copy().view(np.float32)[:, 0] for a in "xyz"], axis=1)
    return msg, xyz


@pytest.mark.parametrize("qos", ["sensor_data", "reliable"])
def test_nodes_and_player_as_processes_map_a_real_time_stream(synth_30hz, ros_env, tmp_path, qos):
    import rclpy
    import ros_helpers as rh
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from g3t_ros.eval.metrics import compare_trajectories
    from g3t_ros.io.trajectory import read_tum_trajectory

    env = {k: v for k, v in ros_env.items() if k not in ("FASTDDS_DEFAULT_PROFILES_FILE",
                                                         "FASTRTPS_DEFAULT_PROFILES_FILE")}
    params = ["--ros-args", "--params-file", str(REPO / "config" / "g3t.yaml")]
    save_dir = tmp_path / "saved"
    nodes = [rh.start_process([str(BIN / "mapper_node"), *params, "-p", f"save_dir:={save_dir}"], env,
                              tmp_path / "mapper.log"),
             rh.start_process([str(BIN / "inference_node"), *params, "-p", "intrinsics:=[517.3, 516.5, 318.6, 255.3]"],
                              env, tmp_path / "inference.log")]
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("user_path_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    status = {}
    node.create_subscription(String, "/g3t/status", lambda m: status.update(json.loads(m.data)), 10)
    try:
        deadline = time.monotonic() + 60
        while not status and time.monotonic() < deadline:  # the inference node is up
            executor.spin_once(timeout_sec=0.1)
            assert all(p.poll() is None for p in nodes), [p.args for p in nodes if p.poll() is not None]
        assert status, "the inference node never published its status"
        play = subprocess.run([str(BIN / "g3t"), "play", str(synth_30hz / "g3t_synth_fr1.bag"), "--rate", "1",
                               "--qos", qos, "--wait-for", *TOPICS], env=env, capture_output=True, text=True,
                              timeout=120)
        assert play.returncode == 0, play.stderr
        assert "1.00x real time" in play.stdout or "0.99x real time" in play.stdout, play.stdout
        flushed = json.loads(_call(node, executor, "/inference_node/flush", 120))
        saved = _call(node, executor, "/mapper_node/save_map", 120)
        msg, xyz = _latched_map(node, executor)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        for p in nodes:
            p.send_signal(2)
        codes = [p.wait(timeout=20) for p in nodes]
    logs = {p.name: p.read_text()[-3000:] for p in tmp_path.glob("*.log")}
    assert codes == [0, 0], logs

    print(f"{qos}: received {flushed['images_received']} colour, {flushed['depth_received']} depth, "
          f"{flushed['imu_received']} IMU; {flushed['chunks_published']} chunks; {saved}")
    assert flushed["images_received"] >= 0.99 * FRAMES and flushed["depth_received"] >= 0.99 * FRAMES, flushed
    for counter in ("frames_dropped", "images_without_depth", "pairing_timeouts", "backend_failures",
                    "pipeline_chunks_too_few_keyframes", "pipeline_keyframes_without_depth", "worker_errors"):
        assert flushed[counter] == 0, (counter, flushed)
    keyframes = flushed["frames_processed"]
    assert keyframes >= 0.99 * FRAMES / 5 and flushed["chunks_published"] >= 3

    traj = read_tum_trajectory(save_dir / "trajectory.txt")
    assert len(traj) == keyframes  # every keyframe mapped
    gt = read_tum_trajectory(synth_30hz / "groundtruth.txt")
    comparison = compare_trajectories(traj, gt, align="se3")
    ape_t = float(np.sqrt(np.mean(comparison.translation_errors ** 2)))
    # z-up: each keyframe's map-to-world rotation (ground truth against estimate) turns map z to world z
    R_world_map = np.einsum("nij,nkj->nik", comparison.T_gt[:, :3, :3],
                            traj.T_world_cam[np.searchsorted(traj.stamps_ns, comparison.est_stamps_ns), :3, :3])
    tilt_deg = np.degrees(np.arccos(np.clip(R_world_map[:, 2, 2], -1.0, 1.0)))
    print(f"{qos}: APE_t {ape_t:.4f} m over {len(traj)} keyframes, map {len(xyz)} points, "
          f"map z against world up: median {np.median(tilt_deg):.3f} deg")
    assert ape_t < 0.01  # metres: exact depth, dense tracking
    assert np.median(tilt_deg) < 0.5
    assert msg.header.frame_id == "map" and len(xyz) > 10_000
    assert np.median(xyz[:, 2]) > np.percentile(xyz[:, 2], 5) + 0.3  # a floor below most of the room
