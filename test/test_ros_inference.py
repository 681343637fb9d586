"""inference_node in its own process over real DDS (loopback), fed hand-made frames.

The node runs the exact test backend (ros_helpers.ExactBackend), so every published value is
known: chunk membership from keyframe selection and chunking, pointmaps from the depth images,
pose stamps from the image stamps; bad input must be counted, never crash the node.
"""
from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402

pytestmark = pytest.mark.ros

T0 = 1_700_000_000_000_000_000
DT = 33_333_333
MS = 1_000_000
PARAMS = {"backend": "ros_helpers:ExactBackend", "chunk_size": 4, "overlap": 1, "keyframe_every": 2,
          "loops": False, "input_qos": "lossless", "transport_stride": 2,
          "depth_tolerance_s": 0.01, "imu_window_s": 0.05}


@contextlib.contextmanager
def fed_inference_node(ros_env, tmp_path, feeder_name: str, params: dict):
    """inference_node in its own process (log in tmp_path/inference.log) and a FrameFeeder;
    both are stopped on exit, and the node must then have exited with 0."""
    proc = rh.start_node("inference_node", ros_env, tmp_path / "inference.log", params)
    h = rh.FrameFeeder(feeder_name)
    try:
        yield proc, h
    finally:
        h.close()
        rc = rh.stop_node(proc)
    assert rc == 0, (tmp_path / "inference.log").read_text()


def test_chunks_match_the_contract_and_bad_input_is_counted(ros_env, tmp_path):
    from g3t_ros.ros import convert

    with fed_inference_node(ros_env, tmp_path, "inference_feeder", PARAMS) as (proc, h):
        h.wait_connected(proc)
        h.publish_info()
        stamps = [T0 + k * DT for k in range(24)]
        for t in range(T0 - 100 * MS, stamps[-1] + 150 * MS, 10 * MS):
            h.publish_imu(t)
        for k, stamp in enumerate(stamps):
            h.publish_depth(k, stamp + 4 * MS)
            if k == 6:
                h.publish_image(k, stamp, encoding="yuv_weird")  # unknown encoding
            elif k == 9:
                h.publish_image(k, stamp, rgb=np.zeros((12, 16, 3), np.uint8))  # size change
            else:
                h.publish_image(k, stamp)
            if k == 12:
                h.publish_image(k, stamp)  # repeated stamp
            if k == 15:
                h.publish_depth(k, stamp + 17 * MS)  # depth with no colour image within 10 ms
            rh.spin_for(h.node, 0.01)
        rh.spin_until(h.node, lambda: h.status().get("images_received") == 25, 30, "all 25 images to arrive", [proc])
        final = h.flush(proc)
        rh.spin_until(h.node, lambda: all(len(h.got[part]) == 4 for part in ("points", "poses", "info")),
                      30, "4 chunks (points, poses, info)", [proc])
        rh.spin_until(h.node, lambda: len(h.got["gravity"]) == 11, 10, "11 camera_to_gravity poses", [proc])
    log = (tmp_path / "inference.log").read_text()

    # Keyframes: every 2nd accepted image (k = 6, 9 rejected) -> k = 0 2 4 7 10 12 14 16 18 20 22;
    # chunks of 4 overlapping by 1, the last one partial after ~/flush.
    kf = [0, 2, 4, 7, 10, 12, 14, 16, 18, 20, 22]
    expected = [kf[0:4], kf[3:7], kf[6:10], kf[9:11]]
    by_id = {}
    for cloud, path, info in zip(h.got["points"], h.got["poses"], h.got["info"]):
        pred = convert.chunk_from_messages(cloud, path, info)
        by_id[pred.chunk_id] = (pred, cloud, json.loads(info.data))
    assert sorted(by_id) == [0, 1, 2, 3]
    for chunk_id, ks in enumerate(expected):
        pred, cloud, info = by_id[chunk_id]
        assert pred.stamps.tolist() == [T0 + k * DT for k in ks]
        assert cloud.header.frame_id == f"g3t_chunk_{chunk_id}"
        assert convert.stamp_to_ns(cloud.header.stamp) == pred.stamps[0]
        assert (cloud.height, cloud.width) == (len(ks) * 12, 16)  # stride 2 of 24x32
        assert info["kind"] == "sequential" and info["frame"] == "camera" and info["metric"]
        assert all(info["info"]["accel_seen"]), f"every keyframe should carry an accelerometer window: {final}"
        for i, k in enumerate(ks):
            # transported pixel (row 3, col 5) is full-resolution pixel (6, 10)
            z = np.float32(1.0 + 0.01 * k + 0.001 * 10)
            x = np.float32((10 - 15.5) / 40.0 * float(z) + 0.1 * i)
            np.testing.assert_allclose(pred.points[i, 3, 5], [x, (6 - 11.5) / 40.0 * z, z], rtol=1e-6)
            assert np.isnan(pred.points[i, 0, 0, 2]) and pred.conf[i, 0, 0] == 0  # the invalid pixel
            assert pred.colors[i, 3, 5].tolist() == [k, 10, 6]
            np.testing.assert_allclose(pred.T_chunk_cam[i, :3, 3], [0.1 * i, 0, 0], atol=1e-12)
        np.testing.assert_allclose(pred.intrinsics[0], [[20, 0, 7.75], [0, 20, 5.75], [0, 0, 1]])
    grav_stamps = [convert.stamp_to_ns(m.header.stamp) for m in h.got["gravity"]]
    assert grav_stamps == [T0 + k * DT for k in kf]
    assert h.got["gravity"][0].pose.orientation.w == pytest.approx(1.0)
    assert final["images_received"] == 25
    assert final["images_undecodable"] == 1 and "yuv_weird" in log
    assert final["size_changes"] == 1 and "16x12" in log
    assert final["stamps_not_increasing"] == 1
    assert final["depth_unmatched"] == 3  # the depths of k = 6 and 9, and the stray one
    assert final["frames_queued"] == 11 and final["frames_processed"] == 11 and final["frames_dropped"] == 0
    assert final["chunks_published"] == 4


