"""Frame-to-frame visual odometry on colour + depth.

A pair (src, dst) is registered 3-D-to-2-D: ORB keypoints (``g3t_ros.features``) of src lifted
with src's depth, matched (Hamming, mutual nearest neighbours) to ORB keypoints of dst;
``cv2.solvePnPRansac`` (AP3P) then ``cv2.solvePnPRefineLM`` on the inliers (re-selected once with
the refined pose) gives ``T_dst_src`` (x_dst = R x_src + t, metres).  ``correct_rolling_shutter``
solves a pair again with every match moved to its frame's mid-exposure instant
(``to_mid_exposure``).  ``guided_matches`` matches two frames whose relative pose is known.
"""
from __future__ import annotations

import dataclasses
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
    """Result of registering src to dst: pose, RANSAC inliers (src 3-D points, dst pixels, and
    the indices of both into the frames' ``FrameFeatures``)."""

    T_dst_src: np.ndarray  # (4, 4)
    X_src: np.ndarray  # (n, 3) float64 inlier points in the src camera frame
    uv_dst: np.ndarray  # (n, 2) float64 their pixels in dst
    n_inliers: int
    src_idx: np.ndarray  # (n,) intp feature indices in src
    dst_idx: np.ndarray  # (n,) intp feature indices in dst
    T_sparse: np.ndarray | None = None  # the PnP pose, when T_dst_src was refined from it
    candidates: tuple[np.ndarray, np.ndarray] | None = None  # (src, dst) indices of every descriptor match


def lift_features(orb: OrbFeatures, depth: np.ndarray, K: np.ndarray) -> FrameFeatures:
    """ORB features of an (H, W) image as tracking uses them, with its (H, W) clean depth (0 =
    invalid): each keypoint is lifted along its own (sub-pixel) ray with the depth of its nearest pixel."""
    uv = orb.uv
    h, w = depth.shape
    col = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, w - 1)
    row = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, h - 1)
    z = depth[row, col]
    return FrameFeatures(uv, orb.desc, (pixel_rays(K, uv) * z[:, None]).astype(np.float32), z > 0)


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
    src_idx, dst_idx = src_idx[qi], ti
    X = src.xyz[src_idx].astype(np.float64)
    uv = dst.uv[dst_idx].astype(np.float64)
    T, inl = solve_pnp(X, uv, K, min_inliers=min_inliers, ransac_px=ransac_px, ransac_iters=ransac_iters)
    if T is None:
        return None, int(inl.size)
    return PairMatch(T, X[inl], uv[inl], int(inl.size), src_idx[inl], dst_idx[inl],
                     candidates=(src_idx, dst_idx)), int(inl.size)


def solve_pnp(X: np.ndarray, uv: np.ndarray, K: np.ndarray, *, min_inliers: int, ransac_px: float,
              ransac_iters: int) -> tuple[np.ndarray | None, np.ndarray]:
    """(T_dst_src, inlier indices) of (n, 3) points ``X`` seen at (n, 2) pixels ``uv``:
    ``cv2.solvePnPRansac`` (AP3P), ``cv2.solvePnPRefineLM`` on its inliers, the inliers
    re-selected with the refined pose (RANSAC's minimal-set pose is rough) and refined again.
    The pose is None when fewer than ``min_inliers`` inliers are left."""
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        X, uv, K, None, iterationsCount=int(ransac_iters), reprojectionError=float(ransac_px),
        confidence=0.999, flags=cv2.SOLVEPNP_AP3P)
    inl = np.zeros(0, np.intp) if inliers is None else inliers.ravel().astype(np.intp)
    if not ok or inl.size < min_inliers:
        return None, inl
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    inl = _within(X, uv, K, rvec, tvec, ransac_px)
    if inl.size < min_inliers:
        return None, inl
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    return _pose(rvec, tvec), inl


def _within(X: np.ndarray, uv: np.ndarray, K: np.ndarray, rvec, tvec, max_px: float) -> np.ndarray:
    """Indices of the points that pose (rvec, tvec) projects within ``max_px`` of their pixels."""
    proj = cv2.projectPoints(X, rvec, tvec, K, None)[0].reshape(-1, 2)
    return np.flatnonzero(np.linalg.norm(proj - uv, axis=1) < max_px)


