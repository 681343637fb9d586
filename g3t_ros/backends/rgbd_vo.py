"""Frame-to-frame visual odometry on colour + depth.

A pair (src, dst) is registered 3-D-to-2-D: ORB keypoints (``g3t_ros.features``) of src lifted
with src's depth, matched (Hamming, mutual nearest neighbours) to ORB keypoints of dst;
``cv2.solvePnPRansac`` (AP3P) then ``cv2.solvePnPRefineLM`` on the inliers (re-selected once with
the refined pose) gives ``T_dst_src`` (x_dst = R x_src + t, metres).  ``correct_rolling_shutter``
re-solves a pair with every observation moved to its frame's mid-exposure instant.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from g3t_ros.features import OrbFeatures, mutual_nearest


@dataclass(frozen=True)
class FrameFeatures:
    """ORB features of one frame.  uv (M, 2) float32 pixels, desc (M, 32) uint8 (M may be 0),
    xyz (M, 3) float32 camera-frame points of the keypoints (0 where depth is invalid),
    has_depth (M,) bool."""

    uv: np.ndarray
    desc: np.ndarray
    xyz: np.ndarray
    has_depth: np.ndarray

    @property
    def count(self) -> int:
        return int(self.uv.shape[0])


@dataclass(frozen=True)
class PairMatch:
    """Result of registering src to dst: pose, RANSAC inliers (src 3-D points, dst pixels)."""

    T_dst_src: np.ndarray  # (4, 4)
    X_src: np.ndarray  # (n, 3) float64 inlier points in the src camera frame
    uv_dst: np.ndarray  # (n, 2) float64 their pixels in dst
    n_inliers: int
    T_sparse: np.ndarray | None = None  # the PnP pose, when T_dst_src was refined from it


def lift_features(orb: OrbFeatures, depth: np.ndarray, K: np.ndarray) -> FrameFeatures:
    """ORB features of an (H, W) image as tracking uses them, with its (H, W) clean depth (0 =
    invalid): each keypoint is lifted along its own (sub-pixel) ray with the depth of its nearest pixel."""
    uv = orb.uv
    h, w = depth.shape
    col = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, w - 1)
    row = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, h - 1)
    z = depth[row, col]
    rays = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones_like(z)], axis=1)
    return FrameFeatures(uv, orb.desc, (rays * z[:, None]).astype(np.float32), z > 0)


def match_pair(src: FrameFeatures, dst: FrameFeatures, K: np.ndarray, *, min_inliers: int,
               ransac_px: float, ransac_iters: int) -> tuple[PairMatch | None, int]:
    """Register src to dst.  Returns (match or None when fewer than ``min_inliers`` inliers,
    number of inliers found)."""
    src_idx = np.flatnonzero(src.has_depth)
    if src_idx.size < min_inliers or dst.count < min_inliers:
        return None, 0
    qi, ti = mutual_nearest(src.desc[src_idx], dst.desc)
    if qi.size < min_inliers:
        return None, 0
    X = src.xyz[src_idx[qi]].astype(np.float64)
    uv = dst.uv[ti].astype(np.float64)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        X, uv, K, None, iterationsCount=int(ransac_iters), reprojectionError=float(ransac_px),
        confidence=0.999, flags=cv2.SOLVEPNP_AP3P)
    n = 0 if inliers is None else int(inliers.size)
    if not ok or n < min_inliers:
        return None, n
    inl = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    # re-select the inliers with the refined pose (RANSAC's minimal-set pose is rough), refine again
    proj = cv2.projectPoints(X, rvec, tvec, K, None)[0].reshape(-1, 2)
    inl = np.flatnonzero(np.linalg.norm(proj - uv, axis=1) < ransac_px)
    if inl.size < min_inliers:
        return None, int(inl.size)
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    X, uv, n = X[inl], uv[inl], int(inl.size)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return PairMatch(T, X, uv, n), n


def angular_velocity(R_ref_cam: np.ndarray, stamps_s: np.ndarray, split: int | None = None) -> np.ndarray:
    """(N, 3) angular velocity (rad/s) of each camera in its own frame, from (N, 3, 3) rotations
    into a common reference by central differences; frames on either side of ``split`` (a loop
    chunk's two runs) are not neighbours.  Zeros for a single frame."""
    n = R_ref_cam.shape[0]
    omega = np.zeros((n, 3))
    starts = {0} | ({split} if split else set())
    for k in range(n):
        lo = k - 1 if k not in starts else k
        hi = k + 1 if k + 1 < n and k + 1 not in starts else k
        if hi == lo:
            continue
        step = Rotation.from_matrix(R_ref_cam[lo].T @ R_ref_cam[hi]).as_rotvec()  # about the same axis in lo, k, hi
        omega[k] = step / (stamps_s[hi] - stamps_s[lo])
    return omega


def _turn(vectors: np.ndarray, omega: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Rotate each (n, 3) vector by exp([omega dt_i]x)."""
    return np.einsum("nij,nj->ni", Rotation.from_rotvec(dt[:, None] * omega[None, :]).as_matrix(), vectors)


def correct_rolling_shutter(match: PairMatch, K: np.ndarray, omega_src: np.ndarray, omega_dst: np.ndarray,
                            readout_s: float, height: int) -> PairMatch:
    """Re-solve ``match`` (6 DoF, LM from its pose) for a rolling-shutter camera.

    Row v is read ``(v - H/2) / H * readout_s`` after the middle of the frame, while the camera
    turns at ``omega`` (rad/s, its own frame; translation during the readout is neglected), so an
    observation at row v is turned by ``exp(omega dt)`` into the mid-exposure camera; the src
    points (lifted at their own rows) likewise.
    """
    X = match.X_src
    dt_src = ((K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]) - height / 2) / height * readout_s
    X = _turn(X, omega_src, dt_src)
    uv = match.uv_dst
    rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])
    rays = _turn(rays, omega_dst, (uv[:, 1] - height / 2) / height * readout_s)
    uv = _project(K, rays)
    rvec = cv2.Rodrigues(match.T_dst_src[:3, :3])[0]
    rvec, tvec = cv2.solvePnPRefineLM(X, uv, K, None, rvec, match.T_dst_src[:3, 3].reshape(3, 1).copy())
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return PairMatch(T, X, uv, match.n_inliers)


def _project(K: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.stack([K[0, 0] * x[:, 0] / x[:, 2] + K[0, 2], K[1, 1] * x[:, 1] / x[:, 2] + K[1, 2]], axis=1)