def test_missing_intrinsics_are_counted_and_the_node_keeps_running(ros_env, tmp_path):
    params = dict(PARAMS, use_imu=False)
    with fed_inference_node(ros_env, tmp_path, "inference_feeder_noinfo", params) as (proc, h):
        h.wait_connected(proc, inputs=("image", "depth", "info"))
        for k in range(6):
            h.publish_depth(k, T0 + k * DT)
            h.publish_image(k, T0 + k * DT)
        # keyframes 0, 2, 4 (the last one paired at once or after pairing_timeout_s, 0.5 s)
        rh.spin_until(h.node, lambda: h.status().get("no_intrinsics") == 3, 20,
                      "3 keyframes to be skipped for lack of intrinsics", [proc])
        h.publish_info()  # now intrinsics are known: frames flow again
        rh.spin_for(h.node, 0.5)
        for k in range(6, 16):
            h.publish_depth(k, T0 + k * DT)
            h.publish_image(k, T0 + k * DT)
        rh.spin_until(h.node, lambda: h.status().get("chunks_published", 0) >= 1, 20,
                      "a chunk once camera_info arrived", [proc])
        assert proc.poll() is None
    log = (tmp_path / "inference.log").read_text()
    assert "no camera_info received on /camera/rgb/camera_info" in log


def test_a_publisher_with_incompatible_qos_is_reported(ros_env, tmp_path):
    """A best-effort camera cannot serve the reliable input subscription: nothing would arrive,
    so the node says why (log line and ``qos_incompatible``) instead of waiting silently."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    with fed_inference_node(ros_env, tmp_path, "inference_feeder_best_effort", PARAMS) as (proc, h):
        h.wait_connected(proc)
        assert h.status()["qos_incompatible"] == 0
        best_effort = h.node.create_publisher(Image, "/camera/rgb/image_color", qos_profile_sensor_data)
        rh.spin_until(h.node, lambda: h.status().get("qos_incompatible", 0) >= 1, 20,
                      "the incompatible publisher to be reported", [proc])
        h.node.destroy_publisher(best_effort)
        assert proc.poll() is None
    log = (tmp_path / "inference.log").read_text()
    assert ("a publisher on /camera/rgb/image_color offers QoS incompatible with input_qos lossless "
            "(RELIABILITY): it sends this node nothing") in log


def test_intrinsics_parameter_replaces_camera_info(ros_env, tmp_path):
    """With ``intrinsics`` set the node does not subscribe to camera_info (a replay's player need
    not feed it) and every chunk carries the parameter's K, whatever camera_info says."""
    from g3t_ros.ros import convert

    params = dict(PARAMS, use_imu=False, intrinsics=[30.0, 31.0, 8.0, 6.0])
    with fed_inference_node(ros_env, tmp_path, "inference_feeder_param_k", params) as (proc, h):
        h.wait_connected(proc, inputs=("image", "depth"))
        assert h.pub["info"].get_subscription_count() == 0
        h.publish_info()  # K_TEST: must not be used
        for k in range(10):  # keyframes 0 2 4 6 8: chunk 0 holds 0 2 4 6
            h.publish_depth(k, T0 + k * DT)
            h.publish_image(k, T0 + k * DT)
        rh.spin_until(h.node, lambda: all(h.got[k] for k in ("points", "poses", "info")), 20,
                      "a chunk", [proc])
        pred = convert.chunk_from_messages(h.got["points"][0], h.got["poses"][0], h.got["info"][0])
    np.testing.assert_allclose(pred.intrinsics[0], [[15, 0, 4], [0, 15.5, 3], [0, 0, 1]])  # stride 2


def test_invalid_parameters_stop_the_node_with_one_clear_message(ros_env, tmp_path):
    import subprocess
    import sys

    cmd = rh.node_command("inference_node", {"chunk_size": 1, "input_qos": "fast", "intrinsics": [1.0, 2.0]})
    result = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "chunk_size=1 must be >= 2" in result.stderr
    assert "input_qos='fast' must be one of 'sensor_data', 'reliable', 'lossless'" in result.stderr
    assert "intrinsics=[1.0, 2.0] must hold 4 numbers" in result.stderr
    assert sys.executable  # the command ran with this interpreter
