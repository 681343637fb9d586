"""Closed-form tests of the rgbd backend's parts: unprojection, confidence, gravity fusion,
undistortion, dense alignment, rolling-shutter correction."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.backends import dense_align
from g3t_ros.backends.base import BackendError
from g3t_ros.backends.gravity_filter import STANDARD_GRAVITY, accel_of_frame, acceleration_from_positions, fuse_up
from g3t_ros.backends.rgbd_vo import FrameFeatures, PairMatch, angular_velocity, correct_rolling_shutter
from g3t_ros.backends.undistort import undistort_rgbd
from g3t_ros.backends.unproject import depth_confidence, depth_to_colour_size, kinect_sigma, unproject
from g3t_ros.features import mutual_nearest
from g3t_ros.frame import Frame
from g3t_ros.geometry import rotation_error_deg

K = np.array([[500.0, 0.0, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]])


def test_unproject_matches_pinhole_inverse():
    depth = np.full((480, 640), 2.0, dtype=np.float32)
    depth[100, 200] = 3.5
    points = unproject(depth, K)
    assert points.dtype == np.float32 and points.shape == (480, 640, 3)
    np.testing.assert_allclose(points[100, 200], [(200 - 320) / 500 * 3.5, (100 - 240) / 480 * 3.5, 3.5], rtol=1e-6)
    np.testing.assert_allclose(points[240, 320], [0.0, 0.0, 2.0])
    # re-projection gives the pixel back
    u = K[0, 0] * points[..., 0] / points[..., 2] + K[0, 2]
    np.testing.assert_allclose(u[7], np.arange(640), atol=1e-3)


def test_unproject_into_another_frame_keeps_invalid_pixels_at_zero():
    depth = np.full((48, 64), 1.5, dtype=np.float32)
    depth[5, 7] = 0.0
    depth[20, :] = 0.0
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.2, -0.4, 0.3]).as_matrix()
    T[:3, 3] = [0.5, -1.0, 2.0]
    K_small = np.array([[50.0, 0.0, 32.0], [0.0, 48.0, 24.0], [0.0, 0.0, 1.0]])
    out = np.full((48, 64, 3), np.nan, dtype=np.float32)
    points = unproject(depth, K_small, T, out=out)
    assert points is out
    v, u = np.mgrid[0:48, 0:64]
    cam = np.stack([(u - 32.0) / 50.0 * depth, (v - 24.0) / 48.0 * depth, depth], axis=-1)
    expected = np.where((depth > 0)[..., None], cam @ T[:3, :3].T + T[:3, 3], 0.0)
    np.testing.assert_allclose(points, expected, atol=1e-6)
    assert np.all(points[5, 7] == 0.0) and np.all(points[20] == 0.0)


def test_mutual_nearest_is_the_cross_checked_brute_force_matcher():
    rng = np.random.default_rng(3)
    src = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    dst = rng.integers(0, 256, (350, 32), dtype=np.uint8)
    dst[10], dst[11] = src[4], src[4]  # a tie: the first dst index wins
    dst[200] = src[7] ^ np.uint8(1)  # one bit off
    dst[300] = ~src[9]  # all 256 bits differ: the largest distance, never a wrap to 0
    i, j = mutual_nearest(src, dst)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(src, dst)
    np.testing.assert_array_equal(i, [m.queryIdx for m in matches])
    np.testing.assert_array_equal(j, [m.trainIdx for m in matches])
    pairs = dict(zip(i.tolist(), j.tolist()))
    assert pairs[4] == 10 and pairs[7] == 200 and 300 not in pairs.values()
    assert all(a.size == 0 for a in mutual_nearest(src[:0], dst))


def test_confidence_is_kinect_noise_model_and_zero_when_invalid():
    assert kinect_sigma(np.array(0.4)) == pytest.approx(0.0012)
    assert kinect_sigma(np.array(3.0)) == pytest.approx(0.0012 + 0.0019 * 2.6 ** 2)
    raw = np.array([[np.nan, np.inf, -np.inf, 0.0, -1.0, 0.2, 6.0, 0.5, 1.0, 2.0, 4.0]], dtype=np.float32)
    z, conf = depth_confidence(raw, min_depth=0.3, max_depth=5.0)
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(conf))
    np.testing.assert_array_equal(conf[0, :7], 0.0)
    np.testing.assert_array_equal(z[0, :7], 0.0)
    valid = conf[0, 7:]
    assert np.all(np.diff(valid) < 0), "confidence must decrease with depth"
    assert valid[1] == pytest.approx(0.0012 / (0.0012 + 0.0019 * 0.36))
    assert np.all(unproject(z, K)[0, :7] == 0.0)


def test_depth_is_resized_by_nearest_neighbour_or_rejected():
    small = np.arange(12, dtype=np.float32).reshape(3, 4)
    big = depth_to_colour_size(small, (6, 8))
    np.testing.assert_array_equal(big, np.repeat(np.repeat(small, 2, axis=0), 2, axis=1))
    assert depth_to_colour_size(small, (3, 4)) is small
    with pytest.raises(BackendError, match="aspect ratio"):
        depth_to_colour_size(small, (6, 6))


def test_accel_samples_far_from_one_g_are_down_weighted():
    good = np.tile([0.0, -STANDARD_GRAVITY, 0.0], (20, 1))
    shock = np.array([[15.0, -STANDARD_GRAVITY, 0.0]])
    frame = Frame(0, np.zeros((2, 2, 3), np.uint8), accel_samples=np.vstack([good, shock]))
    mean, weight = accel_of_frame(frame, norm_sigma=0.5)
    assert abs(mean[0]) < 1e-6  # the 17.9 m/s^2 sample has weight ~exp(-270)
    assert weight == pytest.approx(20 / 21, rel=1e-6)
    assert accel_of_frame(Frame(0, np.zeros((2, 2, 3), np.uint8)), norm_sigma=0.5) is None


def _moving_camera(n=25, noise_deg=0.0, seed=0):
    """Cameras rotating fast while accelerating; their exact specific force, poses, stamps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    up_ref = np.array([0.1, -0.98, 0.15])
    up_ref /= np.linalg.norm(up_ref)
    R_ref_cam = Rotation.from_rotvec(np.outer(t, [0.6, 0.3, 1.2])).as_matrix()  # ~80 deg/s
    a_ref = np.array([0.4, 0.0, -0.3])  # constant acceleration, m/s^2
    T_ref_cam = np.tile(np.eye(4), (n, 1, 1))
    T_ref_cam[:, :3, :3] = R_ref_cam
    T_ref_cam[:, :3, 3] = 0.5 * np.outer(t ** 2, a_ref)
    force_ref = STANDARD_GRAVITY * up_ref + a_ref
    force_cam = np.einsum("nji,j->ni", R_ref_cam, force_ref)
    if noise_deg:
        tilt = Rotation.from_rotvec(rng.normal(scale=np.radians(noise_deg), size=(n, 3))).as_matrix()
        force_cam = np.einsum("nij,nj->ni", tilt, force_cam)
    up_cam = np.einsum("nji,j->ni", R_ref_cam, up_ref)
    return force_cam, T_ref_cam, t, up_cam


