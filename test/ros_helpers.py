"""Helpers for the ROS tests: node processes, bounded waits, an exact test backend, frames.

Nodes run as separate processes (``python -m g3t_ros.ros.<node> --ros-args ...``) with the
test's ROS_DOMAIN_ID and loopback discovery; ``ExactBackend`` (loaded by the node as
``ros_helpers:ExactBackend`` with test/ on PYTHONPATH) makes chunks whose every value the test
can predict.
"""
from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import time

import numpy as np

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.chunk import ChunkPrediction

TEST_DIR = pathlib.Path(__file__).resolve().parent
K_TEST = np.array([[40.0, 0.0, 15.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])


class ExactBackend(Backend):
    """Camera-frame chunks: points = the depth unprojected in each camera (T_chunk_cam = a 0.1 m
    step along x per frame, expressed exactly), conf = 1 where depth is valid, gravity from the
    accelerometer sign only (R_grav_cam = identity).  Raises BackendError without depth."""

    name = "exact"

    def predict(self, frames, chunk_id, kind="sequential"):
        n = len(frames)
        if any(f.depth is None or f.K is None for f in frames):
            raise BackendError("ExactBackend needs depth and K")
        h, w = frames[0].size_hw
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        T = np.repeat(np.eye(4)[None], n, axis=0)
        T[:, 0, 3] = 0.1 * np.arange(n)
        points = np.empty((n, h, w, 3), np.float32)
        for i, f in enumerate(frames):
            K = f.K
            z = f.depth.astype(np.float64)
            cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
            points[i] = (cam + T[i, :3, 3]).astype(np.float32)
        conf = np.isfinite(points[..., 2]).astype(np.float32)
        return ChunkPrediction(
            chunk_id=chunk_id, kind=kind, stamps=np.array([f.stamp_ns for f in frames], np.int64), frame="camera",
            points=points, conf=conf, colors=np.stack([f.rgb for f in frames]), T_chunk_cam=T,
            R_grav_cam=np.repeat(np.eye(3)[None], n, axis=0), intrinsics=np.stack([f.K for f in frames]),
            metric=True, info={"backend": "exact", "accel_seen": [f.accel is not None for f in frames]})


def test_depth(stamp_index: int, h: int = 24, w: int = 32) -> np.ndarray:
    """A slanted plane whose depth encodes the frame index: 1 m + 0.01 m per frame + 0.001 m per column."""
    depth = (1.0 + 0.01 * stamp_index + 0.001 * np.arange(w))[None, :].repeat(h, axis=0).astype(np.float32)
    depth[0, 0] = np.nan  # one invalid pixel
    return depth


def test_rgb(stamp_index: int, h: int = 24, w: int = 32) -> np.ndarray:
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = stamp_index % 256
    rgb[..., 1] = np.arange(w, dtype=np.uint8)[None, :]
    rgb[..., 2] = np.arange(h, dtype=np.uint8)[:, None]
    return rgb


def node_command(node: str, params: dict | None = None, remaps: dict | None = None) -> list[str]:
    from g3t_ros.ros.replay import node_command as replay_command

    cmd = replay_command(node, params or {})
    for name, target in (remaps or {}).items():
        cmd += ["-r", f"{name}:={target}"]
    return cmd


def start_node(node: str, env: dict, log_path: pathlib.Path, params: dict | None = None,
               remaps: dict | None = None) -> subprocess.Popen:
    env = dict(env)
    env["PYTHONPATH"] = os.pathsep.join([str(TEST_DIR), env.get("PYTHONPATH", "")])
    env["PYTHONUNBUFFERED"] = "1"
    log = open(log_path, "w")
    return subprocess.Popen(node_command(node, params, remaps), env=env, stdout=log, stderr=subprocess.STDOUT)


def start_process(cmd: list[str], env: dict, log_path: pathlib.Path) -> subprocess.Popen:
    """Start ``cmd`` (a ``g3t`` command or a node) with its output unbuffered into ``log_path``."""
    return subprocess.Popen(cmd, env=dict(env, PYTHONUNBUFFERED="1"), stdout=open(log_path, "w"),
                            stderr=subprocess.STDOUT)


def trigger(node, service: str, procs) -> str:
    """Call the std_srvs/Trigger ``service`` (waiting up to 60 s for it, 180 s for the answer);
    assert that it succeeded and return its message."""
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, service)
    spin_until(node, client.service_is_ready, 60, f"{service} to appear", procs)
    future = client.call_async(Trigger.Request())
    spin_until(node, future.done, 180, f"{service} to answer", procs)
    assert future.result().success, future.result().message
    return future.result().message


def stop_node(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT, then wait; returns the exit code (kills and fails loudly if it hangs)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(f"node {proc.args[2]} did not exit within {timeout} s of SIGINT") from None
    return proc.returncode


def spin_until(node, predicate, timeout: float, what: str, procs=()) -> None:
    """Spin ``node`` until ``predicate()`` holds; fail with ``what`` (and dead node logs) on timeout."""
    import rclpy

    deadline = time.monotonic() + timeout
    while not predicate():
        for proc in procs:
            if proc.poll() is not None:
                raise AssertionError(f"{what}: node process {proc.args[2]} exited with {proc.returncode}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        rclpy.spin_once(node, timeout_sec=0.05)


def spin_for(node, seconds: float) -> None:
    import rclpy

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))


