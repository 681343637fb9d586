"""The colcon-built install tree runs lib/g3t_ros/inference_node and lib/g3t_ros/mapper_node for
real: frames in over DDS, chunks through both installed executables, a map path out.

The colcon workspace is built once per session by the ``colcon_install`` fixture (conftest)."""
from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

T0 = 1_700_000_000_000_000_000
DT = 33_333_333


def start_installed(exe, colcon_install, env, log_path, params):
    from g3t_ros.ros.replay import node_command

    args = node_command("x", params)[3:]  # the --ros-args part
    log = open(log_path, "w")
    return subprocess.Popen([str(colcon_install / "lib" / "g3t_ros" / exe)] + args, env=env, cwd=colcon_install,
                            stdout=log, stderr=subprocess.STDOUT)


def test_installed_nodes_turn_frames_into_a_map(colcon_install, install_env, ros_domain_id, tmp_path):
    from nav_msgs.msg import Path

    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    env = dict(install_env, ROS_DOMAIN_ID=str(ros_domain_id), PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([env["PYTHONPATH"], str(rh.TEST_DIR)])  # for the exact test backend
    mapper = start_installed("mapper_node", colcon_install, env, tmp_path / "mapper.log",
                             {"save_dir": str(tmp_path / "map")})
    inference = start_installed("inference_node", colcon_install, env, tmp_path / "inference.log",
                                {"backend": "ros_helpers:ExactBackend", "chunk_size": 4, "overlap": 1,
                                 "keyframe_every": 1, "loops": False, "input_qos": "lossless", "transport_stride": 1,
                                 "use_imu": False})
    procs = [mapper, inference]
    h = rh.FrameFeeder("install_feeder")
    paths = []
    h.node.create_subscription(Path, "/g3t/path", paths.append, reliable_qos(1, latched=True))
    try:
        h.wait_connected(inference, inputs=("image", "depth", "info"))
        rh.spin_until(h.node, lambda: h.node.count_subscribers("/g3t/chunk/points") > 0, 30,
                      "the installed mapper_node to subscribe", procs)
        h.publish_info()
        for k in range(8):
            h.publish_depth(k, T0 + k * DT)
            h.publish_image(k, T0 + k * DT)
            rh.spin_for(h.node, 0.02)
        h.flush(inference)
        rh.spin_until(h.node, lambda: any(len(p.poses) == 8 for p in paths), 60, "a path of 8 poses", procs)
    finally:
        h.close()
        codes = [rh.stop_node(p) for p in procs]
    logs = {p: (tmp_path / f"{p}.log").read_text() for p in ("mapper", "inference")}
    assert codes == [0, 0], logs
    assert "backend ros_helpers:ExactBackend" in logs["inference"] and "mode auto" in logs["mapper"]
    stamps, T_map_cam = convert.path_to_arrays(next(p for p in paths if len(p.poses) == 8))
    assert stamps.tolist() == [T0 + k * DT for k in range(8)]
    # camera moving 0.1 m per frame along its x axis = map -y (x forward, y left, z up)
    np.testing.assert_allclose(T_map_cam[:, :3, 3], np.stack([np.zeros(8), -0.1 * np.arange(8), np.zeros(8)], 1),
                               atol=1e-4)
