"""Per-frame gravity from the accelerometer, fused with the visual rotations of a chunk.

Accelerometer samples measure specific force (pointing up at rest).  Each frame's samples are
averaged with weights ``exp(-0.5 ((|a| - g) / norm_sigma)^2)`` so that samples far from 1 g
(shocks, fast motion) count little; the frame's weight is the mean sample weight.

Fusion (a zero-phase complementary filter): the accelerometer is trusted at low frequencies,
the visual odometry at high frequencies.  Every frame's specific force is rotated into a common
camera by the visual-odometry rotations and the camera centre's own acceleration (second
derivative of the visual-odometry positions, from a local quadratic fit over a short window) is
subtracted, which leaves gravity; frame k's up vector is the Gaussian-weighted mean (sigma
``window_s`` seconds around frame k's stamp) of these vectors, rotated back into camera k, and
the chunk's up vector the mean of all of them (every frame's reading through the tracked
rotations: the best single estimate of the common camera's tilt).  Rotating or accelerating the
camera therefore does not tilt the estimate.
"""
from __future__ import annotations

import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.geometry import up_from_accel

STANDARD_GRAVITY = 9.80665  # m/s^2


def accel_of_frame(frame: Frame, norm_sigma: float, g: float = STANDARD_GRAVITY) -> tuple[np.ndarray, float] | None:
    """(weighted mean specific force (3,) in accelerometer axes, weight in [0, 1]) of a frame,
    from ``accel_samples`` when present, else ``accel``; None when the frame has neither."""
    if frame.accel_samples is not None and len(frame.accel_samples):
        samples = np.asarray(frame.accel_samples, dtype=np.float64).reshape(-1, 3)
    elif frame.accel is not None:
        samples = np.asarray(frame.accel, dtype=np.float64).reshape(1, 3)
    else:
        return None
    samples = samples[np.all(np.isfinite(samples), axis=1)]
    if not len(samples):
        return None
    w = np.exp(-0.5 * ((np.linalg.norm(samples, axis=1) - g) / norm_sigma) ** 2)
    if w.sum() <= 1e-12:
        return samples.mean(axis=0), 0.0
    return (w[:, None] * samples).sum(axis=0) / w.sum(), float(w.mean())


def measured_force(frames: list[Frame], *, axes: str, R_cam_imu: np.ndarray | None,
                   norm_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) specific force (m/s^2) in each camera (zeros where unknown) and (N,) weights
    (0 where unknown).  Its direction is ``up_from_accel``; axis maps are rotations, so the
    norm is the accelerometer's."""
    force = np.zeros((len(frames), 3))
    weight = np.zeros(len(frames))
    for i, frame in enumerate(frames):
        meas = accel_of_frame(frame, norm_sigma)
        if meas is not None and meas[1] > 0:
            force[i] = np.linalg.norm(meas[0]) * up_from_accel(meas[0], axes=axes, R_cam_imu=R_cam_imu)
            weight[i] = meas[1]
    return force, weight


def _gaussian_kernel(stamps_s: np.ndarray, window_s: float) -> np.ndarray:
    dt = (stamps_s[:, None] - stamps_s[None, :]) / window_s
    return np.exp(-0.5 * dt ** 2)


def acceleration_from_positions(positions: np.ndarray, stamps_s: np.ndarray, window_s: float,
                                position_sigma: float = 0.01, accel_prior_sigma: float = 0.5) -> np.ndarray:
    """(N, 3) second derivative (m/s^2) of (N, 3) positions (m) around each stamp.

    Gaussian-weighted quadratic fit (sigma ``window_s``) with a zero-mean prior of
    ``accel_prior_sigma`` m/s^2 on the acceleration against positions good to ``position_sigma``
    m: over a short span (a few frames) the fit cannot tell acceleration from noise and the
    prior keeps it near 0; over a chunk of seconds the data decide.
    """
    n = positions.shape[0]
    kernel = _gaussian_kernel(stamps_s, window_s)
    prior = np.array([[0.0, 0.0, position_sigma / accel_prior_sigma]])
    acc = np.zeros_like(positions)
    for k in range(n):
        dt = stamps_s - stamps_s[k]
        sw = np.sqrt(kernel[k])[:, None]
        A = np.vstack([np.stack([np.ones(n), dt, 0.5 * dt ** 2], axis=1) * sw, prior])
        b = np.vstack([positions * sw, np.zeros((1, 3))])
        acc[k] = np.linalg.lstsq(A, b, rcond=None)[0][2]
    return acc


def fuse_up(force_cam: np.ndarray, weight: np.ndarray, stamps_s: np.ndarray, T_ref_cam: np.ndarray,
            window_s: float, accel_window_s: float,
            fusion_stamps_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Fuse per-frame accelerometer readings with the visual odometry.

    force_cam (N, 3) specific force in each camera (m/s^2), weight (N,), stamps_s (N,) seconds,
    T_ref_cam (N, 4, 4) poses of the cameras in one common reference camera (visual odometry,
    metres).  ``window_s``: sigma of the fusion window; ``accel_window_s``: sigma of the fit of
    the camera's own acceleration (short: a hand-held camera's acceleration changes within a
    second, and what the fit misses tilts gravity by |a| / g).  ``fusion_stamps_s`` (default
    ``stamps_s``) place the frames for the fusion window (a loop chunk closes the gap between its
    halves so that both share one estimate).  Returns the (N, 3) fused unit up in each camera
    and the (3,) unit up of the whole chunk in the reference camera, or None when some frame has
    no measurement near enough in time to be estimated.
    """
    R_ref_cam = T_ref_cam[:, :3, :3]
    accel_ref = acceleration_from_positions(T_ref_cam[:, :3, 3], stamps_s, accel_window_s)
    up_ref = (np.einsum("nij,nj->ni", R_ref_cam, force_cam) - accel_ref) * weight[:, None]
    fused_ref = _gaussian_kernel(stamps_s if fusion_stamps_s is None else fusion_stamps_s, window_s) @ up_ref
    norm = np.linalg.norm(fused_ref, axis=1)
    if np.any(norm <= 1e-9 * max(1.0, float(np.abs(up_ref).sum()))):
        return None
    fused_ref /= norm[:, None]
    chunk_ref = up_ref.sum(axis=0)
    return np.einsum("nji,nj->ni", R_ref_cam, fused_ref), chunk_ref / np.linalg.norm(chunk_ref)
