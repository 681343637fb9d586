"""mapper_node in its own process over real DDS (loopback), fed exact hand-made chunks.

The camera moves 0.1 m per frame along its x axis (gravity frame = camera frame), so in the
z-up map frame (x = forward, y = left) frame k must sit at (0, -0.1 k, 0) and the surface 2 m in
front at map x in [1.7, 2.3].  /g3t/map is decoded by a late subscriber written only from the
README's topic table (fields x, y, z, rgb float32; rgb = bytes of uint32 r<<16 | g<<8 | b).
"""
from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402
from conftest import REPO_ROOT  # noqa: E402

pytestmark = pytest.mark.ros


def decode_map_from_readme(msg) -> tuple[np.ndarray, np.ndarray]:
    """PointCloud2 x, y, z, rgb (float32 each) -> (M, 3) points, (M, 3) uint8 colours."""
    offsets = {f.name: f.offset for f in msg.fields}
    assert {"x", "y", "z", "rgb"} <= set(offsets) and all(f.datatype == 7 for f in msg.fields)  # 7 = FLOAT32
    raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height * msg.width, msg.point_step)
    col = {n: raw[:, o:o + 4].copy().view("<f4")[:, 0] for n, o in offsets.items()}
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1)
    packed = col["rgb"].view("<u4")
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return xyz, rgb


def call(node, client, proc, what):
    from std_srvs.srv import Trigger

    rh.spin_until(node, client.service_is_ready, 20, f"service {what}", [proc])
    future = client.call_async(Trigger.Request())
    rh.spin_until(node, future.done, 60, f"{what} to return", [proc])
    return future.result()


def test_mapper_node_maps_latches_saves_and_resets(ros_env, tmp_path):
    import rclpy
    from nav_msgs.msg import Path
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from g3t_ros.io.ply import read_ply
    from g3t_ros.io.trajectory import read_tum_trajectory
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    chunks, stamps, _ = rh.scene_chunks()
    save_dir = tmp_path / "saved"
    proc = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log",
                         {"save_dir": str(save_dir), "pairing_timeout_s": 1.0})
    rclpy.init()
    node = rclpy.create_node("chunk_feeder")
    try:
        pubs = rh.chunk_publishers(node)
        status = []
        node.create_subscription(String, "/g3t/mapper/status", status.append, reliable_qos(10))
        rh.spin_until(node, lambda: all(p.get_subscription_count() for p in pubs.values()) and status, 30,
                      "mapper_node to connect", [proc])
        rh.spin_for(node, 0.5)
        pubs["points"].publish(PointCloud2(header=convert.make_header(0, "not_a_chunk")))
        pubs["poses"].publish(convert.chunk_poses_msg(dataclasses.replace(chunks[0], chunk_id=99)))  # never completed
        for i, pred in enumerate(chunks):
            msgs = {"points": convert.chunk_cloud_msg(pred), "poses": convert.chunk_poses_msg(pred),
                    "info": convert.chunk_info_msg(pred)}
            for part in (("info", "points", "poses"), ("poses", "info", "points"), ("points", "poses", "info"))[i % 3]:
                pubs[part].publish(msgs[part])
        last = lambda: json.loads(status[-1].data)  # noqa: E731
        rh.spin_until(node, lambda: last()["chunks_mapped"] == 3 and last()["parts_discarded"] == 1
                      and last()["parts_timed_out"] == 1, 30, "3 chunks mapped and 2 bad parts discarded", [proc])

        # A late subscriber gets the latched map and path.
        late = rclpy.create_node("late_listener")
        got_map, got_path = [], []
        late.create_subscription(PointCloud2, "/g3t/map", got_map.append, reliable_qos(1, latched=True))
        late.create_subscription(Path, "/g3t/path", got_path.append, reliable_qos(1, latched=True))
        rh.spin_until(late, lambda: got_map and got_path, 20, "the latched /g3t/map and /g3t/path", [proc])
        xyz, rgb = decode_map_from_readme(got_map[-1])
        assert got_map[-1].header.frame_id == "map" and len(xyz) > 1000
        assert {tuple(c) for c in np.unique(rgb, axis=0)} <= {(0, 255, 7), (40, 215, 7), (80, 175, 7)}
        assert 1.65 < xyz[:, 0].min() and xyz[:, 0].max() < 2.35  # the surface, 2 m ahead (map x = forward)
        path_stamps, T_map_cam = convert.path_to_arrays(got_path[-1])
        assert path_stamps.tolist() == stamps.tolist()
        expected = np.stack([np.zeros(10), -0.1 * np.arange(10), np.zeros(10)], axis=1)
        np.testing.assert_allclose(T_map_cam[:, :3, 3], expected, atol=1e-4)
        late.destroy_node()

        saved = call(node, node.create_client(Trigger, "/mapper_node/save_map"), proc, "~/save_map")
        assert saved.success, saved.message
        ply_xyz, ply_rgb = read_ply(save_dir / "map.ply")
        assert len(ply_xyz) == len(xyz)
        traj = read_tum_trajectory(save_dir / "trajectory.txt")
        np.testing.assert_allclose(traj.T_world_cam[:, :3, 3], expected, atol=1e-4)
        restored = Mapper.load(save_dir / "state")
        np.testing.assert_allclose(restored.trajectory().T_world_cam, traj.T_world_cam, atol=1e-6)

        reset = call(node, node.create_client(Trigger, "/mapper_node/reset"), proc, "~/reset")
        assert reset.success
        late = rclpy.create_node("late_listener_2")
        after_map, after_path = [], []
        late.create_subscription(PointCloud2, "/g3t/map", after_map.append, reliable_qos(1, latched=True))
        late.create_subscription(Path, "/g3t/path", after_path.append, reliable_qos(1, latched=True))
        rh.spin_until(late, lambda: after_map and after_path, 20, "the map after ~/reset", [proc])
        assert after_map[-1].width * after_map[-1].height == 0 and len(after_path[-1].poses) == 0
        late.destroy_node()
    finally:
        node.destroy_node()
        rclpy.shutdown()
        rc = rh.stop_node(proc)
    log = (tmp_path / "mapper.log").read_text()
    assert rc == 0, log
    assert "does not name a chunk" in log and "only poses arrived" in log


