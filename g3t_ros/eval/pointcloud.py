"""Point-cloud structure metrics (ACC, COMP, NC) and the clouds they compare.

Definitions, as in the work the paper follows (Spann3R, CUT3R, VGGT, pi3), on clouds that are
already aligned and both voxel-downsampled to the same stated resolution:

- ACC  (accuracy, metres, lower is better): mean distance from each estimated point to its
  nearest ground-truth point;
- COMP (completeness, metres, lower is better): mean distance from each ground-truth point to its
  nearest estimated point;
- NC   (normal consistency, 0..1, higher is better): mean of |n_est . n_gt| over nearest-neighbour
  pairs, averaged over both directions (est->gt and gt->est).

Normals, when not given, come from local PCA (smallest-eigenvalue direction of the k nearest
neighbours' covariance).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np
from scipy.spatial import cKDTree

from g3t_ros.frame import Frame


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray | None = None, voxel: float = 0.02):
    """One point per occupied voxel of edge ``voxel`` metres: the centroid (and mean colour).

    Returns (xyz (K, 3) float32, rgb (K, 3) uint8 | None); non-finite points are dropped.
    Voxels are the cells floor(p / voxel) of a grid anchored at the origin.
    """
    if voxel <= 0:
        raise ValueError(f"voxel size must be positive, got {voxel}")
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(xyz), axis=1)
    xyz = xyz[finite]
    rgb = None if rgb is None else np.asarray(rgb).reshape(-1, 3)[finite]
    if xyz.shape[0] == 0:
        return np.zeros((0, 3), np.float32), None if rgb is None else np.zeros((0, 3), np.uint8)
    inverse, counts = _voxel_ids(np.floor(xyz / voxel).astype(np.int64))

    def mean(values: np.ndarray) -> np.ndarray:
        sums = np.stack([np.bincount(inverse, weights=values[:, i], minlength=counts.size)
                         for i in range(values.shape[1])], axis=1)
        return sums / counts[:, None]

    xyz_out = mean(xyz).astype(np.float32)
    if rgb is None:
        return xyz_out, None
    return xyz_out, np.clip(np.rint(mean(rgb.astype(np.float64))), 0, 255).astype(np.uint8)


def _voxel_ids(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense voxel index per point (M,) and points per voxel, from integer cell keys (M, 3)."""
    keys = keys - keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if float(np.prod(dims.astype(np.float64))) < 2.0**62:  # one int64 per cell: a fast 1-D unique
        linear = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        _, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return inverse.ravel(), counts


