"""`g3t synth` output read back through the project's own readers (TUM folder and bags)."""
from __future__ import annotations

import numpy as np

from g3t_ros.cli import main
from g3t_ros.io.bags import read_bag
from g3t_ros.io.tum_folder import read_tum_folder
from g3t_ros.synth import SynthConfig, render_sequence


def _assert_same_frames(read, seq, depth_atol):
    assert [f.stamp_ns for f in read] == seq.stamps_ns.tolist()
    for got, want in zip(read, seq):
        np.testing.assert_array_equal(got.rgb, want.rgb)
        np.testing.assert_allclose(got.depth, want.depth, atol=depth_atol)
        np.testing.assert_allclose(got.K, want.K)
        np.testing.assert_allclose(got.T_world_cam_gt, want.T_world_cam_gt, atol=1e-5)  # from 100 Hz samples
        np.testing.assert_allclose(got.accel, want.accel, atol=1e-5)


def test_cli_folder_reads_back_as_the_in_memory_sequence(tmp_path, capsys):
    out = tmp_path / "synth"
    assert main(["synth", str(out), "--frames", "4", "--seed", "3", "--no-bag"]) == 0
    assert "wrote 4 frames" in capsys.readouterr().out
    assert not list(out.glob("*.bag"))
    seq = render_sequence(SynthConfig(frames=4, seed=3))
    _assert_same_frames(list(read_tum_folder(out, intrinsics="freiburg1")), seq, depth_atol=0.5 / 5000 + 1e-7)


def test_cli_ros2_bag_reads_back(tmp_path):
    out = tmp_path / "synth"
    assert main(["synth", str(out), "--frames", "3", "--seed", "1", "--format", "ros2", "--name", "seq"]) == 0
    seq = render_sequence(SynthConfig(frames=3, seed=1))
    _assert_same_frames(list(read_bag(out / "seq_ros2")), seq, depth_atol=0.5 / 5000 + 1e-6)
    # a second run into the same folder replaces its own bag
    assert main(["synth", str(out), "--frames", "2", "--seed", "1", "--format", "ros2", "--name", "seq"]) == 0
    assert len(list(read_bag(out / "seq_ros2"))) == 2


def test_cli_bad_arguments_are_clear_errors(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "x"), "--frames", "0"]) == 2
    assert "frames" in capsys.readouterr().err
    assert main(["synth"]) == 2
    assert "OUT is required" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "x"), "--name", "../escape"]) == 2
    assert "plain file name" in capsys.readouterr().err


def test_cli_kinect_sensor_fast_path_and_flags_over_the_sensor_defaults(tmp_path):
    """--sensor kinect writes the Kinect's camera.yaml (so g3t map takes the rolling-shutter path),
    its offset accelerometer stamps and a --fast path; a flag given wins over the sensor's value."""
    from g3t_ros.io.cameras import camera_of_source
    from g3t_ros.synth import FAST_PATH, sensor_config

    out = tmp_path / "kinect"
    assert main(["synth", str(out), "--frames", "3", "--seed", "2", "--sensor", "kinect", "--fast",
                 "--imu-misalignment-deg", "2.0", "--no-bag"]) == 0
    camera = camera_of_source(out)
    assert camera.name == "g3t_synth_kinect" and camera.rolling_shutter_s == 0.03
    seq = render_sequence(sensor_config("kinect", frames=3, seed=2, imu_misalignment_deg=2.0, **FAST_PATH))
    assert seq.config.imu_misalignment_deg == 2.0 and seq.config.accel_noise == 0.1  # given / the sensor's
    read = list(read_tum_folder(out))
    assert [f.stamp_ns for f in read] == seq.stamps_ns.tolist()
    np.testing.assert_array_equal(read[1].rgb, seq[1].rgb)
    np.testing.assert_allclose(read[1].T_world_cam_gt, seq.T_world_cam[1], atol=1e-4)  # 100 Hz, a fast path
    acc = np.loadtxt(out / "accelerometer.txt")
    np.testing.assert_allclose(acc[:, 1:], seq.accel, atol=1e-6)
    assert round((acc[0, 0] - np.loadtxt(out / "groundtruth.txt")[0, 0]) * 1e3, 3) == 5.0  # stamped 5 ms late