def test_fusion_removes_rotation_and_acceleration():
    force_cam, T_ref_cam, t, up_true = _moving_camera()
    raw = force_cam / np.linalg.norm(force_cam, axis=1, keepdims=True)
    raw_err = np.degrees(np.arccos(np.clip(np.sum(raw * up_true, axis=1), -1, 1)))
    assert raw_err.mean() > 2.0  # the acceleration tilts every raw reading
    fused, chunk_up_ref = fuse_up(force_cam, np.ones(len(t)), t, T_ref_cam, window_s=1.0, accel_window_s=1.0)
    err = np.degrees(np.arccos(np.clip(np.sum(fused * up_true, axis=1), -1, 1)))
    assert err.max() < 0.05
    assert _angle_deg(chunk_up_ref, T_ref_cam[0, :3, :3] @ up_true[0]) < 0.05


def test_fusion_averages_noise_and_reports_unknown_gravity():
    force_cam, T_ref_cam, t, up_true = _moving_camera(noise_deg=2.0, seed=3)
    raw = force_cam / np.linalg.norm(force_cam, axis=1, keepdims=True)
    raw_err = np.degrees(np.arccos(np.clip(np.sum(raw * up_true, axis=1), -1, 1)))
    fused, chunk_up_ref = fuse_up(force_cam, np.ones(len(t)), t, T_ref_cam, window_s=1.0, accel_window_s=1.0)
    err = np.degrees(np.arccos(np.clip(np.sum(fused * up_true, axis=1), -1, 1)))
    assert err.mean() < 0.4 * raw_err.mean()
    # the chunk's estimate averages every frame's reading: better than the frames' own
    assert _angle_deg(chunk_up_ref, T_ref_cam[0, :3, :3] @ up_true[0]) < err.mean()
    assert fuse_up(force_cam, np.zeros(len(t)), t, T_ref_cam, window_s=1.0, accel_window_s=1.0) is None


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_acceleration_prior_keeps_short_fits_near_zero():
    t = np.array([0.0, 0.1, 0.2])
    noisy = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.0, 0, 0]])  # 1 cm jitter: 2 m/s^2 if fitted exactly
    assert np.abs(acceleration_from_positions(noisy, t, 1.0)).max() < 0.3
    t = np.arange(30) * 0.1
    exact = 0.5 * np.outer(t ** 2, [0.3, -0.2, 0.1])
    np.testing.assert_allclose(acceleration_from_positions(exact, t, 1.0), np.tile([0.3, -0.2, 0.1], (30, 1)),
                               atol=2e-3)


