"""Camera encodings of VGGT and G3T -> poses and intrinsics (numpy, float64), as the published
``pose_encoding_to_extri_intri`` decodes them, and depth unprojection.

Conventions: camera frames are OpenCV optical; pixel coordinates are integer at pixel centres
with the principal point at (W/2, H/2) as VGGT predicts it.  Gravity frames have y down.
Quaternions are (x, y, z, w), normalised here (the published ``quat_to_mat`` divides by |q|^2).
VGGT: ``pose_enc`` = (t, q, fov_h, fov_w) of w2c = T_cam_world (world = first camera).
G3T:  ``local_pose_enc`` = (q, fov_h, fov_w) of g2c = R_cam_grav; ``global_pose_enc`` =
(t, q_y, q_w) of w2g = T_grav_world, the rotation being (0, q_y, 0, q_w); the chunk's world is
the first image's gravity frame.  w2c = [g2c | 0] @ w2g.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from g3t_ros.geometry import R_grav_cam_from_up
from g3t_ros.geometry.rotations import R_from_quat_xyzw

FOV_MIN = math.radians(1.0)
FOV_MAX = math.radians(179.0)
UP_GRAV = np.array([0.0, -1.0, 0.0])  # "up" in a gravity frame (y points down)


def intrinsics_from_fov(fov: np.ndarray, height: int, width: int) -> np.ndarray:
    """fov (N, 2) = (fov_h, fov_w) radians -> K (N, 3, 3): fy = (H/2) / tan(fov_h/2),
    fx = (W/2) / tan(fov_w/2), c = (W/2, H/2).  No clamping (a negative fov gives a negative
    focal length, as published); see ``clamp_fov``."""
    fov = np.asarray(fov, dtype=np.float64)
    K = np.zeros((fov.shape[0], 3, 3))
    with np.errstate(divide="ignore"):  # a zero fov gives an infinite focal length, as published
        K[:, 0, 0] = (width / 2.0) / np.tan(fov[:, 1] / 2.0)
        K[:, 1, 1] = (height / 2.0) / np.tan(fov[:, 0] / 2.0)
    K[:, 0, 2] = width / 2.0
    K[:, 1, 2] = height / 2.0
    K[:, 2, 2] = 1.0
    return K


def clamp_fov(fov: np.ndarray) -> tuple[np.ndarray, int]:
    """(fov clamped into [1, 179] degrees with NaN -> 1 degree, number of values changed)."""
    fov = np.asarray(fov, dtype=np.float64)
    clamped = np.clip(np.nan_to_num(fov, nan=FOV_MIN), FOV_MIN, FOV_MAX)
    return clamped, int(np.count_nonzero(clamped != fov))


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    return _rigid(R_inv, -np.einsum("...ij,...j->...i", R_inv, T[..., :3, 3]))


def _rotation(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions xyzw of any non-zero norm -> (N, 3, 3); a zero quaternion -> identity."""
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    identity = np.zeros_like(q)
    identity[..., 3] = 1.0
    return R_from_quat_xyzw(np.where(norm > 1e-12, q / np.where(norm > 1e-12, norm, 1.0), identity))


def vggt_T_cam_world(pose_enc: np.ndarray) -> np.ndarray:
    """VGGT (N, 9) encodings -> (N, 4, 4) w2c (world = first camera frame)."""
    enc = np.asarray(pose_enc, dtype=np.float64)
    return _rigid(_rotation(enc[:, 3:7]), enc[:, :3])


@dataclass(frozen=True)
class G3TPoses:
    """Decoded G3T camera encodings of N images; the chunk frame is the first image's gravity
    frame.  T_cam_chunk is the published w2c, T_grav_chunk w2g, R_cam_grav g2c."""

    T_cam_chunk: np.ndarray   # (N, 4, 4) = [R_cam_grav | 0] @ T_grav_chunk
    T_grav_chunk: np.ndarray  # (N, 4, 4) a rotation about y and a translation
    R_cam_grav: np.ndarray    # (N, 3, 3) as the local head predicts it

    @property
    def T_chunk_cam(self) -> np.ndarray:
        return invert_rigid(self.T_cam_chunk)

    @property
    def R_grav_cam(self) -> np.ndarray:
        return np.swapaxes(self.R_cam_grav, -1, -2)


def g3t_poses(local_pose_enc: np.ndarray, global_pose_enc: np.ndarray) -> G3TPoses:
    """G3T (N, 6) local and (N, 5) global encodings -> poses, as published (the local rotation
    used as predicted)."""
    local = np.asarray(local_pose_enc, dtype=np.float64)
    glob = np.asarray(global_pose_enc, dtype=np.float64)
    q_yaw = np.zeros((glob.shape[0], 4))
    q_yaw[:, 1], q_yaw[:, 3] = glob[:, 3], glob[:, 4]
    T_grav_chunk = _rigid(_rotation(q_yaw), glob[:, :3])
    R_cam_grav = _rotation(local[:, :4])
    T_cam_chunk = _rigid(R_cam_grav, np.zeros((local.shape[0], 3))) @ T_grav_chunk
    return G3TPoses(T_cam_chunk=T_cam_chunk, T_grav_chunk=T_grav_chunk, R_cam_grav=R_cam_grav)


def roll_pitch_only(R_cam_grav: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) gravity-to-camera rotations -> (R_grav_cam reached by roll and pitch only, with
    the same gravity direction; the |yaw| in degrees about gravity this drops)."""
    up_cam = R_cam_grav @ UP_GRAV
    R_grav_cam = np.stack([R_grav_cam_from_up(u) for u in up_cam])
    residual = R_grav_cam @ R_cam_grav  # a rotation about y
    return R_grav_cam, np.degrees(np.abs(np.arctan2(residual[:, 0, 2], residual[:, 0, 0])))


def unproject_depth(depth: np.ndarray, K: np.ndarray, T_chunk_cam: np.ndarray) -> np.ndarray:
    """depth (N, H, W), K (N, 3, 3), T_chunk_cam (N, 4, 4) -> (N, H, W, 3) float32 points in the
    chunk frame: X = R (d K^-1 [u, v, 1]) + t."""
    n, h, w = depth.shape
    u = np.arange(w, dtype=np.float64)
    v = np.arange(h, dtype=np.float64)
    out = np.empty((n, h, w, 3), dtype=np.float32)
    for i in range(n):
        fx, fy, cx, cy = K[i, 0, 0], K[i, 1, 1], K[i, 0, 2], K[i, 1, 2]
        cam = np.empty((h, w, 3))
        cam[..., 0] = ((u - cx) / fx)[None, :] * depth[i]
        cam[..., 1] = ((v - cy) / fy)[:, None] * depth[i]
        cam[..., 2] = depth[i]
        out[i] = cam @ T_chunk_cam[i, :3, :3].T + T_chunk_cam[i, :3, 3]
    return out
