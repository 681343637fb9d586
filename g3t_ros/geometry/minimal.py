"""The 2-point minimal solver of Sim_y(3): yaw about gravity, translation (and scale) from two
point correspondences, for many hypotheses at once (a gravity-aware RANSAC's inner step).

Two gravity frames (y along gravity) differ by ``x_dst = s rot_y(yaw) x_src + t``: 4 DoF with the
scale held at 1 (metric point sets), 5 with it.  Two correspondences determine it (three are
needed for Sim(3)), and no tilt can come out of it.  The solution is GA-Procrustes (paper
Algorithm 2, ``Moments.solve_simy3``) on the two pairs, in closed form: with ``d = x_2 - x_1``
of either set, ``yaw = atan2(d_src,z d_dst,x - d_src,x d_dst,z, d_src,x d_dst,x + d_src,z d_dst,z)``
(the source difference turned onto the destination's on the xz-plane), ``s = |d_dst| / |d_src|``
(the rms ratio of two points), ``t = mean_dst - s rot_y(yaw) mean_src``.  Exact correspondences
give the exact transform.
"""
from __future__ import annotations

import numpy as np

from g3t_ros.geometry.errors import ShapeMismatchError

# a pair whose horizontal separation is below this fraction of its 3-D separation (either set)
# leaves the yaw undetermined (the two points lie on one vertical line)
MIN_HORIZONTAL_FRACTION = 1e-3


def simy3_from_two_points(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """Sim_y(3) parameters ``T_dst_src`` of each of N hypotheses from two correspondences.

    ``src``, ``dst``: (N, 2, 3) points, pair k of hypothesis n is ``src[n, k] -> dst[n, k]``, both in
    gravity frames (any units; metres for metric sets).  Returns ``(params, valid)``: (N, 5)
    ``[tx, ty, tz, yaw, log s]`` with ``with_scale``, else (N, 4) with s = 1 (``g3t_ros.geometry.simy3``'s
    layout), and (N,) bool, False where the pair is degenerate (coincident points or both on one
    vertical line; those rows hold zeros)."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.ndim != 3 or src.shape[1:] != (2, 3) or dst.shape != src.shape:
        raise ShapeMismatchError(f"need (N, 2, 3) src and dst, got {src.shape} and {dst.shape}")
    d_src, d_dst = src[:, 1] - src[:, 0], dst[:, 1] - dst[:, 0]
    norm_src, norm_dst = np.linalg.norm(d_src, axis=1), np.linalg.norm(d_dst, axis=1)
    horizontal_src = np.hypot(d_src[:, 0], d_src[:, 2])
    horizontal_dst = np.hypot(d_dst[:, 0], d_dst[:, 2])
    valid = ((horizontal_src > MIN_HORIZONTAL_FRACTION * norm_src)
             & (horizontal_dst > MIN_HORIZONTAL_FRACTION * norm_dst) & (norm_src > 0) & (norm_dst > 0))
    yaw = np.arctan2(d_src[:, 2] * d_dst[:, 0] - d_src[:, 0] * d_dst[:, 2],
                     d_src[:, 0] * d_dst[:, 0] + d_src[:, 2] * d_dst[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(valid, norm_dst / np.where(valid, norm_src, 1.0), 1.0) if with_scale else np.ones(len(src))
    mu_src, mu_dst = src.mean(axis=1), dst.mean(axis=1)
    c, s = np.cos(yaw), np.sin(yaw)
    rotated = np.stack([c * mu_src[:, 0] + s * mu_src[:, 2], mu_src[:, 1], -s * mu_src[:, 0] + c * mu_src[:, 2]],
                       axis=1)
    t = mu_dst - scale[:, None] * rotated
    parts = [t, yaw[:, None]] + ([np.log(scale)[:, None]] if with_scale else [])
    params = np.concatenate(parts, axis=1)
    params[~valid] = 0.0
    return params, valid


def apply_params(params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, M, 3) ``points`` (M, 3) through each of N Sim_y(3) parameter rows (N, 4 | 5)."""
    params = np.asarray(params, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    scale = np.exp(params[:, 4]) if params.shape[1] == 5 else np.ones(len(params))
    c, s = np.cos(params[:, 3])[:, None], np.sin(params[:, 3])[:, None]
    x, y, z = points[None, :, 0], points[None, :, 1], points[None, :, 2]
    out = np.stack([c * x + s * z, np.broadcast_to(y, c.shape[:1] + y.shape[1:]), -s * x + c * z], axis=-1)
    return scale[:, None, None] * out + params[:, None, :3]