def test_undistortion_puts_distorted_points_where_the_pinhole_model_does():
    """Dots drawn where OpenCV's plumb-bob model puts known rays land, after undistortion, where
    K alone puts them; the depth follows the same map."""
    D = np.array([0.2624, -0.9531, -0.0054, 0.0026, 1.1633])  # TUM freiburg1
    rays = np.array([[x, y, 1.0] for x in (-0.45, -0.2, 0.0, 0.25, 0.45) for y in (-0.35, 0.0, 0.3)])
    distorted = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.full((480, 640), np.nan, np.float32)
    for (u, v), z in zip(distorted, np.linspace(1.0, 3.0, len(rays))):
        cv2.circle(rgb, (int(round(u)), int(round(v))), 4, (255, 255, 255), -1)
        depth[int(round(v)) - 3:int(round(v)) + 4, int(round(u)) - 3:int(round(u)) + 4] = z
    rgb_u, depth_u = undistort_rgbd(rgb, depth, K, D)
    pinhole = rays[:, :2] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    for (u, v), z in zip(pinhole, np.linspace(1.0, 3.0, len(rays))):
        patch = rgb_u[int(v) - 12:int(v) + 13, int(u) - 12:int(u) + 13, 0].astype(float)
        ys, xs = np.nonzero(patch > 128)
        assert xs.size > 10
        assert abs(xs.mean() + int(u) - 12 - u) < 1.0 and abs(ys.mean() + int(v) - 12 - v) < 1.0
        assert depth_u[int(round(v)), int(round(u))] == pytest.approx(z)
    assert undistort_rgbd(rgb, depth, K, None)[0] is rgb  # no distortion: the very same arrays
    assert undistort_rgbd(rgb, depth, K, np.zeros(5))[1] is depth


@pytest.fixture(scope="module")
def synthetic_pair():
    from g3t_ros.synth import SynthConfig, render_sequence

    seq = render_sequence(SynthConfig(frames=3, fps=10.0, width=320, height=240, seed=2))
    return seq[0], seq[2]


