"""Chunk bundle adjustment (g3t_ros.backends.bundle): landmark linking on hand-made match graphs,
and the adjustment on synthetic scenes with exact ground truth."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.backends.bundle import adjust, link_tracks
from g3t_ros.backends.rgbd_vo import FrameFeatures, correct_rolling_shutter, features_at_mid_exposure, match_pair
from g3t_ros.geometry import rotation_error_deg

K = np.array([[520.0, 0.0, 320.0], [0.0, 520.0, 240.0], [0.0, 0.0, 1.0]])


def test_tracks_follow_the_first_match_and_never_hold_two_keypoints_of_one_frame():
    # frame 0 kp 0 ~ frame 1 kp 2 ~ frame 2 kp 1: one landmark of three views;
    # frame 0 kp 1 ~ frame 1 kp 0 ~ frame 2 kp 0, and a wrong match frame 1 kp 1 ~ frame 2 kp 0:
    # frame 2 kp 0 stays with the first landmark, frame 1 kp 1 starts one that no frame shares;
    # frame 0 kp 2 ~ frame 2 kp 2: two views
    matches = [(0, 1, np.array([0, 1]), np.array([2, 0])), (1, 2, np.array([2, 0, 1]), np.array([1, 0, 0])),
               (0, 2, np.array([2]), np.array([2]))]
    tracks = link_tracks([3, 3, 3], matches)
    seen = {(int(f), int(k)): int(lm) for f, k, lm in zip(tracks.frame, tracks.keypoint, tracks.landmark)}
    assert tracks.n_landmarks == 3 and len(seen) == 8 and (1, 1) not in seen
    assert seen[(0, 0)] == seen[(1, 2)] == seen[(2, 1)]
    assert seen[(0, 1)] == seen[(1, 0)] == seen[(2, 0)]
    assert seen[(0, 2)] == seen[(2, 2)] != seen[(0, 0)] != seen[(0, 1)]
    # a landmark already seen in frame 2 does not take a second keypoint there
    again = link_tracks([3, 3, 3], matches + [(0, 2, np.array([0]), np.array([2]))])
    assert sorted(zip(again.frame, again.keypoint)) == sorted(seen)
    three_views = link_tracks([3, 3, 3], matches, min_views=3)
    assert three_views.n_landmarks == 2 and len(three_views.frame) == 6
    assert link_tracks([3, 3], []).n_landmarks == 0


def _scene(rng, n_frames=6, n_points=400):
    """Points in front of a camera that turns and moves a little; (T_c0_cam (N, 4, 4), points in c0)."""
    points = np.column_stack([rng.uniform(-1.5, 1.5, n_points), rng.uniform(-1.0, 1.0, n_points),
                              rng.uniform(1.5, 4.0, n_points)])
    T = np.tile(np.eye(4), (n_frames, 1, 1))
    for k in range(1, n_frames):
        T[k, :3, :3] = Rotation.from_rotvec([0.02 * k, -0.03 * k, 0.01 * k]).as_matrix()
        T[k, :3, 3] = [0.02 * k, -0.01 * k, 0.015 * k]
    return T, points


def _features(T_c0_cam, points, rng, pixel_noise=0.0, depth_noise=0.0, without_depth=0.0):
    """Every point seen by every frame (keypoint index = point index), with optional noise and a
    fraction of keypoints without a depth reading."""
    out = []
    for T in T_c0_cam:
        x = (points - T[:3, 3]) @ T[:3, :3]
        uv = K[:2, :2] @ (x[:, :2] / x[:, 2:]).T + K[:2, 2:3]
        uv = uv.T + rng.normal(0.0, pixel_noise, (len(x), 2))
        z = x[:, 2] + rng.normal(0.0, depth_noise, len(x))
        rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(x))])
        has_depth = rng.uniform(size=len(x)) >= without_depth
        xyz = np.where(has_depth[:, None], rays * z[:, None], 0.0)
        out.append(FrameFeatures(uv.astype(np.float32), np.zeros((len(x), 32), np.uint8), xyz.astype(np.float32),
                                 has_depth))
    return out


def _all_pairs(features, window):
    idx = np.arange(features[0].count)
    return [(i, k, idx, idx) for k in range(len(features)) for i in range(max(0, k - window), k)]


def _perturbed(T_c0_cam, rng, angle_rad=0.01, shift_m=0.02):
    T = T_c0_cam.copy()
    for k in range(1, len(T)):
        T[k, :3, :3] = Rotation.from_rotvec(rng.normal(0, angle_rad, 3)).as_matrix() @ T[k, :3, :3]
        T[k, :3, 3] += rng.normal(0, shift_m, 3)
    return T


def _errors(T_est, T_true):
    return (max(rotation_error_deg(a[:3, :3], b[:3, :3]) for a, b in zip(T_est, T_true)),
            float(np.abs(T_est[:, :3, 3] - T_true[:, :3, 3]).max()))


def test_exact_observations_recover_the_true_poses_from_perturbed_ones():
    rng = np.random.default_rng(0)
    T_true, points = _scene(rng)
    features = _features(T_true, points, rng, without_depth=0.2)  # some projection-only observations
    T_init = _perturbed(T_true, rng)
    result = adjust(features, _Ks(features), T_init, link_tracks([f.count for f in features], _all_pairs(features, 2)),
                    iterations=10)
    assert result.landmarks == len(points) and result.observations == len(points) * len(T_true)
    angle, shift = _errors(result.T_c0_cam, T_true)
    assert angle < 1e-4 and shift < 1e-6
    assert result.error_after < 1e-6 * result.error_before
    np.testing.assert_allclose(result.T_c0_cam[0], T_init[0], atol=1e-9)  # the gauge: the first camera stays


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_pixels_are_averaged_over_the_frames(seed):
    """12 frames with 0.5 px of pixel noise and exact depth: the adjusted poses are at least twice
    as close to the truth as the chained frame-to-frame PnP poses the adjustment starts from
    (0.22 against 0.95 mm RMSE measured, seed 1)."""
    rng = np.random.default_rng(seed)
    T_true, points = _scene(rng, n_frames=12)
    features = _with_descriptors_all(_features(T_true, points, rng, pixel_noise=0.5), rng)
    T_chain = _chain_from_pairs(features)
    result = adjust(features, _Ks(features), T_chain, link_tracks([f.count for f in features], _all_pairs(features, 3)),
                    pixel_sigma=0.5, depth_noise_per_m=1e-4)
    assert _position_rmse(result.T_c0_cam, T_true) < 0.5 * _position_rmse(T_chain, T_true)


def test_wrong_matches_are_outvoted():
    """5 % of the links join keypoints of different points: the landmarks stay, and the robust
    cost keeps the adjusted poses within 20 % of the error without them (0.56 against 0.69 mm
    measured), closer than the chained poses."""
    rng = np.random.default_rng(3)
    T_true, points = _scene(rng, n_frames=8)
    features = _with_descriptors_all(_features(T_true, points, rng, pixel_noise=0.5), rng)
    T_chain = _chain_from_pairs(features)
    pairs = _all_pairs(features, 2)
    clean = adjust(features, _Ks(features), T_chain, link_tracks([f.count for f in features], pairs), pixel_sigma=0.5,
                   depth_noise_per_m=1e-3)
    wrong = [(i, k, a, np.where(rng.uniform(size=a.size) < 0.05, rng.permutation(b), b)) for i, k, a, b in pairs]
    noisy = adjust(features, _Ks(features), T_chain, link_tracks([f.count for f in features], wrong), pixel_sigma=0.5,
                   depth_noise_per_m=1e-3, iterations=20)
    assert noisy.landmarks >= 0.95 * clean.landmarks
    assert _position_rmse(noisy.T_c0_cam, T_true) < min(1.2 * _position_rmse(clean.T_c0_cam, T_true),
                                                        _position_rmse(T_chain, T_true))


def _Ks(features):
    return np.tile(K, (len(features), 1, 1))


def _position_rmse(T_a, T_b):
    return float(np.sqrt(np.mean(np.sum((T_a[:, :3, 3] - T_b[:, :3, 3]) ** 2, axis=1))))


def _with_descriptors_all(features, rng):
    """The frames' keypoints with one random descriptor per scene point, so that PnP matches them."""
    desc = rng.integers(0, 256, (features[0].count, 32), dtype=np.uint8)
    return [FrameFeatures(f.uv, desc, f.xyz, f.has_depth) for f in features]


