"""End to end over real DDS: a synthetic TUM-layout bag (exact ground truth) played by the player
into inference_node and mapper_node (separate processes, rgbd backend), every /g3t topic recorded
to MCAP, save_map, metrics.  The recording is then checked against the topic contract."""
from __future__ import annotations

import io
import json
import os
import pathlib

import numpy as np
import pytest

pytest.importorskip("rclpy")

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FRAMES = 60
KEYFRAME_EVERY = 2
CHUNK, OVERLAP = 10, 3


@pytest.fixture(scope="module")
def synth_sequence(tmp_path_factory) -> pathlib.Path:
    from g3t_ros.cli import main

    out = tmp_path_factory.mktemp("synth") / "seq"
    assert main(["synth", str(out), "--frames", str(FRAMES)]) == 0
    return out


def read_recording(path: pathlib.Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    from g3t_ros.io.bag_layout import ROS2, typestore

    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=typestore(ROS2)) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def test_replay_of_a_synthetic_bag_matches_the_contract(synth_sequence, ros_env, tmp_path):
    from g3t_ros.cli.replay import print_summary
    from g3t_ros.eval.metrics import gravity_errors_deg
    from g3t_ros.io.ply import read_ply
    from g3t_ros.io.trajectory import interpolate_poses, read_tum_trajectory
    from g3t_ros.io.tum_folder import TumFolder
    from g3t_ros.ros import convert
    from g3t_ros.ros.replay import replay

    lines: list[str] = []
    run = tmp_path / "run"
    metrics = replay(synth_sequence / "g3t_synth_fr1.bag", run, log=lines.append, timeout_s=400,
                     inference_params={"keyframe_every": KEYFRAME_EVERY, "chunk_size": CHUNK, "overlap": OVERLAP})
    inf, mapper = metrics["inference"], metrics["mapper"]
    keyframes = FRAMES // KEYFRAME_EVERY
    assert inf["images_received"] == FRAMES and inf["frames_processed"] == keyframes, lines
    for counter in ("frames_dropped", "images_without_depth", "images_without_imu", "pairing_timeouts",
                    "depth_unmatched", "images_undecodable", "worker_errors"):
        assert inf[counter] == 0, (counter, inf)
    assert inf["chunks_published"] == 4 and mapper["chunks_mapped"] == 4, (inf, mapper)
    assert any("x real time" in line for line in lines) or metrics["replay"]["play_seconds"] < 1.5
    assert metrics["eval"]["APE_t"] < 0.05, metrics["eval"]  # metric rgbd odometry on exact synthetic data
    cpu = metrics["replay"]["cpu_seconds"]  # over the timed window, per process
    assert set(cpu) == {"inference_node", "mapper_node", "replay"} and min(cpu.values()) > 0, cpu
    assert sum(cpu.values()) <= 1.05 * metrics["replay"]["end_to_end_seconds"] * os.cpu_count(), metrics["replay"]

    tum = TumFolder.open(synth_sequence)
    kf_stamps = tum.rgb_stamps_ns[::KEYFRAME_EVERY]
    rec = read_recording(run / "recording")
    assert {"/g3t/chunk/points", "/g3t/chunk/poses", "/g3t/chunk/info", "/g3t/camera_to_gravity", "/g3t/map",
            "/g3t/path", "/g3t/pose", "/g3t/status", "/g3t/mapper/status"} <= set(rec)
    step = CHUNK - OVERLAP
    expected = [kf_stamps[s:s + CHUNK] for s in range(0, keyframes - OVERLAP, step)]
    assert len(rec["/g3t/chunk/points"]) == len(expected) == 4
    for cloud, path, info in zip(rec["/g3t/chunk/points"], rec["/g3t/chunk/poses"], rec["/g3t/chunk/info"]):
        pred = convert.chunk_from_messages(cloud, path, info)
        n = pred.num_frames
        assert [f.name for f in cloud.fields] == ["x", "y", "z", "confidence", "rgb"]
        assert (cloud.height, cloud.width, cloud.point_step) == (n * 120, 160, 20)  # 640x480 at stride 4
        assert cloud.header.frame_id == f"g3t_chunk_{pred.chunk_id}" == path.header.frame_id
        np.testing.assert_array_equal(pred.stamps, expected[pred.chunk_id])
        assert convert.stamp_to_ns(cloud.header.stamp) == pred.stamps[0]
        meta = json.loads(info.data)
        assert meta["kind"] == "sequential" and meta["frame"] == "gravity" and meta["metric"] and meta["stride"] == 4
        assert (pred.conf > 0).mean() > 0.5
    gravity = rec["/g3t/camera_to_gravity"]
    grav_stamps = np.array([convert.stamp_to_ns(m.header.stamp) for m in gravity])
    np.testing.assert_array_equal(grav_stamps, kf_stamps)
    R_grav_cam = np.array([convert.pose_to_matrix(m.pose)[:3, :3] for m in gravity])
    T_gt, valid = interpolate_poses(tum.groundtruth, grav_stamps)
    assert valid.all()
    assert np.median(gravity_errors_deg(R_grav_cam, T_gt)) < 2.0

    xyz, rgb = convert.cloud_to_xyz_rgb(rec["/g3t/map"][-1])
    ply_xyz, ply_rgb = read_ply(run / "map.ply")
    assert rec["/g3t/map"][-1].header.frame_id == "map" and len(xyz) == len(ply_xyz) > 10_000
    np.testing.assert_array_equal(rgb, ply_rgb)
    traj = read_tum_trajectory(run / "trajectory.txt")
    np.testing.assert_array_equal(traj.stamps_ns, kf_stamps)
    path_stamps, _ = convert.path_to_arrays(rec["/g3t/path"][-1])
    np.testing.assert_array_equal(path_stamps, kf_stamps)
    assert (run / "report.md").is_file() and (run / "state").is_dir()
    summary = io.StringIO()
    print_summary(metrics, file=summary)
    assert f"{len(ply_xyz)} map points" in summary.getvalue() and "APE_t" in summary.getvalue()