def _pose(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = np.ravel(tvec)
    return T


_POPCOUNT = np.array([bin(b).count("1") for b in range(256)], dtype=np.uint8)


def guided_matches(src: FrameFeatures, dst: FrameFeatures, T_dst_src: np.ndarray, K: np.ndarray, max_px: float,
                   max_hamming: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Matches of src keypoints with depth to dst keypoints guided by a known pose: each src point
    projected into dst is matched to the dst keypoint within ``max_px`` pixels with the smallest
    Hamming distance (at most ``max_hamming`` of 256 bits), each dst keypoint kept for its best
    src point only.  (src indices, dst indices).  Linear in the keypoints: a grid of ``max_px``
    cells over dst, so that only keypoints in the 3 x 3 cells around a projection are compared
    (far cheaper than the brute-force matching of two whole frames, which it needs no longer
    once the pose is known)."""
    empty = (np.zeros(0, np.intp), np.zeros(0, np.intp))
    s_idx = np.flatnonzero(src.has_depth)
    if s_idx.size == 0 or dst.count == 0:
        return empty
    X_dst = src.xyz[s_idx].astype(np.float64) @ T_dst_src[:3, :3].T + T_dst_src[:3, 3]
    front = X_dst[:, 2] > 1e-6
    s_idx, uv = s_idx[front], _project(K, X_dst[front])
    cells_dst = np.floor(dst.uv / max_px).astype(np.int64)
    width = int(cells_dst[:, 0].max()) + 3
    key_dst = (cells_dst[:, 1] + 1) * width + cells_dst[:, 0] + 1
    order = np.argsort(key_dst, kind="stable")
    sorted_keys = key_dst[order]
    cells_src = np.floor(uv / max_px).astype(np.int64)
    a_parts, b_parts = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            key = (cells_src[:, 1] + dy + 1) * width + cells_src[:, 0] + dx + 1
            inside = (cells_src[:, 0] + dx >= -1) & (cells_src[:, 0] + dx + 1 < width)
            lo, hi = np.searchsorted(sorted_keys, key, "left"), np.searchsorted(sorted_keys, key, "right")
            counts = np.where(inside, hi - lo, 0)
            a = np.repeat(np.arange(len(key)), counts)
            starts = np.repeat(lo - np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
            a_parts.append(a)
            b_parts.append(order[np.arange(a.size) + starts])
    a, b = np.concatenate(a_parts), np.concatenate(b_parts)
    near = np.linalg.norm(uv[a] - dst.uv[b], axis=1) < max_px
    a, b = a[near], b[near]
    hamming = _POPCOUNT[np.bitwise_xor(src.desc[s_idx[a]], dst.desc[b])].sum(axis=1, dtype=np.int32)
    good = hamming <= max_hamming
    a, b, hamming = a[good], b[good], hamming[good]
    if a.size == 0:
        return empty
    best_src = np.lexsort((hamming, a))  # per src point: its closest descriptor first
    a, b, hamming = a[best_src], b[best_src], hamming[best_src]
    first = np.concatenate(([True], a[1:] != a[:-1]))
    a, b, hamming = a[first], b[first], hamming[first]
    best_dst = np.lexsort((hamming, b))  # a dst keypoint claimed twice keeps its closest
    a, b = a[best_dst], b[best_dst]
    first = np.concatenate(([True], b[1:] != b[:-1]))
    return s_idx[a[first]], b[first]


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


def to_mid_exposure(x_cam: np.ndarray, K: np.ndarray, omega: np.ndarray, readout_s: float, height: int) -> np.ndarray:
    """(n, 3) camera-frame points (or rays) as a rolling-shutter camera would have seen them at
    the middle of its exposure.

    Row v is read ``(v - H/2) / H * readout_s`` after the middle of the frame, while the camera
    turns at ``omega`` (rad/s, its own frame; translation during the readout is neglected), so a
    point seen at row v is turned by ``exp(omega dt)`` into the mid-exposure camera.
    """
    dt = ((K[1, 1] * x_cam[:, 1] / x_cam[:, 2] + K[1, 2]) - height / 2) / height * readout_s
    return np.einsum("nij,nj->ni", Rotation.from_rotvec(dt[:, None] * omega[None, :]).as_matrix(), x_cam)


def features_at_mid_exposure(features: FrameFeatures, K: np.ndarray, omega: np.ndarray, readout_s: float,
                             height: int) -> FrameFeatures:
    """``features`` of a rolling-shutter frame moved to its mid-exposure instant
    (``to_mid_exposure``): points with depth turned, every keypoint re-projected."""
    x = np.where(features.has_depth[:, None], features.xyz.astype(np.float64),
                 pixel_rays(K, features.uv.astype(np.float64)))
    x = to_mid_exposure(x, K, omega, readout_s, height)
    xyz = np.where(features.has_depth[:, None], x, 0.0).astype(np.float32)
    return dataclasses.replace(features, uv=_project(K, x).astype(np.float32), xyz=xyz)


def correct_rolling_shutter(match: PairMatch, src: FrameFeatures, dst: FrameFeatures, K: np.ndarray,
                            omega_src: np.ndarray, omega_dst: np.ndarray, readout_s: float, height: int, *,
                            min_inliers: int, ransac_px: float, ransac_iters: int) -> PairMatch:
    """``match`` of src to dst solved again for a rolling-shutter camera: every descriptor match
    of the pair (``match.candidates``; its inliers when it has none) moved to its frame's
    mid-exposure instant (``to_mid_exposure``), then two poses: ``match``'s refined by LM from
    its own inliers, and one found afresh by PnP-RANSAC (``solve_pnp``).  The one with more
    inliers among all the matches is kept, with those inliers.

    The fresh consensus matters on fast turns: there the global-shutter RANSAC that made
    ``match`` fits the skewed image of one band of rows, and LM from that band cannot reach
    the matches it left out (a Kinect-like synthetic turn at 76 deg/s: 165 inliers, 97 mm off
    after LM; 227 inliers and 8.5 mm afresh)."""
    src_idx, dst_idx = match.candidates if match.candidates is not None else (match.src_idx, match.dst_idx)
    X = to_mid_exposure(src.xyz[src_idx].astype(np.float64), K, omega_src, readout_s, height)
    uv = _project(K, to_mid_exposure(pixel_rays(K, dst.uv[dst_idx].astype(np.float64)), K, omega_dst,
                                     readout_s, height))
    X_own = to_mid_exposure(match.X_src, K, omega_src, readout_s, height)
    uv_own = _project(K, to_mid_exposure(pixel_rays(K, match.uv_dst), K, omega_dst, readout_s, height))
    rvec, tvec = cv2.solvePnPRefineLM(X_own, uv_own, K, None, cv2.Rodrigues(match.T_dst_src[:3, :3])[0],
                                      match.T_dst_src[:3, 3].reshape(3, 1).copy())
    T, inl = _pose(rvec, tvec), _within(X, uv, K, rvec, tvec, ransac_px)
    T_fresh, inl_fresh = solve_pnp(X, uv, K, min_inliers=min_inliers, ransac_px=ransac_px, ransac_iters=ransac_iters)
    if T_fresh is not None and inl_fresh.size > inl.size:
        T, inl = T_fresh, inl_fresh
    elif inl.size < min_inliers:  # the refined pose keeps too few of all the matches: keep its own inliers
        return dataclasses.replace(match, T_dst_src=T, X_src=X_own, uv_dst=uv_own)
    return dataclasses.replace(match, T_dst_src=T, X_src=X[inl], uv_dst=uv[inl], n_inliers=int(inl.size),
                               src_idx=src_idx[inl], dst_idx=dst_idx[inl])


def pixel_rays(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(n, 3) rays (z = 1) of (n, 2) pixels."""
    return np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])


def _project(K: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.stack([K[0, 0] * x[:, 0] / x[:, 2] + K[0, 2], K[1, 1] * x[:, 1] / x[:, 2] + K[1, 2]], axis=1)