def _chain_from_pairs(features):
    """Frame-to-frame PnP chained, as the tracking starts the adjustment."""
    T = np.tile(np.eye(4), (len(features), 1, 1))
    for k in range(1, len(features)):
        match, _ = match_pair(features[k - 1], features[k], K, min_inliers=30, ransac_px=3.0, ransac_iters=100)
        T[k] = T[k - 1] @ np.linalg.inv(match.T_dst_src)
    return T


def test_features_at_mid_exposure_agree_with_the_rolling_shutter_resolve():
    """Moving the keypoints of both frames to mid-exposure and solving PnP on them gives the pose
    that correct_rolling_shutter gives."""
    rng = np.random.default_rng(2)
    T_true, points = _scene(rng, n_frames=2)
    src, dst = _features(T_true, points, rng)
    omega_src, omega_dst = np.array([0.2, 1.0, 1.5]), np.array([0.3, 0.8, 1.7])
    src, dst = _with_descriptors_all([src, dst], rng)
    match, _ = match_pair(src, dst, K, min_inliers=30, ransac_px=3.0, ransac_iters=100)
    resolved = correct_rolling_shutter(match, src, dst, K, omega_src, omega_dst, 0.03, 480, min_inliers=30,
                                       ransac_px=3.0, ransac_iters=100)
    src_mid = features_at_mid_exposure(src, K, omega_src, 0.03, 480)
    dst_mid = features_at_mid_exposure(dst, K, omega_dst, 0.03, 480)
    np.testing.assert_allclose(src_mid.xyz[resolved.src_idx], resolved.X_src, atol=1e-5)
    np.testing.assert_allclose(dst_mid.uv[resolved.dst_idx], resolved.uv_dst, atol=1e-3)
    assert np.array_equal(dst_mid.has_depth, dst.has_depth)


def test_a_frame_with_too_few_observations_is_held_where_the_tracking_put_it():
    """A frame that keeps only a handful of observations is held at its given pose (the damping
    would let it drift); the others are adjusted."""
    rng = np.random.default_rng(4)
    T_true, points = _scene(rng, n_frames=6)
    features = _with_descriptors_all(_features(T_true, points, rng, pixel_noise=0.5), rng)
    T_init = _perturbed(T_true, rng, angle_rad=0.002, shift_m=0.005)
    few = np.arange(5)  # frame 5 sees 5 of the points
    pairs = [(i, k, a, b) if k != 5 else (i, k, a[few], b[few]) for i, k, a, b in _all_pairs(features, 2)]
    result = adjust(features, _Ks(features), T_init, link_tracks([f.count for f in features], pairs),
                    pixel_sigma=0.5, depth_noise_per_m=1e-3)
    assert result.held == 1
    np.testing.assert_allclose(result.T_c0_cam[5], T_init[5], atol=1e-6)
    assert _position_rmse(result.T_c0_cam[1:5], T_true[1:5]) < 0.2 * _position_rmse(T_init[1:5], T_true[1:5])