def test_unreadable_bag_is_one_clear_error_before_any_node_starts(tmp_path, capsys):
    from g3t_ros.cli import main

    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"this is not a bag")
    assert main(["replay", str(bad), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "g3t replay: error:" in err and "not a readable ROS 1 or ROS 2 bag" in err
    assert not (tmp_path / "run" / "logs" / "inference_node.log").exists()


def test_input_floor_benchmark_delivers_every_input_message(synth_sequence, ros_env):
    """``g3t bench replay --input-floor``: the bag into a process that only takes the inputs;
    every image, depth image and IMU sample must arrive (the benchmark refuses otherwise)."""
    from g3t_ros.bench.replay import measure_input_floor
    from g3t_ros.io.tum_folder import TumFolder

    floor = measure_input_floor(synth_sequence / "g3t_synth_fr1.bag")["input_floor"]
    imu_lines = [line for line in (synth_sequence / "accelerometer.txt").read_text().splitlines()
                 if line and not line.startswith("#")]
    assert floor["taken"]["image"] == floor["taken"]["depth"] == len(TumFolder.open(synth_sequence).rgb_stamps_ns)
    assert floor["taken"]["imu"] == len(imu_lines) and floor["taken"]["clock"] > 0
    assert floor["player_cpu_seconds"] > 0 and floor["sink_cpu_seconds"] > 0


def test_stream_benchmark_runs_the_pipeline_over_every_keyframe(synth_sequence):
    import argparse

    from g3t_ros.bench.backend import add_arguments, measure

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    figures = measure(parser.parse_args(["--stream", str(synth_sequence), "--keyframe-every", str(KEYFRAME_EVERY),
                                         "--repeats", "1"]))
    assert figures["keyframes"] == FRAMES // KEYFRAME_EVERY
    assert figures["chunks"] >= 2 and figures["pipeline_cpu_s"] > 0 and figures["cpu_ms_per_keyframe"] > 0
