"""TUM folders: a hand-made folder with exact answers, the real freiburg1_rpy excerpt, bad input."""
from __future__ import annotations

import dataclasses
import itertools
import logging

import cv2
import numpy as np
import pytest

from g3t_ros.io.cameras import CAMERAS, TUM_INTRINSICS, camera_named, camera_of_source, resolve_intrinsics
from g3t_ros.io.errors import SourceNotFoundError, TumFormatError
from g3t_ros.io.sources import open_sequence, source_kind
from g3t_ros.io.tum_folder import TumFolder, read_tum_folder

H, W = 4, 5


def write_folder(root, *, rgb_lines=None, extra_accel_lines=(), depth_offsets_ms=(0.5, -3.0, 30.0)):
    """Three frames at t = 10.0, 10.1, 10.2 s; depth offsets in ms (30 ms = beyond the 20 ms tolerance)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_txt, depth_txt = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i, offset in enumerate(depth_offsets_ms):
        t = 10.0 + 0.1 * i
        rgb = np.full((H, W, 3), (i, 100 + i, 200 + i), np.uint8)  # RGB
        cv2.imwrite(str(root / f"rgb/{i}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        depth = np.full((H, W), 5000 * (i + 1), np.uint16)
        depth[0, 0] = 0
        cv2.imwrite(str(root / f"depth/{i}.png"), depth)
        rgb_txt.append(f"{t:.6f} rgb/{i}.png")
        depth_txt.append(f"{t + offset * 1e-3:.6f} depth/{i}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines if rgb_lines is not None else rgb_txt) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_txt) + "\n")
    accel = ["# timestamp ax ay az"]
    for k in range(-10, 31):  # 10 ms apart from 9.9 s to 10.3 s; value = k so means are known
        accel.append(f"{10.0 + 0.01 * k:.6f} {k} {-k} 9.81")
    (root / "accelerometer.txt").write_text("\n".join(accel + list(extra_accel_lines)) + "\n")
    # ground truth: translation linear in time, rotation about z at 1 rad/s, from 9.95 s on, every 10 ms
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(0, 31):
        t = 9.95 + 0.01 * k
        yaw = t - 10.0
        gt.append(f"{t:.4f} {t:.6f} 1.0 2.0 0 0 {np.sin(yaw / 2):.9f} {np.cos(yaw / 2):.9f}")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


def test_hand_made_folder_exact_values(tmp_path):
    folder = write_folder(tmp_path / "seq")
    frames = list(read_tum_folder(folder, intrinsics="freiburg2"))
    assert [f.stamp_ns for f in frames] == [10_000_000_000, 10_100_000_000, 10_200_000_000]
    for i, f in enumerate(frames):
        assert f.rgb.dtype == np.uint8 and f.rgb[2, 3].tolist() == [i, 100 + i, 200 + i]
        np.testing.assert_array_equal(f.K, TUM_INTRINSICS["freiburg2"])
        # accel window +-50 ms around 10.0 + 0.1 i covers k = 10 i - 5 .. 10 i + 5, mean k = 10 i
        assert f.accel_samples.shape == (11, 3)
        np.testing.assert_allclose(f.accel, [10 * i, -10 * i, 9.81])
        # ground truth: tx = t, yaw = t - 10 (exact under linear + slerp interpolation)
        T = f.T_world_cam_gt
        np.testing.assert_allclose(T[:3, 3], [10.0 + 0.1 * i, 1.0, 2.0], atol=1e-9)
        yaw = 0.1 * i
        np.testing.assert_allclose(T[:2, :2], [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]], atol=1e-8)
    for i in (0, 1):  # depth within 20 ms: 5000 (i + 1) units = i + 1 metres, 0 -> NaN
        d = frames[i].depth
        assert d.dtype == np.float32 and d.shape == (H, W)
        assert np.isnan(d[0, 0]) and np.all(d.ravel()[1:] == np.float32(i + 1))
    assert frames[2].depth is None  # nearest depth 30 ms away


def test_ground_truth_outside_coverage_is_none(tmp_path):
    folder = write_folder(tmp_path / "seq")
    lines = (folder / "groundtruth.txt").read_text().splitlines()
    (folder / "groundtruth.txt").write_text("\n".join(lines[:12]) + "\n")  # ends at 10.05 s
    frames = list(read_tum_folder(folder))
    assert frames[0].T_world_cam_gt is not None
    assert frames[1].T_world_cam_gt is None and frames[2].T_world_cam_gt is None


def test_optional_files_may_be_absent(tmp_path):
    folder = write_folder(tmp_path / "seq")
    for name in ("depth.txt", "accelerometer.txt", "groundtruth.txt"):
        (folder / name).unlink()
    frames = list(read_tum_folder(folder, intrinsics=np.eye(3)))
    assert len(frames) == 3
    assert all(f.depth is None and f.accel is None and f.accel_samples is None for f in frames)
    assert all(f.T_world_cam_gt is None for f in frames)


def test_malformed_lines_are_skipped_counted_and_logged(tmp_path, caplog):
    folder = write_folder(tmp_path / "seq", extra_accel_lines=["10.5 1 2", "garbage", "10.6 nan 0 0", "10.7 1 2 x"])
    rgb = (folder / "rgb.txt").read_text() + "not-a-stamp rgb/0.png\n10.3\n"
    (folder / "rgb.txt").write_text(rgb)
    with caplog.at_level(logging.WARNING, logger="g3t_ros.io.tum_folder"):
        tum = TumFolder.open(folder, intrinsics="freiburg1")
    assert tum.skipped_lines["accelerometer.txt"] == 4
    assert tum.skipped_lines["rgb.txt"] == 2
    assert tum.skipped_lines["depth.txt"] == 0
    assert len(tum) == 3 and tum.accel.shape == (41, 3)
    assert "skipped 4 malformed line(s)" in caplog.text and "skipped 2 malformed line(s)" in caplog.text


def test_missing_image_is_skipped_and_counted(tmp_path, caplog):
    folder = write_folder(tmp_path / "seq")
    (folder / "rgb" / "1.png").unlink()
    tum = TumFolder.open(folder)
    with caplog.at_level(logging.WARNING, logger="g3t_ros.io.tum_folder"):
        frames = list(tum.frames())
    assert [f.stamp_ns for f in frames] == [10_000_000_000, 10_200_000_000]
    assert tum.skipped_frames == 1 and "1.png" in caplog.text


def test_missing_or_empty_folder_raises_typed_errors(tmp_path):
    with pytest.raises(SourceNotFoundError, match="not found"):
        read_tum_folder(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceNotFoundError, match="no rgb.txt"):
        read_tum_folder(tmp_path / "empty")
    folder = write_folder(tmp_path / "bad", rgb_lines=["# only comments", "x y z"])
    with pytest.raises(TumFormatError, match="no valid"):
        read_tum_folder(folder)


def test_camera_presets_by_name():
    assert camera_named("rgbd_dataset_freiburg2_pioneer_slam3").K[0, 0] == 520.9
    assert camera_named("/data/fr3_office.bag").K[1, 1] == 539.2
    assert camera_named("/x/freiburg3/rgbd_dataset_freiburg1_rpy").K[0, 2] == 318.6  # last match wins
    assert camera_named("/tmp/g3t_synth_fr1.bag").name == "g3t_synth"  # the renderer, not the Kinect
    assert camera_named("/data/my_sequence") is None
    fr1 = CAMERAS["freiburg1"]
    assert fr1.rolling_shutter_s == 0.03 and len(fr1.distortion) == 5 and fr1.R_cam_imu is not None
    assert CAMERAS["g3t_synth"].rolling_shutter_s == 0 and CAMERAS["g3t_synth"].distortion is None
    with pytest.raises(ValueError, match="unknown camera"):
        resolve_intrinsics("kinect9", "x")
    with pytest.raises(ValueError, match="3, 3"):
        resolve_intrinsics(np.eye(4), "x")


def test_intrinsics_default_to_freiburg1_with_a_warning(caplog, tmp_path):
    with caplog.at_level(logging.WARNING, logger="g3t_ros.io.cameras"):
        K = resolve_intrinsics(None, tmp_path / "my_sequence")
    np.testing.assert_array_equal(K, TUM_INTRINSICS["freiburg1"])
    assert "using freiburg1" in caplog.text


def test_a_camera_yaml_names_the_camera_of_a_folder_and_of_a_bag_beside_it(tmp_path):
    from g3t_ros.io.cameras import CAMERA_FILE, load_camera_file, write_camera_file

    folder = tmp_path / "rgbd_dataset_freiburg1_desk"  # the file wins over the name
    folder.mkdir()
    camera = dataclasses.replace(CAMERAS["g3t_synth"], R_cam_imu=(0.0, 0.0, 0.1305, 0.9914))
    write_camera_file(folder / CAMERA_FILE, camera)
    for source in (folder, folder / "seq.bag"):
        got = camera_of_source(source)
        assert got.name == "g3t_synth" and got.R_cam_imu == camera.R_cam_imu and got.rolling_shutter_s == 0
        np.testing.assert_array_equal(got.K, camera.K)
    (folder / CAMERA_FILE).write_text("intrinsics: [1, 2, 3]\n")
    with pytest.raises(ValueError, match="intrinsics"):
        load_camera_file(folder / CAMERA_FILE)


def test_real_tum_rpy_frames(tum_rpy):
    tum = TumFolder.open(tum_rpy)
    assert len(tum) == 232 and sum(tum.skipped_lines.values()) == 0
    np.testing.assert_array_equal(tum.K, TUM_INTRINSICS["freiburg1"])
    np.testing.assert_array_equal(tum.distortion, CAMERAS["freiburg1"].distortion)
    frames = list(itertools.islice(tum.frames(), 3))
    first = frames[0]
    assert first.stamp_ns == 1305031229_528748000
    # pixels: colour PNG as RGB; depth PNG / 5000 with 0 -> NaN
    bgr = cv2.imread(str(tum_rpy / "rgb/1305031229.528748.png"))
    np.testing.assert_array_equal(first.rgb, bgr[..., ::-1])
    raw = cv2.imread(str(tum_rpy / "depth/1305031229.528784.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(np.isnan(first.depth), raw == 0)
    np.testing.assert_allclose(first.depth[raw > 0], raw[raw > 0] / 5000.0, rtol=1e-6)
    # accelerometer window, recomputed independently from the text file
    acc = np.loadtxt(tum_rpy / "accelerometer.txt")
    t0 = 1305031229.528748
    near = acc[np.abs(acc[:, 0] - t0) <= 0.05 + 1e-7, 1:]
    np.testing.assert_allclose(first.accel, near.mean(axis=0), rtol=1e-9)
    assert 9.0 < np.linalg.norm(first.accel) < 10.6  # gravity dominates the specific force
    # ground truth: proper rotation, close to the nearest mocap sample (100 Hz)
    gt = np.loadtxt(tum_rpy / "groundtruth.txt")
    nearest = gt[np.argmin(np.abs(gt[:, 0] - t0))]
    R = first.T_world_cam_gt[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.norm(first.T_world_cam_gt[:3, 3] - nearest[1:4]) < 0.01


def test_open_sequence_dispatches_folders(tmp_path, tum_rpy):
    assert source_kind(tum_rpy) == "tum"
    frame = next(open_sequence(tum_rpy, intrinsics="auto"))
    assert frame.depth is not None and frame.accel is not None
    with pytest.raises(SourceNotFoundError, match="neither a TUM folder"):
        open_sequence(tmp_path)
    with pytest.raises(SourceNotFoundError, match="not found"):
        open_sequence(tmp_path / "missing")
