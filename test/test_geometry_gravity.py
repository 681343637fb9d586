"""Gravity: up vector from accelerometers, camera-to-gravity rotation, real TUM freiburg1_rpy check."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import (
    DegenerateInputError,
    GeometryError,
    NonFiniteInputError,
    R_grav_cam_from_down,
    R_grav_cam_from_up,
    ShapeMismatchError,
    roll_pitch_of,
    rot_y,
    rotation_error_deg,
    up_from_accel,
)
from g3t_ros.io.trajectory import interpolate_poses, read_tum_trajectory, seconds_to_ns


def R_x(a):
    return Rotation.from_rotvec([a, 0, 0]).as_matrix()


def R_z(b):
    return Rotation.from_rotvec([0, 0, b]).as_matrix()


def test_level_camera_has_identity_camera_to_gravity_rotation():
    np.testing.assert_allclose(R_grav_cam_from_up([0.0, -1.0, 0.0]), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(R_grav_cam_from_down([0.0, 2.0, 0.0]), np.eye(3), atol=1e-15)


def test_camera_to_gravity_rotation_is_roll_and_pitch_only():
    rng = np.random.default_rng(30)
    for _ in range(100):
        pitch, roll, yaw = rng.uniform(-1.4, 1.4), rng.uniform(-3.0, 3.0), rng.uniform(-3, 3)
        R_grav_cam = R_x(pitch) @ R_z(roll)
        # a camera with that attitude (any heading) sees "down" = R_cam_grav @ (0, 1, 0)
        down_cam = (rot_y(yaw) @ R_grav_cam).T @ np.array([0.0, 1.0, 0.0])
        R = R_grav_cam_from_down(down_cam)
        np.testing.assert_allclose(R, R_grav_cam, atol=1e-12)
        np.testing.assert_allclose(R @ down_cam, [0, 1, 0], atol=1e-12)
        assert R[0, 2] == pytest.approx(0.0, abs=1e-15)          # camera z stays in G's y-z plane
        assert roll_pitch_of(R) == pytest.approx((roll, pitch), abs=1e-12)
        np.testing.assert_allclose(R_grav_cam_from_up(-down_cam), R, atol=1e-15)


def test_up_from_accel_tum_mapping_and_extra_rotation():
    np.testing.assert_allclose(up_from_accel([1.0, 2.0, 2.0]), [-1 / 3, -2 / 3, 2 / 3], atol=1e-15)
    samples = np.array([[0.0, 9.0, 0.0], [0.0, 11.0, 0.0], [np.nan, 0.0, 0.0]])   # NaN row skipped
    np.testing.assert_allclose(up_from_accel(samples), [0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(up_from_accel([0, 0, 5.0], axes=np.eye(3), R_cam_imu=R_x(math.pi / 2)), [0, -1, 0],
                               atol=1e-15)
    with pytest.raises(NonFiniteInputError):
        up_from_accel([np.nan, 0, 0])
    with pytest.raises(DegenerateInputError):
        up_from_accel([0.0, 0.0, 0.0])
    with pytest.raises(ShapeMismatchError):
        up_from_accel([1.0, 2.0])
    with pytest.raises(GeometryError):
        up_from_accel([0.0, 9.8, 0.0], axes="nope")


def test_rotation_error_is_the_geodesic_angle():
    R = Rotation.random(random_state=31).as_matrix()
    delta = Rotation.from_rotvec(np.radians(7.5) * np.array([0.6, 0.0, 0.8])).as_matrix()
    assert rotation_error_deg(delta @ R, R) == pytest.approx(7.5, abs=1e-9)
    assert rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
    assert rotation_error_deg(rot_y(math.pi), np.eye(3)) == pytest.approx(180.0)


def _accel_vs_ground_truth(folder, axes, R_cam_imu=None):
    """Per RGB frame: camera-to-gravity rotation from the +-50 ms accelerometer window vs ground truth.

    Returns (errors in degrees, accelerometer up vectors (n, 3) in camera axes, ground-truth up vectors)."""
    accel = np.loadtxt(folder / "accelerometer.txt", comments="#")
    accel_ns = np.array([seconds_to_ns(f"{t:.6f}") for t in accel[:, 0]])
    frame_ns = np.array([seconds_to_ns(line.split()[0]) for line in (folder / "rgb.txt").read_text().splitlines()
                         if line.strip() and not line.startswith("#")])
    T_world_cam, valid = interpolate_poses(read_tum_trajectory(folder / "groundtruth.txt"), frame_ns)
    errors, ups_acc, ups_gt = [], [], []
    for stamp, T, ok in zip(frame_ns, T_world_cam, valid):
        window = np.abs(accel_ns - stamp) <= 50_000_000
        if not ok or not window.any():
            continue
        up_gt = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])           # mocap world is z-up
        up_acc = up_from_accel(accel[window, 1:], axes=axes, R_cam_imu=R_cam_imu)
        errors.append(rotation_error_deg(R_grav_cam_from_up(up_acc), R_grav_cam_from_up(up_gt)))
        ups_acc.append(up_acc)
        ups_gt.append(up_gt)
    return np.array(errors), np.array(ups_acc), np.array(ups_gt)


def test_tum_rpy_accelerometer_gravity_matches_ground_truth(tum_rpy):
    errors, ups_acc, ups_gt = _accel_vs_ground_truth(tum_rpy, "tum")
    assert errors.size > 200
    # a fixed sensor-to-camera rotation fitted on the first half (Wahba), evaluated on the second half
    half = errors.size // 2
    R_cam_imu = Rotation.align_vectors(ups_gt[:half], ups_acc[:half])[0].as_matrix()
    calibrated = _accel_vs_ground_truth(tum_rpy, "tum", R_cam_imu=R_cam_imu)[0]
    for name, e in (("uncalibrated", errors), ("calibrated, 2nd half", calibrated[half:])):
        print(f"\nTUM fr1/rpy accelerometer R_grav_cam vs ground truth, {name}, {e.size} frames: mean "
              f"{e.mean():.2f} deg, median {np.median(e):.2f}, p90 {np.percentile(e, 90):.2f}, "
              f"max {e.max():.2f}, R_acc@5 {100 * np.mean(e < 5):.0f} %", end="")
    assert errors.mean() < 6.0 and np.median(errors) < 6.0
    assert calibrated[half:].mean() < errors[half:].mean()
    wrong_axes = _accel_vs_ground_truth(tum_rpy, np.eye(3))[0]     # raw accelerometer axes as camera axes
    assert wrong_axes.mean() > 3 * errors.mean()
