"""Trajectory and rotation metrics of the paper (G3T section 4.2, supplementary).

Conventions: poses are camera-to-world T_world_cam (4x4); stamps int nanoseconds; distances in
metres, angles in degrees.  After association and alignment (see ``align``), per pose pair:

- APE_t: RMSE of ||p_gt - p_est_aligned|| (metres), as ``evo_ape ... -r trans_part``;
- APE_R: RMSE of the angle of R_gt^T R_est_aligned (degrees), as ``evo_ape ... -r angle_deg``;
- delta_y: median of |p_gt[v] - p_est_aligned[v]| where v is the ground-truth world's vertical
  axis (z for TUM's motion-capture world; the paper's "y" is the vertical of its gravity frame);
- R_err = arccos((trace(R2 R1^T) - 1) / 2) (degrees) and R_acc@k = percentage of R_err < k.

The paper scores G3T-Long on the optimised pose of every chunk in its *ambient* frame (the
gravity frame of its first camera for G3T, the first camera's frame for VGGT) against the
ground-truth pose of that frame: ``T_world_grav`` gives the ground-truth gravity-to-world poses
(``evaluate_trajectories`` then applies to them as to camera poses).  ``g3t map`` reports both
that figure and the one over every keyframe's camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.eval.align import AlignmentError, align_trajectories, apply_similarity, similarity_scale
from g3t_ros.geometry import rotation_error_deg
from g3t_ros.io.association import nearest_within
from g3t_ros.io.trajectory import Trajectory

__all__ = [
    "EvalError", "associate", "align_trajectories", "ape_translation_rmse", "ape_rotation_rmse_deg",
    "delta_y_median", "rotation_error_deg", "rotation_accuracy", "gravity_errors_deg", "evaluate_gravity",
    "TrajectoryComparison", "compare_trajectories", "summarize", "evaluate_trajectories",
    "vertical_axis_index", "AXES", "T_world_grav", "evaluate_jointly",
]

AXES = {"x": 0, "y": 1, "z": 2}


class EvalError(ValueError):
    """The inputs cannot be evaluated (no associated pairs, degenerate alignment, bad axis)."""


def associate(est_stamps_ns, gt_stamps_ns, max_diff_ns: int = 20_000_000) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-stamp association within ``max_diff_ns``, one-to-one, like evo's ``associate_trajectories``.

    As evo: every stamp of the shorter sequence takes its nearest stamp in the longer one (ties go
    to the earlier), if within max_diff_ns.  Unlike evo, a stamp claimed twice keeps only its
    closest partner.  Returns index arrays (i_est, i_gt), increasing in time.
    """
    est = np.asarray(est_stamps_ns, dtype=np.int64).ravel()
    gt = np.asarray(gt_stamps_ns, dtype=np.int64).ravel()
    empty = np.zeros(0, dtype=np.int64)
    if est.size == 0 or gt.size == 0:
        return empty, empty.copy()
    swap = gt.size < est.size
    short, long_ = (gt, est) if swap else (est, gt)
    order = np.argsort(long_, kind="stable")
    j_sorted = nearest_within(short, long_[order], max_diff_ns)
    i_short = np.flatnonzero(j_sorted >= 0)
    j_long = order[j_sorted[i_short]]
    diff = np.abs(long_[j_long] - short[i_short])
    # one-to-one: for a long index claimed more than once keep the closest (then the earliest)
    rank = np.lexsort((i_short, diff, j_long))
    first = np.concatenate([[True], np.diff(j_long[rank]) != 0]) if rank.size else np.zeros(0, bool)
    keep = np.sort(rank[first])
    i_short, j_long = i_short[keep], j_long[keep]
    return (j_long, i_short) if swap else (i_short, j_long)


def rotation_accuracy(errors_deg, thresholds=(1.0, 2.0, 5.0)) -> dict[str, float]:
    """Percentage (0-100) of errors strictly below each threshold: keys ``R_acc@1`` etc."""
    errors = np.asarray(errors_deg, dtype=np.float64).ravel()
    if errors.size == 0:
        raise EvalError("rotation accuracy of an empty set of errors")
    return {f"R_acc@{t:g}": float(100.0 * np.mean(errors < t)) for t in thresholds}


