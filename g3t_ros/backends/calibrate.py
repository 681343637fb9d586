"""``g3t calibrate-imu SEQUENCE``: the fixed accelerometer-to-camera rotation from ground truth.

Model: ``f_cam = R_cam_imu @ M_axes @ a`` (``up_from_accel`` with ``R_cam_imu``), with a the
frame's accelerometer reading (weighted towards samples near 1 g, as in the rgbd backend).
The true specific-force direction in camera k is ``R_world_cam_k^T (p''_k + g up_world)``
(TUM motion capture: z up), with the camera centre's acceleration p'' taken from the
ground-truth positions (Gaussian-weighted quadratic fit, as in the backend).  R_cam_imu is the
rotation that best maps measured onto true directions over the first ``first_fraction``
of the frames (Wahba's problem, ``scipy.spatial.transform.Rotation.align_vectors``).  All three
axes are observable only when the camera tilts in more than one direction; otherwise it fails.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from g3t_ros.frame import Frame

ACCEL_FIT_WINDOW_S = 0.3  # s, sigma of the fit of the ground-truth acceleration
MIN_TILT_SPREAD = 0.03  # second singular value of the unit up vectors / sqrt(n): about 2 deg of tilt


class CalibrationError(ValueError):
    """The sequence cannot determine the rotation (no ground truth, no accelerometer, no tilt)."""


@dataclass
class ImuCalibration:
    """R_cam_imu (3, 3), the frames used, and the up-vector error (deg) before and after."""

    R_cam_imu: np.ndarray
    n_frames: int
    error_before_deg: np.ndarray
    error_after_deg: np.ndarray

    def quat_xyzw(self) -> list[float]:
        from g3t_ros.geometry.rotations import quat_xyzw_from_R

        return [round(float(v), 8) for v in quat_xyzw_from_R(self.R_cam_imu)]

    def yaml(self, source: str = "") -> str:
        """A snippet for the inference node / backend parameters."""
        b, a = self.error_before_deg, self.error_after_deg
        return (f"# g3t calibrate-imu {source}: {self.n_frames} frames; up error mean/median "
                f"{b.mean():.2f}/{np.median(b):.2f} deg before, {a.mean():.2f}/{np.median(a):.2f} deg after\n"
                f"R_cam_imu: {self.quat_xyzw()}  # quaternion x, y, z, w\n")


def _angles_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0)))


def estimate_R_cam_imu(frames: Iterable[Frame], *, first_fraction: float = 0.5, axes: str = "tum",
                       world_up=(0.0, 0.0, 1.0), accel_norm_sigma: float = 0.5) -> ImuCalibration:
    """Fit R_cam_imu on the first ``first_fraction`` of the frames that have both accelerometer
    and ground truth.  Raises CalibrationError when they cannot determine it."""
    from scipy.spatial.transform import Rotation

    from g3t_ros.backends.gravity_filter import STANDARD_GRAVITY, acceleration_from_positions, measured_force

    if not 0 < first_fraction <= 1:
        raise CalibrationError(f"first_fraction must be in (0, 1], got {first_fraction}")
    usable = [f for f in frames if f.T_world_cam_gt is not None]
    measured, weight = measured_force(usable, axes=axes, R_cam_imu=None, norm_sigma=accel_norm_sigma)
    keep = weight > 0
    usable, weight = [f for f, k in zip(usable, keep) if k], weight[keep]
    measured = measured[keep] / np.linalg.norm(measured[keep], axis=1, keepdims=True)
    n = int(len(usable) * first_fraction)
    if n < 3:
        raise CalibrationError(f"need at least 3 frames with accelerometer and ground truth in the first "
                               f"{first_fraction:g} of the sequence, found {n}")
    up_world = np.asarray(world_up, dtype=np.float64) / np.linalg.norm(world_up)
    T_world_cam = np.stack([f.T_world_cam_gt for f in usable[:n]])
    stamps_s = np.array([(f.stamp_ns - usable[0].stamp_ns) * 1e-9 for f in usable[:n]])
    accel_world = acceleration_from_positions(T_world_cam[:, :3, 3], stamps_s, ACCEL_FIT_WINDOW_S)
    force_world = accel_world + STANDARD_GRAVITY * up_world
    true_up = np.einsum("nji,nj->ni", T_world_cam[:, :3, :3], force_world)
    true_up /= np.linalg.norm(true_up, axis=1, keepdims=True)
    spread = np.linalg.svd(true_up, compute_uv=False)[1] / np.sqrt(n)
    if spread < MIN_TILT_SPREAD:
        raise CalibrationError(f"the camera barely tilts in these frames (spread {spread:.3f} < "
                               f"{MIN_TILT_SPREAD}): the rotation about up is unobservable")
    rotation, _ = Rotation.align_vectors(true_up, measured[:n], weights=weight[:n])
    R = rotation.as_matrix()
    return ImuCalibration(R, n, _angles_deg(true_up, measured[:n]), _angles_deg(true_up, measured[:n] @ R.T))