def scene_chunks(n_frames: int = 10, size: int = 4, overlap: int = 1, h: int = 24, w: int = 32,
                 step_m: float = 0.1) -> tuple[list[ChunkPrediction], np.ndarray, np.ndarray]:
    """Exact gravity-frame chunks of a camera translating along its x axis by ``step_m`` per frame
    in front of a wavy surface (depth 2 m +- 0.3 m).  Returns (chunks, stamps (n,), T_world_cam (n, 4, 4)),
    world = the first camera.  Chunk c has colour (40 c, 255 - 40 c, 7) everywhere."""
    stamps = 1_700_000_000_000_000_000 + np.arange(n_frames, dtype=np.int64) * 166_666_666
    T_world_cam = np.repeat(np.eye(4)[None], n_frames, axis=0)
    T_world_cam[:, 0, 3] = step_m * np.arange(n_frames)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    K = K_TEST
    chunks, start, cid = [], 0, 0
    while start < n_frames - 1:
        idx = np.arange(start, min(start + size, n_frames))
        T_chunk_cam = np.linalg.inv(T_world_cam[idx[0]]) @ T_world_cam[idx]
        points = np.empty((len(idx), h, w, 3), np.float32)
        for i, k in enumerate(idx):
            z = 2.0 + 0.3 * np.sin(u / 5.0 + 0.7 * k) * np.cos(v / 4.0)
            cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
            points[i] = (cam @ T_chunk_cam[i, :3, :3].T + T_chunk_cam[i, :3, 3]).astype(np.float32)
        colors = np.empty((len(idx), h, w, 3), np.uint8)
        colors[:] = (40 * cid, 255 - 40 * cid, 7)
        chunks.append(ChunkPrediction(
            chunk_id=cid, kind="sequential", stamps=stamps[idx], frame="gravity", points=points,
            conf=np.full((len(idx), h, w), 2.0, np.float32), colors=colors, T_chunk_cam=T_chunk_cam,
            R_grav_cam=np.repeat(np.eye(3)[None], len(idx), axis=0), intrinsics=np.repeat(K[None], len(idx), axis=0),
            metric=True).validate())
        cid += 1
        start += size - overlap
    return chunks, stamps, T_world_cam


def chunk_publishers(node) -> dict:
    """Latched reliable publishers of the three chunk topics the mapper takes, keyed points /
    poses / info (as the inference node publishes them)."""
    from nav_msgs.msg import Path
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from g3t_ros.ros.runtime import reliable_qos

    return {key: node.create_publisher(typ, f"/g3t/chunk/{key}", reliable_qos(10, latched=True))
            for key, typ in (("points", PointCloud2), ("poses", Path), ("info", String))}


class FrameFeeder:
    """A test node publishing on the TUM topics and recording every /g3t output."""

    def __init__(self, name: str):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2
        from std_msgs.msg import String

        from g3t_ros.ros.runtime import reliable_qos

        rclpy.init()
        self.node = rclpy.create_node(name)
        qos = reliable_qos(500)
        self.pub = {"image": self.node.create_publisher(Image, "/camera/rgb/image_color", qos),
                    "depth": self.node.create_publisher(Image, "/camera/depth/image", qos),
                    "info": self.node.create_publisher(CameraInfo, "/camera/rgb/camera_info", qos),
                    "imu": self.node.create_publisher(Imu, "/imu", qos)}
        self.got = {k: [] for k in ("points", "poses", "info", "gravity", "status")}
        for key, typ, topic in (("points", PointCloud2, "/g3t/chunk/points"), ("poses", Path, "/g3t/chunk/poses"),
                                ("info", String, "/g3t/chunk/info"), ("gravity", PoseStamped, "/g3t/camera_to_gravity"),
                                ("status", String, "/g3t/status")):
            self.node.create_subscription(typ, topic, self.got[key].append, reliable_qos(100))

    def status(self) -> dict:
        return json.loads(self.got["status"][-1].data) if self.got["status"] else {}

    def wait_connected(self, proc, inputs=("image", "depth", "info", "imu")):
        spin_until(self.node, lambda: all(self.pub[k].get_subscription_count() > 0 for k in inputs)
                      and self.node.count_publishers("/g3t/status") > 0, 30, "inference_node to connect", [proc])
        # Both ends must have matched before volatile samples are delivered; give the node's
        # readers a moment after our writers saw them.
        spin_until(self.node, lambda: bool(self.got["status"]), 10, "the first /g3t/status", [proc])
        spin_for(self.node, 0.5)

    def publish_imu(self, stamp):
        from sensor_msgs.msg import Imu

        from g3t_ros.ros.convert import make_header

        msg = Imu(header=make_header(stamp, "imu"))
        msg.linear_acceleration.z = 9.81
        self.pub["imu"].publish(msg)

    def publish_image(self, k, stamp, rgb=None, encoding="rgb8"):
        from g3t_ros.ros.convert import numpy_to_image

        msg = numpy_to_image(test_rgb(k) if rgb is None else rgb, "rgb8", stamp, "cam")
        msg.encoding = encoding
        self.pub["image"].publish(msg)

    def publish_depth(self, k, stamp):
        from g3t_ros.ros.convert import numpy_to_image

        self.pub["depth"].publish(numpy_to_image(test_depth(k), "32FC1", stamp, "cam"))

    def publish_info(self):
        from sensor_msgs.msg import CameraInfo

        self.pub["info"].publish(CameraInfo(height=24, width=32, k=K_TEST.ravel().tolist()))

    def flush(self, proc) -> dict:
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, "/inference_node/flush")
        spin_until(self.node, lambda: client.service_is_ready(), 20, "the ~/flush service", [proc])
        future = client.call_async(Trigger.Request())
        spin_until(self.node, future.done, 60, "~/flush to return", [proc])
        assert future.result().success
        return json.loads(future.result().message)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown()