def test_dense_alignment_recovers_the_exact_relative_pose(synthetic_pair):
    """Two exactly rendered frames 0.2 s apart (320x240): from a start 1.5 cm and 1.5 deg off, the
    dense alignment lands on the true pose within 0.5 mm and 0.01 deg (0.18 mm and 0.004 deg
    measured: the renderer's texture sampling is the limit at this size)."""
    src, dst = synthetic_pair
    T_true = np.linalg.inv(dst.T_world_cam_gt) @ src.T_world_cam_gt  # x_dst = T x_src
    frames = [dense_align.prepare_frame(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), np.nan_to_num(f.depth), f.K,
                                        levels=(1, 0)) for f in (src, dst)]
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_rotvec([0.02, -0.015, 0.01]).as_matrix()
    offset[:3, 3] = [0.01, -0.008, 0.008]
    result = dense_align.align(frames[0], frames[1], offset @ T_true, iterations=(8, 6))
    E = np.linalg.inv(T_true) @ result.T_dst_src
    assert np.linalg.norm(E[:3, 3]) < 5e-4
    assert rotation_error_deg(E[:3, :3][None], np.eye(3)[None])[0] < 0.01
    assert result.inliers > 0.8 * result.points
    # no overlap at all: no answer rather than a wrong one
    far = np.eye(4)
    far[:3, 3] = [0.0, 0.0, -50.0]
    assert dense_align.align(frames[0], frames[1], far) is None


def test_angular_velocity_of_constant_rotation_and_loop_split():
    omega = np.array([0.3, -1.2, 0.5])  # rad/s, camera frame
    t = np.arange(6) * 0.1
    R = Rotation.from_rotvec(np.outer(t, omega)).as_matrix()
    np.testing.assert_allclose(angular_velocity(R, t), np.tile(omega, (6, 1)), atol=1e-9)
    R_loop = R.copy()
    R_loop[3:] = Rotation.from_rotvec([0.0, 2.0, 0.0]).as_matrix() @ R[3:]  # second run elsewhere
    t_loop = t.copy()
    t_loop[3:] += 100.0
    np.testing.assert_allclose(angular_velocity(R_loop, t_loop, split=3)[[2, 3]], np.tile(omega, (2, 1)), atol=1e-9)


def _rolling_shutter_view(X_mid, omega, readout, height, n_iter=20):
    """Observed (row-time) coordinates of mid-exposure points X_mid: fixed point of X = exp(-omega dt(X)) X_mid."""
    X = X_mid.copy()
    for _ in range(n_iter):
        dt = ((K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]) - height / 2) / height * readout
        X = np.einsum("nij,nj->ni", Rotation.from_rotvec(-dt[:, None] * omega).as_matrix(), X_mid)
    return X


