"""Trajectory metrics and alignment against closed-form answers."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.eval.align import align_trajectories, apply_similarity
from g3t_ros.eval.metrics import (
    EvalError,
    associate,
    compare_trajectories,
    evaluate_trajectories,
    rotation_accuracy,
    rotation_error_deg,
)
from g3t_ros.io.trajectory import Trajectory


def random_trajectory(n=200, seed=0) -> Trajectory:
    """A smooth, non-planar camera path at 30 Hz with varying orientation."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n)
    p = np.stack([2 * np.cos(t), 1.5 * np.sin(2 * t), 0.4 * np.sin(3 * t) + 1.0], axis=1)
    p += rng.normal(0, 0.01, p.shape)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.5, (n, 3))).as_matrix()
    T[:, :3, 3] = p
    stamps = 1_000_000_000_000 + np.arange(n, dtype=np.int64) * 33_333_333
    return Trajectory(stamps, T)


def transformed(traj: Trajectory, s: float, R: np.ndarray, t) -> Trajectory:
    """est = S(gt): positions s R p + t, orientations R R_gt."""
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = s * R, t
    return Trajectory(traj.stamps_ns.copy(), apply_similarity(S, traj.T_world_cam))


def rot_z(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_sim3_alignment_undoes_a_known_similarity():
    gt = random_trajectory()
    R = Rotation.from_euler("xyz", [25, -40, 110], degrees=True).as_matrix()
    est = transformed(gt, 3.5, R, [4.0, -2.0, 7.0])
    result = evaluate_trajectories(est, gt, align="sim3")
    assert result["APE_t"] < 1e-9 and result["APE_R"] < 1e-6 and result["delta_y"] < 1e-9
    assert result["scale"] == pytest.approx(1 / 3.5, rel=1e-12)
    assert result["pairs"] == len(gt) and result["align"] == "sim3"
    S = np.array(result["S_gt_est"])
    np.testing.assert_allclose(S[:3, :3], R.T / 3.5, atol=1e-12)


def test_se3_alignment_keeps_scale_and_undoes_a_rigid_motion():
    gt = random_trajectory()
    rigid = transformed(gt, 1.0, rot_z(70), [1.0, 2.0, 3.0])
    assert evaluate_trajectories(rigid, gt, align="se3")["APE_t"] < 1e-9
    scaled = transformed(gt, 2.0, np.eye(3), [0, 0, 0])
    result = evaluate_trajectories(scaled, gt, align="se3")
    assert result["scale"] == pytest.approx(1.0, abs=1e-12)
    # centroids coincide after se3, so the error is the centred spread: rms(|p_c|) * (2 - 1)
    p_c = gt.T_world_cam[:, :3, 3] - gt.T_world_cam[:, :3, 3].mean(axis=0)
    assert result["APE_t"] == pytest.approx(np.sqrt(np.mean(np.sum(p_c**2, axis=1))), rel=1e-9)


def orthogonal_noise(P: np.ndarray, rms: float, seed=1) -> np.ndarray:
    """Noise (N, 3) with the given rms norm, zero mean and no correlation with the positions P."""
    rng = np.random.default_rng(seed)
    basis = np.column_stack([np.ones(len(P)), P - P.mean(axis=0)])
    Q, _ = np.linalg.qr(basis)
    n = rng.normal(size=P.shape)
    n -= Q @ (Q.T @ n)
    return n * rms / np.sqrt(np.mean(np.sum(n**2, axis=1)))


def test_noise_of_known_rms_gives_that_rms():
    gt = random_trajectory()
    P = gt.T_world_cam[:, :3, 3]
    noise = orthogonal_noise(P, 0.05)
    est = Trajectory(gt.stamps_ns, gt.T_world_cam.copy())
    est.T_world_cam[:, :3, 3] += noise
    for mode in ("none", "se3"):  # the noise is uncorrelated with P, so se3's optimum is identity
        assert evaluate_trajectories(est, gt, align=mode)["APE_t"] == pytest.approx(0.05, rel=1e-9)
    # sim3 shrinks towards the centroid: c = var(P) / (var(P) + rms^2), error^2 = (c-1)^2 var + c^2 rms^2
    var = np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))
    c = var / (var + 0.05**2)
    result = evaluate_trajectories(est, gt, align="sim3")
    assert result["scale"] == pytest.approx(c, rel=1e-9)
    assert result["APE_t"] == pytest.approx(np.sqrt((c - 1) ** 2 * var + c**2 * 0.05**2), rel=1e-9)