def gravity_errors_deg(R_grav_cam_est, T_world_cam_gt, up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """R_err (degrees) of estimated camera-to-gravity rotations (N, 3, 3) against ground truth.

    The ground-truth R_grav_cam of each frame is the roll/pitch-only rotation (the paper's
    X^G = R_x R_z X^C, ``g3t_ros.geometry.R_grav_cam_from_up``) of the world's up direction seen in
    that camera, up_cam = R_world_cam^T up_world (z-up for TUM).  Estimates must use the same
    yaw-free convention.
    """
    from g3t_ros.geometry import R_grav_cam_from_up

    R_est = np.asarray(R_grav_cam_est, dtype=np.float64).reshape(-1, 3, 3)
    T_gt = np.asarray(T_world_cam_gt, dtype=np.float64).reshape(-1, 4, 4)
    if R_est.shape[0] != T_gt.shape[0]:
        raise EvalError(f"{R_est.shape[0]} estimated rotations but {T_gt.shape[0]} ground-truth poses")
    up_cam = np.einsum("nji,j->ni", T_gt[:, :3, :3], np.asarray(up_world, dtype=np.float64))
    R_gt = np.stack([R_grav_cam_from_up(u) for u in up_cam]) if len(up_cam) else np.zeros((0, 3, 3))
    return rotation_error_deg(R_gt, R_est)


def T_world_grav(T_world_cam, up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Gravity-to-world poses (N, 4, 4) of cameras T_world_cam (N, 4, 4): the gravity frame has
    the camera's centre and R_world_grav = R_world_cam R_grav_cam^T, with R_grav_cam the yaw-free
    rotation of the world's up seen in the camera (the convention of ``gravity_errors_deg``)."""
    from g3t_ros.geometry import R_grav_cam_from_up

    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    up_cam = np.einsum("nji,j->ni", T[:, :3, :3], np.asarray(up_world, dtype=np.float64))
    out = T.copy()
    for k, u in enumerate(up_cam):
        out[k, :3, :3] = T[k, :3, :3] @ R_grav_cam_from_up(u).T
    return out


def evaluate_gravity(R_grav_cam_est, T_world_cam_gt, up_world=(0.0, 0.0, 1.0), thresholds=(1.0, 2.0, 5.0)) -> dict:
    """R_err mean / median (degrees) and R_acc@k (percent) of camera-to-gravity rotations."""
    errors = gravity_errors_deg(R_grav_cam_est, T_world_cam_gt, up_world)
    if errors.size == 0:
        raise EvalError("no camera-to-gravity rotations to evaluate")
    return {"R_err_mean": float(errors.mean()), "R_err_median": float(np.median(errors)),
            **rotation_accuracy(errors, thresholds), "samples": int(errors.size)}


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def ape_translation_rmse(T_gt: np.ndarray, T_est_aligned: np.ndarray) -> float:
    """RMSE (metres) of position errors between matched, already aligned poses (N, 4, 4)."""
    return _rmse(np.linalg.norm(T_gt[..., :3, 3] - T_est_aligned[..., :3, 3], axis=-1))


def ape_rotation_rmse_deg(T_gt: np.ndarray, T_est_aligned: np.ndarray) -> float:
    """RMSE (degrees) of the rotation angle of R_gt^T R_est over matched, aligned poses."""
    return _rmse(rotation_error_deg(T_gt[..., :3, :3], T_est_aligned[..., :3, :3]))


def delta_y_median(T_gt: np.ndarray, T_est_aligned: np.ndarray, vertical_axis: int = 2) -> float:
    """Median absolute error (metres) of the vertical position component."""
    return float(np.median(np.abs(T_gt[..., vertical_axis, 3] - T_est_aligned[..., vertical_axis, 3])))


def vertical_axis_index(axis) -> int:
    """'x'/'y'/'z' or 0/1/2 -> axis index."""
    if isinstance(axis, str) and axis.lower() in AXES:
        return AXES[axis.lower()]
    if isinstance(axis, (int, np.integer)) and 0 <= int(axis) <= 2:
        return int(axis)
    raise EvalError(f"vertical axis must be x, y, z or 0, 1, 2; got {axis!r}")


@dataclass
class TrajectoryComparison:
    """Per-pair errors of an estimate against ground truth after association and alignment."""

    stamps_ns: np.ndarray        # (N,) ground-truth stamps of the pairs
    est_stamps_ns: np.ndarray    # (N,) estimate stamps of the pairs
    T_gt: np.ndarray             # (N, 4, 4) ground-truth poses
    T_est_aligned: np.ndarray    # (N, 4, 4) estimated poses mapped by S_gt_est
    S_gt_est: np.ndarray         # (4, 4) alignment similarity
    align: str
    vertical_axis: int
    est_poses: int = 0
    gt_poses: int = 0
    skipped_lines_est: int = 0
    skipped_lines_gt: int = 0
    max_diff_ns: int = 20_000_000

    @property
    def translation_errors(self) -> np.ndarray:
        return np.linalg.norm(self.T_gt[:, :3, 3] - self.T_est_aligned[:, :3, 3], axis=1)

    @property
    def rotation_errors_deg(self) -> np.ndarray:
        return rotation_error_deg(self.T_gt[:, :3, :3], self.T_est_aligned[:, :3, :3])

    @property
    def vertical_errors(self) -> np.ndarray:
        """Signed vertical error p_est[v] - p_gt[v] (metres)."""
        v = self.vertical_axis
        return self.T_est_aligned[:, v, 3] - self.T_gt[:, v, 3]


def compare_trajectories(est: Trajectory, gt: Trajectory, align: str = "sim3", vertical_axis=2,
                         max_diff_ns: int = 20_000_000) -> TrajectoryComparison:
    """Associate by stamp, align positions (mode ``align``) and return the matched, aligned poses."""
    v = vertical_axis_index(vertical_axis)
    for name, traj in (("estimate", est), ("ground truth", gt)):
        if len(traj) == 0:
            raise EvalError(f"the {name} trajectory has no poses")
    i_est, i_gt = associate(est.stamps_ns, gt.stamps_ns, max_diff_ns)
    if i_est.size == 0:
        raise EvalError(
            f"no pose pairs within {max_diff_ns / 1e6:g} ms: estimate spans "
            f"{est.stamps_ns[0] / 1e9:.3f}..{est.stamps_ns[-1] / 1e9:.3f} s, ground truth "
            f"{gt.stamps_ns[0] / 1e9:.3f}..{gt.stamps_ns[-1] / 1e9:.3f} s")
    T_est, T_gt = est.T_world_cam[i_est], gt.T_world_cam[i_gt]
    try:
        S_gt_est = align_trajectories(T_est[:, :3, 3], T_gt[:, :3, 3], align, v)
    except AlignmentError as err:
        raise EvalError(f"{err} ({i_est.size} pose pairs)") from err
    return TrajectoryComparison(gt.stamps_ns[i_gt], est.stamps_ns[i_est], T_gt,
                                apply_similarity(S_gt_est, T_est), S_gt_est, align, v, len(est), len(gt),
                                int(est.skipped_lines), int(gt.skipped_lines), int(max_diff_ns))


def summarize(comparison: TrajectoryComparison) -> dict:
    """JSON-ready metrics of a comparison (keys APE_R, APE_t, delta_y, pairs, align, ...)."""
    c = comparison
    t_err = c.translation_errors
    return {
        "APE_R": ape_rotation_rmse_deg(c.T_gt, c.T_est_aligned),
        "APE_t": ape_translation_rmse(c.T_gt, c.T_est_aligned),
        "delta_y": delta_y_median(c.T_gt, c.T_est_aligned, c.vertical_axis),
        "pairs": int(c.stamps_ns.size),
        "align": c.align,
        "scale": similarity_scale(c.S_gt_est),
        "APE_t_mean": float(t_err.mean()),
        "APE_t_median": float(np.median(t_err)),
        "APE_t_max": float(t_err.max()),
        "vertical_axis": "xyz"[c.vertical_axis],
        "S_gt_est": c.S_gt_est.tolist(),
        "est_poses": c.est_poses,
        "gt_poses": c.gt_poses,
        "skipped_lines_est": c.skipped_lines_est,
        "skipped_lines_gt": c.skipped_lines_gt,
        "max_diff_s": c.max_diff_ns / 1e9,
    }


def evaluate_trajectories(est: Trajectory, gt: Trajectory, align: str = "sim3", vertical_axis=2,
                          max_diff_ns: int = 20_000_000) -> dict:
    """All trajectory metrics in one JSON-ready dict; raises EvalError when nothing can be compared.

    Keys: APE_R (deg), APE_t (m), delta_y (m), pairs, align, scale, APE_t_mean/median/max,
    vertical_axis, S_gt_est (4x4 list), est_poses, gt_poses, skipped_lines_est/gt, max_diff_s.
    """
    return summarize(compare_trajectories(est, gt, align, vertical_axis, max_diff_ns))


def evaluate_jointly(pairs: list[tuple[Trajectory, Trajectory]], align: str = "se3",
                     max_diff_ns: int = 20_000_000) -> dict:
    """Several estimates (e.g. robots in one merged map, which may share stamps) against their own
    ground truths (in one world) under ONE alignment: each pair associated by stamp on its own,
    then all positions aligned together.  Returns APE_t (m, over every pose), pairs, S_gt_est, and
    ``parts``: APE_t and pairs of each estimate under that alignment."""
    v = vertical_axis_index(2)
    matched = []
    for est, gt in pairs:
        i_est, i_gt = associate(est.stamps_ns, gt.stamps_ns, max_diff_ns)
        if i_est.size == 0:
            raise EvalError("an estimate has no pose pairs with its ground truth")
        matched.append((est.T_world_cam[i_est], gt.T_world_cam[i_gt]))
    T_est = np.concatenate([e for e, _ in matched])
    T_gt = np.concatenate([g for _, g in matched])
    try:
        S_gt_est = align_trajectories(T_est[:, :3, 3], T_gt[:, :3, 3], align, v)
    except AlignmentError as err:
        raise EvalError(str(err)) from err
    parts = [{"APE_t": ape_translation_rmse(g, apply_similarity(S_gt_est, e)), "pairs": len(e)} for e, g in matched]
    return {"APE_t": ape_translation_rmse(T_gt, apply_similarity(S_gt_est, T_est)), "pairs": len(T_est),
            "align": align, "S_gt_est": S_gt_est.tolist(), "parts": parts}