def test_rolling_shutter_correction_recovers_exact_pose():
    rng = np.random.default_rng(4)
    X_src_mid = np.column_stack([rng.uniform(-1, 1, 300), rng.uniform(-0.8, 0.8, 300), rng.uniform(1.5, 4.0, 300)])
    R_true, t_true = Rotation.from_rotvec([0.02, 0.15, 0.3]).as_matrix(), np.array([0.05, 0.02, -0.03])
    omega_src, omega_dst = np.array([0.2, 1.0, 1.5]), np.array([0.3, 0.8, 1.7])  # ~100 deg/s
    X_src_obs = _rolling_shutter_view(X_src_mid, omega_src, 0.03, 480)
    x_dst_obs = _rolling_shutter_view(X_src_mid @ R_true.T + t_true, omega_dst, 0.03, 480)
    uv = np.column_stack([K[0, 0] * x_dst_obs[:, 0] / x_dst_obs[:, 2] + K[0, 2],
                          K[1, 1] * x_dst_obs[:, 1] / x_dst_obs[:, 2] + K[1, 2]])
    ok, rvec, tvec = cv2.solvePnP(X_src_obs, uv, K, None)  # global-shutter estimate: biased
    T_gs = np.eye(4)
    T_gs[:3, :3], T_gs[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    assert rotation_error_deg(T_gs[:3, :3], R_true) > 0.2
    match = PairMatch(T_gs, X_src_obs, uv, 300, np.arange(300), np.arange(300))
    src, dst = _pair_features(X_src_obs, uv)
    resolved = correct_rolling_shutter(match, src, dst, K, omega_src, omega_dst, 0.03, 480, **_PNP)
    T = resolved.T_dst_src
    assert rotation_error_deg(T[:3, :3], R_true) < 1e-3
    np.testing.assert_allclose(T[:3, 3], t_true, atol=1e-5)
    assert resolved.n_inliers == 300


_PNP = {"min_inliers": 30, "ransac_px": 3.0, "ransac_iters": 100}


def _pair_features(X_src: np.ndarray, uv_dst: np.ndarray) -> tuple[FrameFeatures, FrameFeatures]:
    """src features with points ``X_src`` and dst features at ``uv_dst``, keypoint i of one
    matching keypoint i of the other."""
    n = len(X_src)
    desc = np.zeros((n, 32), np.uint8)
    src = FrameFeatures(_project(X_src), desc, X_src.astype(np.float32), np.ones(n, dtype=bool))
    dst = FrameFeatures(uv_dst.astype(np.float32), desc, np.zeros((n, 3), np.float32), np.zeros(n, dtype=bool))
    return src, dst


def _project(X: np.ndarray) -> np.ndarray:
    return np.column_stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]])


def test_the_rolling_shutter_solve_finds_the_consensus_a_wrong_first_pose_missed():
    """A first registration that settled on a wrong consensus (60 matches that agree on a pose
    10 cm and 5 deg off: what a global-shutter RANSAC can settle on in a fast turn) is solved
    afresh from all the pair's matches (240 right, 60 wrong); LM from its own inliers alone stays
    in the wrong pose."""
    rng = np.random.default_rng(7)
    X_mid = np.column_stack([rng.uniform(-1, 1, 300), rng.uniform(-0.8, 0.8, 300), rng.uniform(1.5, 4.0, 300)])
    R_true, t_true = Rotation.from_rotvec([0.02, 0.15, 0.3]).as_matrix(), np.array([0.05, 0.02, -0.03])
    omega_src, omega_dst = np.array([0.2, 1.0, 1.5]), np.array([0.3, 0.8, 1.7])
    T_wrong = np.eye(4)
    T_wrong[:3, :3] = Rotation.from_rotvec([0.02, 0.15 + np.radians(5), 0.3]).as_matrix()
    T_wrong[:3, 3] = t_true + [0.1, 0.0, 0.0]
    X_src_obs = _rolling_shutter_view(X_mid, omega_src, 0.03, 480)
    uv = _project(_rolling_shutter_view(X_mid @ R_true.T + t_true, omega_dst, 0.03, 480))
    uv[:60] = _project(_rolling_shutter_view(X_mid[:60] @ T_wrong[:3, :3].T + T_wrong[:3, 3], omega_dst, 0.03, 480))
    band = np.arange(60)
    wrong = PairMatch(T_wrong, X_src_obs[band], uv[band], band.size, band, band,
                      candidates=(np.arange(300), np.arange(300)))
    src, dst = _pair_features(X_src_obs, uv)
    resolved = correct_rolling_shutter(wrong, src, dst, K, omega_src, omega_dst, 0.03, 480, **_PNP)
    assert rotation_error_deg(resolved.T_dst_src[:3, :3], R_true) < 1e-3
    np.testing.assert_allclose(resolved.T_dst_src[:3, 3], t_true, atol=1e-4)
    assert set(resolved.src_idx.tolist()) == set(range(60, 300))
    alone = correct_rolling_shutter(dataclasses.replace(wrong, candidates=None), src, dst, K, omega_src, omega_dst,
                                    0.03, 480, **_PNP)
    assert np.linalg.norm(alone.T_dst_src[:3, 3] - t_true) > 0.05  # its own inliers cannot get it out