def test_ape_rotation_is_rms_of_known_angles():
    gt = random_trajectory(n=4)
    angles = np.array([1.0, 2.0, 3.0, 10.0])
    axes = np.random.default_rng(3).normal(size=(4, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    est = Trajectory(gt.stamps_ns, gt.T_world_cam.copy())
    R_err = Rotation.from_rotvec(np.radians(angles)[:, None] * axes).as_matrix()
    est.T_world_cam[:, :3, :3] = R_err @ gt.T_world_cam[:, :3, :3]
    result = evaluate_trajectories(est, gt, align="sim3")  # positions are exact: alignment is identity
    assert result["APE_t"] < 1e-9
    assert result["APE_R"] == pytest.approx(np.sqrt(np.mean(angles**2)), rel=1e-9)


def test_simy3_recovers_yaw_translation_scale_exactly():
    gt = random_trajectory()
    est = transformed(gt, 0.25, rot_z(-123.0), [3.0, 1.0, -0.5])
    result = evaluate_trajectories(est, gt, align="simy3")
    assert result["APE_t"] < 1e-9 and result["APE_R"] < 1e-6
    assert result["scale"] == pytest.approx(4.0, rel=1e-12)
    # about the y axis as well (the gravity frame's vertical)
    R_y = Rotation.from_euler("y", 77, degrees=True).as_matrix()
    est_y = transformed(gt, 2.0, R_y, [0.0, 5.0, 1.0])
    assert evaluate_trajectories(est_y, gt, align="simy3", vertical_axis="y")["APE_t"] < 1e-9
    assert evaluate_trajectories(est_y, gt, align="simy3", vertical_axis="z")["APE_t"] > 0.1


def test_simy3_cannot_undo_a_roll():
    gt = random_trajectory()
    roll = Rotation.from_euler("x", 10, degrees=True).as_matrix()
    est = transformed(gt, 1.0, roll, [0, 0, 0])
    assert evaluate_trajectories(est, gt, align="sim3")["APE_t"] < 1e-9
    result = evaluate_trajectories(est, gt, align="simy3")
    assert result["APE_t"] > 0.05 and result["delta_y"] > 0.01
    S = np.array(result["S_gt_est"])
    np.testing.assert_allclose(S[2, :3] / result["scale"], [0, 0, 1], atol=1e-12)  # vertical untouched
    np.testing.assert_allclose(S[:2, 2], 0, atol=1e-12)


def test_delta_y_of_a_pure_vertical_error_after_yaw_only_alignment():
    gt = random_trajectory()
    P = gt.T_world_cam[:, :3, 3]
    d = orthogonal_noise(P, 1.0)[:, 0]  # zero-mean, uncorrelated with P
    d *= 0.03 / np.sqrt(np.mean(d**2))
    drifted = Trajectory(gt.stamps_ns, gt.T_world_cam.copy())
    drifted.T_world_cam[:, 2, 3] += d
    est = transformed(drifted, 0.5, rot_z(40.0), [1.0, -2.0, 0.3])
    result = evaluate_trajectories(est, gt, align="simy3")
    # the yaw is recovered exactly; the scale shrinks by c = var(P) / (var(P) + var(d))
    var = np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))
    c = var / (var + np.mean(d**2))
    assert result["scale"] == pytest.approx(2.0 * c, rel=1e-9)
    z_c = P[:, 2] - P[:, 2].mean()
    assert result["delta_y"] == pytest.approx(np.median(np.abs((c - 1) * z_c + c * d)), rel=1e-9)
    # without alignment the vertical error is d itself
    assert evaluate_trajectories(drifted, gt, align="none")["delta_y"] == pytest.approx(np.median(np.abs(d)), rel=1e-12)