def estimate_normals(xyz: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (M, 3) by PCA over each point's k nearest neighbours (sign arbitrary)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if xyz.shape[0] < 3:
        raise ValueError(f"normal estimation needs at least 3 points, got {xyz.shape[0]}")
    k = min(k, xyz.shape[0])
    _, idx = cKDTree(xyz).query(xyz, k=k)
    nbrs = xyz[idx]
    centred = nbrs - nbrs.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", centred, centred)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    return vecs[:, :, 0]


def cloud_metrics(est_xyz: np.ndarray, gt_xyz: np.ndarray, voxel: float | None = 0.02,
                  est_normals: np.ndarray | None = None, gt_normals: np.ndarray | None = None,
                  k_normals: int = 12) -> dict:
    """ACC, COMP, NC (plus medians) of an aligned estimated cloud against a ground-truth cloud.

    Both clouds are voxel-downsampled to ``voxel`` metres first (None: used as given; then given
    normals are kept, otherwise they are re-estimated on the downsampled clouds).
    Returns {"ACC", "COMP", "NC", "ACC_median", "COMP_median", "voxel", "est_points", "gt_points"}.
    """
    est = np.asarray(est_xyz, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(gt_xyz, dtype=np.float64).reshape(-1, 3)
    if voxel is not None:
        est, gt = (voxel_downsample(c, None, voxel)[0].astype(np.float64) for c in (est, gt))
        est_normals = gt_normals = None
    for name, cloud in (("estimated", est), ("ground-truth", gt)):
        if cloud.shape[0] < 3:
            raise ValueError(f"the {name} cloud has {cloud.shape[0]} points; need at least 3")
    n_est = estimate_normals(est, k_normals) if est_normals is None else _unit(est_normals)
    n_gt = estimate_normals(gt, k_normals) if gt_normals is None else _unit(gt_normals)
    d_acc, j_gt = cKDTree(gt).query(est)
    d_comp, j_est = cKDTree(est).query(gt)
    nc_acc = np.abs(np.sum(n_est * n_gt[j_gt], axis=1))
    nc_comp = np.abs(np.sum(n_gt * n_est[j_est], axis=1))
    return {
        "ACC": float(d_acc.mean()),
        "COMP": float(d_comp.mean()),
        "NC": float(0.5 * (nc_acc.mean() + nc_comp.mean())),
        "ACC_median": float(np.median(d_acc)),
        "COMP_median": float(np.median(d_comp)),
        "voxel": voxel,
        "est_points": int(est.shape[0]),
        "gt_points": int(gt.shape[0]),
    }


def _unit(normals: np.ndarray) -> np.ndarray:
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def unproject_depth(depth: np.ndarray, K: np.ndarray,
                    T_world_cam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) metres (NaN/<=0 invalid) -> (points (M, 3) in world (or camera) frame, flat pixel ids (M,))."""
    H, W = depth.shape
    v, u = np.indices((H, W))
    z = depth.astype(np.float64).ravel()
    valid = np.flatnonzero(np.isfinite(z) & (z > 0))
    z = z[valid]
    x = (u.ravel()[valid] - K[0, 2]) * z / K[0, 0]
    y = (v.ravel()[valid] - K[1, 2]) * z / K[1, 1]
    p_cam = np.stack([x, y, z], axis=1)
    if T_world_cam is None:
        return p_cam, valid
    return p_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3], valid


def gt_cloud_from_depth(frames: Iterable[Frame], voxel: float = 0.02, max_depth: float | None = None,
                        merge_every: int = 2_000_000):
    """Ground-truth cloud from depth + K + T_world_cam_gt of each frame, voxel-downsampled.

    Frames without depth, K or ground-truth pose are skipped (counted).  Each frame is downsampled
    on its own and the union again whenever it grows past ``merge_every`` points, so memory stays
    near the map's size (centroids of centroids: exact voxels, colours/positions near the mean).
    Returns (xyz (K, 3) float32 world frame, rgb (K, 3) uint8, frames_used, frames_skipped).
    """
    xyz = np.zeros((0, 3), np.float32)
    rgb = np.zeros((0, 3), np.uint8)
    pending_xyz, pending_rgb, pending, used, skipped = [xyz], [rgb], 0, 0, 0
    for frame in frames:
        if frame.depth is None or frame.K is None or frame.T_world_cam_gt is None:
            skipped += 1
            continue
        depth = frame.depth if max_depth is None else np.where(frame.depth <= max_depth, frame.depth, np.nan)
        pts, pix = unproject_depth(depth, frame.K, frame.T_world_cam_gt)
        f_xyz, f_rgb = voxel_downsample(pts, frame.rgb.reshape(-1, 3)[pix], voxel)
        pending_xyz.append(f_xyz)
        pending_rgb.append(f_rgb)
        pending += f_xyz.shape[0]
        used += 1
        if pending > merge_every:
            xyz, rgb = voxel_downsample(np.concatenate(pending_xyz), np.concatenate(pending_rgb), voxel)
            pending_xyz, pending_rgb, pending = [xyz], [rgb], xyz.shape[0]
    xyz, rgb = voxel_downsample(np.concatenate(pending_xyz), np.concatenate(pending_rgb), voxel)
    return xyz, rgb, used, skipped
