"""Accelerometer model: specific force at the camera centre in the TUM Kinect's axes.

The reading is a = S R_imu_cam R_world_cam^T (p'' - g) + bias + noise, rounded to multiples of
the quantum when one is given, with g = (0, 0, -gravity)
in the z-up world, p'' the camera centre's acceleration, R_imu_cam the misalignment (identity
for a perfect sensor) and S = diag(-1, -1, 1) the Kinect's axis convention: at rest the
camera-frame up vector is normalise(-ax, -ay, az) (FACTS.md section 4), and with a
misalignment up_cam = normalise(R_cam_imu S a).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from g3t_ros.synth.path import CameraPath

S_TUM = np.diag([-1.0, -1.0, 1.0])


def misalignment(rng: np.random.Generator, degrees: float) -> np.ndarray:
    """R_imu_cam: a rotation of ``degrees`` about a random axis perpendicular to the camera's y axis
    (so that, held level, the whole angle shows in the gravity direction)."""
    phi = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(phi), 0.0, np.sin(phi)])
    return Rotation.from_rotvec(np.deg2rad(degrees) * axis).as_matrix()


def accelerometer(path: CameraPath, t_s: np.ndarray, R_imu_cam: np.ndarray, gravity: float,
                  bias: np.ndarray, noise_std: float, rng: np.random.Generator, quantum: float = 0.0) -> np.ndarray:
    """(N, 3) readings in m/s^2 at path times ``t_s`` (seconds); ``quantum`` m/s^2 (0: none)."""
    f_world = path.acceleration(t_s) + np.array([0.0, 0.0, gravity])
    f_cam = np.einsum("nji,nj->ni", path.R_world_cam(t_s), f_world)
    reading = f_cam @ (S_TUM @ R_imu_cam).T + np.asarray(bias, dtype=np.float64)
    if noise_std > 0:
        reading += rng.normal(scale=noise_std, size=reading.shape)
    if quantum > 0:
        reading = np.round(reading / quantum) * quantum
    return reading