def test_rotation_error_and_accuracy_on_known_angles():
    rng = np.random.default_rng(5)
    angles = np.array([0.5, 1.5, 3.0, 7.0, 179.0])
    axes = rng.normal(size=(5, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R_a = Rotation.random(5, random_state=2).as_matrix()
    R_b = Rotation.from_rotvec(np.radians(angles)[:, None] * axes).as_matrix() @ R_a
    errors = rotation_error_deg(R_a, R_b)
    np.testing.assert_allclose(errors, angles, atol=1e-9)
    np.testing.assert_allclose(rotation_error_deg(R_b, R_a), angles, atol=1e-9)
    assert rotation_accuracy(errors) == {"R_acc@1": 20.0, "R_acc@2": 40.0, "R_acc@5": 60.0}
    with pytest.raises(EvalError):
        rotation_accuracy([])


def test_associate_nearest_within_tolerance_one_to_one():
    gt = np.array([0, 100, 200, 300, 400]) * 1_000_000
    est = np.array([3, 96, 250, 260, 700]) * 1_000_000
    i_est, i_gt = associate(est, gt, max_diff_ns=20_000_000)
    assert i_est.tolist() == [0, 1] and i_gt.tolist() == [0, 1]
    i_est, i_gt = associate(est, gt, max_diff_ns=60_000_000)
    # 250 lies halfway between 200 and 300: the tie goes to the earlier stamp; 260 -> 300
    assert list(zip(i_est.tolist(), i_gt.tolist())) == [(0, 0), (1, 1), (2, 2), (3, 3)]
    # two estimates nearest to one gt stamp: only the closer one keeps it
    i_est, i_gt = associate(np.array([95, 110]) * 1_000_000, gt, 20_000_000)
    assert i_est.tolist() == [0] and i_gt.tolist() == [1]
    # the shorter side drives, whichever it is
    i_est, i_gt = associate(gt, np.array([101, 305]) * 1_000_000, 20_000_000)
    assert i_est.tolist() == [1, 3] and i_gt.tolist() == [0, 1]
    assert associate([], gt)[0].size == 0


def test_no_pairs_and_degenerate_inputs_raise_clear_errors():
    gt = random_trajectory()
    far = Trajectory(gt.stamps_ns + 10_000_000_000_000, gt.T_world_cam)
    with pytest.raises(EvalError, match="no pose pairs within 20 ms"):
        evaluate_trajectories(far, gt)
    line = Trajectory(gt.stamps_ns[:10], gt.T_world_cam[:10].copy())
    line.T_world_cam[:, :3, 3] = np.arange(10)[:, None] * [1.0, 0.0, 0.0]
    with pytest.raises(EvalError, match="degenerate"):
        evaluate_trajectories(line, gt, align="sim3")
    with pytest.raises(EvalError, match="no poses"):
        evaluate_trajectories(Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4))), gt)
    with pytest.raises(EvalError, match="vertical axis"):
        evaluate_trajectories(gt, gt, vertical_axis="w")
    with pytest.raises(ValueError, match="unknown alignment"):
        align_trajectories(np.zeros((3, 3)), np.zeros((3, 3)), "affine")


def test_comparison_keeps_pairs_in_time_order_with_signed_vertical_error():
    gt = random_trajectory(n=50)
    est = Trajectory(gt.stamps_ns[::2] + 1_000_000, gt.T_world_cam[::2].copy())
    est.T_world_cam[:, 2, 3] += 0.1
    c = compare_trajectories(est, gt, align="none")
    assert c.stamps_ns.tolist() == gt.stamps_ns[::2].tolist()
    np.testing.assert_allclose(c.vertical_errors, 0.1, atol=1e-12)


def test_gravity_errors_of_known_tilts_on_real_tum_poses(tum_rpy):
    from g3t_ros.eval.metrics import evaluate_gravity, gravity_errors_deg
    from g3t_ros.geometry import R_grav_cam_from_up
    from g3t_ros.io.trajectory import read_tum_trajectory

    T = read_tum_trajectory(tum_rpy / "groundtruth.txt").T_world_cam[::50]
    up_cam = np.einsum("nji,j->ni", T[:, :3, :3], [0.0, 0.0, 1.0])
    R_gt = np.stack([R_grav_cam_from_up(u) for u in up_cam])
    np.testing.assert_allclose(R_gt @ up_cam[:, :, None], np.tile([[0.0], [-1.0], [0.0]], (len(T), 1, 1)), atol=1e-12)
    tilts = np.linspace(0.25, 8.0, len(T))
    R_est = Rotation.from_euler("x", tilts[:, None], degrees=True).as_matrix() @ R_gt
    np.testing.assert_allclose(gravity_errors_deg(R_est, T), tilts, atol=1e-9)
    # a yaw of the world changes no camera-to-gravity rotation
    T_yawed = T.copy()
    T_yawed[:, :3, :3] = rot_z(33.0) @ T[:, :3, :3]
    np.testing.assert_allclose(gravity_errors_deg(R_gt, T_yawed), 0.0, atol=1e-6)
    result = evaluate_gravity(R_est, T)
    assert result["samples"] == len(T)
    assert result["R_acc@1"] == pytest.approx(100.0 * np.mean(tilts < 1.0))
    assert result["R_acc@5"] == pytest.approx(100.0 * np.mean(tilts < 5.0))
    assert result["R_err_median"] == pytest.approx(np.median(tilts))