def test_mapper_node_reads_the_shipped_params_file(ros_env, tmp_path):
    import subprocess

    cmd = [sys.executable, "-m", "g3t_ros.ros.mapper_node", "--ros-args",
           "--params-file", str(REPO_ROOT / "config" / "g3t.yaml"), "-p", "mode:=bogus"]
    result = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=60)
    # The YAML is read by rcl; the command-line override still fails validation with one message.
    assert result.returncode == 2, result.stderr
    assert "mode='bogus' must be one of 'ga', 'sim3', 'auto'" in result.stderr


def test_mapper_node_publishes_the_grid_and_takes_live_grid_parameters(ros_env, tmp_path):
    """The latched g3t/grid: the surface 2 m ahead is occupied, the cameras' cells and the space
    between them and it free (floor given at -0.5 m).  A live grid_resolution is applied at once
    (a new grid at 0.1 m); a band whose bottom would be above its top is refused with the reason."""
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    chunks, _, _ = rh.scene_chunks()
    proc = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log",
                         {"save_dir": str(tmp_path / "saved"), "grid_floor_z": "-0.5"})
    rclpy.init()
    node = rclpy.create_node("grid_listener")
    try:
        pubs = rh.chunk_publishers(node)
        grids = []
        node.create_subscription(OccupancyGrid, "/g3t/grid", grids.append, reliable_qos(1, latched=True))
        rh.spin_until(node, lambda: all(p.get_subscription_count() for p in pubs.values()), 30, "mapper_node", [proc])
        for pred in chunks:
            pubs["info"].publish(convert.chunk_info_msg(pred))
            pubs["poses"].publish(convert.chunk_poses_msg(pred))
            pubs["points"].publish(convert.chunk_cloud_msg(pred))
        rh.spin_until(node, lambda: grids and len(grids) >= 3, 30, "a grid per mapped chunk", [proc])
        grid = grids[-1]
        cells = np.array(grid.data, np.int8).reshape(grid.info.height, grid.info.width)
        res, ox, oy = grid.info.resolution, grid.info.origin.position.x, grid.info.origin.position.y
        assert grid.header.frame_id == "map" and res == pytest.approx(0.05)
        assert grid.info.origin.position.z == pytest.approx(-0.5)

        def cell(x, y):
            return cells[int((y - oy) // res), int((x - ox) // res)]

        assert cell(2.0, -0.45) == 100  # the surface ahead of the cameras
        assert cell(0.02, -0.45) == 0 and cell(1.0, -0.45) == 0  # a camera's cell, and the space it saw across
        client = node.create_client(SetParameters, "/mapper_node/set_parameters")
        rh.spin_until(node, client.service_is_ready, 20, "set_parameters", [proc])
        for name, value in (("grid_resolution", 0.1), ("grid_min_height", 3.0)):
            request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
            future = client.call_async(request)
            rh.spin_until(node, future.done, 20, f"setting {name}", [proc])
            results = future.result().results
            if name == "grid_resolution":
                assert results[0].successful
                rh.spin_until(node, lambda: grids[-1].info.resolution == pytest.approx(0.1), 30, "a 0.1 m grid", [proc])
            else:
                assert not results[0].successful and "min_height" in results[0].reason
    finally:
        node.destroy_node()
        rclpy.shutdown()
        rc = rh.stop_node(proc)
    assert rc == 0, (tmp_path / "mapper.log").read_text()[-3000:]
