"""Dense RGB-D alignment of two frames from an initial pose: photometric + geometric Gauss-Newton.

For source pixels p with depth, lifted to X = z K^-1 [u, v, 1] in the source camera, and the
current estimate T = T_dst_src (x_dst = T x_src), Y = T X and its projection q = pi(Y):

  photometric  r_I = I_dst(q) - I_src(p)            intensity in [0, 1], scale ``sigma_intensity``
  geometric    r_Z = Z_dst(q) - Y_z                  metres, scale sigma(z) of both readings (Kinect
                                                     model, ``unproject.kinect_sigma``)

Both residuals are normalised by their scale and Huber-weighted; a pixel whose depth residual
exceeds ``occlusion_sigmas`` scales (occlusion, a moving object) drops out for that iteration.
The update is a left perturbation T <- exp(xi) T, xi = (v, w), solved from the normal equations;
coarse to fine over an image pyramid (``levels``: pyramid levels used, coarsest first; level l
halves the image l times).  Camera frames are OpenCV optical; pixel coordinates are at pixel
centres (K of level l maps u -> (u + 0.5) / 2^l - 0.5).

Pixels at depth edges (the depth changes by more than ``EDGE_SLOPE`` of itself per pixel) are
neither selected nor sampled: averaging or interpolating across an edge gives depths of neither
side.
``prepare_frame`` builds the pyramid of one frame once (it serves as source and as destination);
``align`` registers two prepared frames.  All arrays are float32 except the 6x6 systems.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from g3t_ros.backends.unproject import kinect_sigma

HUBER_K = 1.345  # Huber threshold in normalised residual units (95 % efficiency for Gaussian noise)
EDGE_SLOPE = 0.02  # a depth that changes by more than this fraction per pixel is an edge: not sampled
OCCLUSION_SIGMAS = 8.0  # a depth residual beyond this many noise sigmas is an occlusion: not used
STEP_TOLERANCE = 1e-5  # a level stops when no step component exceeds this (m, rad)


@dataclass(frozen=True)
class DenseLevel:
    """One pyramid level of a frame: depth (NaN = none), intensity and their x / y gradients (per
    pixel) in one image, the intrinsics at this level, and the source points selected."""

    image: np.ndarray         # (h, w, 6) float32: Z, dZ/du, dZ/dv, I, dI/du, dI/dv (NaN = undefined)
    K: np.ndarray             # (3, 3) float64
    points: np.ndarray        # (n, 3) float32 selected source points X (camera frame, metres)
    point_intensity: np.ndarray  # (n,) float32 I at those pixels


@dataclass(frozen=True)
class DenseFrame:
    """A frame prepared for dense alignment: ``levels[l]`` is pyramid level l (None if unused)."""

    levels: tuple[DenseLevel | None, ...]


@dataclass(frozen=True)
class DenseResult:
    T_dst_src: np.ndarray     # (4, 4) float64
    inliers: int              # pixels used at the finest level's last iteration
    points: int               # pixels selected at the finest level


def _downsample(image: np.ndarray) -> np.ndarray:
    """Halve an (h, w) float32 image by 2 x 2 means (odd edges dropped); NaN spreads, so a depth
    block with a missing reading is missing."""
    h, w = image.shape[0] // 2, image.shape[1] // 2
    return cv2.resize(image[:2 * h, :2 * w], (w, h), interpolation=cv2.INTER_AREA)


def _with_gradients(image: np.ndarray) -> np.ndarray:
    """(h, w) -> (h, w, 3): the image and its central-difference gradients (NaN at the border and
    next to NaN)."""
    out = np.full(image.shape + (3,), np.nan, np.float32)
    out[..., 0] = image
    out[:, 1:-1, 1] = 0.5 * (image[:, 2:] - image[:, :-2])
    out[1:-1, :, 2] = 0.5 * (image[2:] - image[:-2])
    return out


def _level_K(K: np.ndarray, level: int) -> np.ndarray:
    s = 0.5 ** level
    return np.array([[K[0, 0] * s, 0.0, (K[0, 2] + 0.5) * s - 0.5],
                     [0.0, K[1, 1] * s, (K[1, 2] + 0.5) * s - 0.5],
                     [0.0, 0.0, 1.0]])


def levels_for_widths(width: int, widths) -> tuple[int, ...]:
    """Pyramid levels (coarsest first) whose widths come nearest to ``widths`` for an image
    ``width`` pixels wide (level l is width / 2^l; never below level 0)."""
    levels = [max(0, int(round(np.log2(width / w)))) for w in sorted(widths)]
    return tuple(dict.fromkeys(levels))  # distinct, in order


def prepare_frame(gray: np.ndarray, depth: np.ndarray, K: np.ndarray, levels=(2, 1), max_points: int = 6000,
                  min_gradient: float = 0.01) -> DenseFrame:
    """Pyramid of one frame: ``gray`` (H, W) uint8, ``depth`` (H, W) float32 metres (0 or NaN =
    none), ``K`` at (H, W).  At each used level, the source points are the pixels with depth whose
    intensity gradient exceeds ``min_gradient`` (per pixel, intensity in [0, 1]), thinned evenly
    to at most ``max_points``."""
    image = gray.astype(np.float32) * np.float32(1.0 / 255.0)
    z = np.where(depth > 0, depth, np.nan).astype(np.float32)
    out: list[DenseLevel | None] = []
    for level in range(max(levels) + 1):
        if level:
            image, z = _downsample(image), _downsample(z)
        if level not in levels:
            out.append(None)
            continue
        Kl = _level_K(K, level)
        both = np.concatenate([_with_gradients(z), _with_gradients(image)], axis=2)
        grad = np.hypot(both[..., 4], both[..., 5])
        with np.errstate(invalid="ignore"):
            smooth = np.abs(both[..., 1]) + np.abs(both[..., 2]) <= EDGE_SLOPE * z  # False at edges and NaN
        rows, cols = np.nonzero(smooth & (grad > min_gradient))
        if rows.size > max_points:
            keep = np.linspace(0, rows.size - 1, max_points).astype(np.intp)
            rows, cols = rows[keep], cols[keep]
        zs = z[rows, cols]
        X = np.stack([(cols - Kl[0, 2]) / Kl[0, 0] * zs, (rows - Kl[1, 2]) / Kl[1, 1] * zs, zs], axis=1)
        out.append(DenseLevel(both, Kl, X.astype(np.float32), image[rows, cols]))
    return DenseFrame(tuple(out))


def _sample(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples (n, c) of an (h, w, c) float32 image at float32 pixel coordinates; NaN rows
    where (u, v) lies outside the image."""
    h, w = image.shape[:2]
    out = cv2.remap(image, u.reshape(-1, 1), v.reshape(-1, 1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).reshape(-1, image.shape[2])
    out[~((u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1))] = np.nan
    return out


def _huber(r: np.ndarray) -> tuple[np.ndarray, float]:
    """IRLS weights min(1, k / |r|) of normalised residuals and the Huber cost they minimise,
    sum of r^2 (|r| <= k) and 2 k |r| - k^2 (|r| > k)."""
    a = np.abs(r)
    inlier = a <= HUBER_K
    weights = np.where(inlier, 1.0, HUBER_K / np.maximum(a, 1e-12)).astype(np.float32)
    cost = np.where(inlier, a * a, 2.0 * HUBER_K * a - HUBER_K ** 2)
    return weights, float(cost.sum())


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential of xi = (v, w), left-perturbation convention (first order in v is exact
    enough for the small steps of Gauss-Newton)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[3:]).as_matrix()
    T[:3, 3] = xi[:3]
    return T


def _normal_equations(src: DenseLevel, dst: DenseLevel, T: np.ndarray, sigma_intensity: float):
    """(H (6, 6), g (6,), inliers, Huber cost) at one level for pose T, over each overlapping
    pixel's depth and intensity residuals, or None when fewer than 12 pixels overlap."""
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    Y = src.points @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.float32(1.0) / Y[:, 2]
        fx, fy = np.float32(dst.K[0, 0]), np.float32(dst.K[1, 1])
        u = fx * Y[:, 0] * inv_z + np.float32(dst.K[0, 2])
        v = fy * Y[:, 1] * inv_z + np.float32(dst.K[1, 2])
        S = _sample(dst.image, u, v)  # Z, dZ/du, dZ/dv, I, dI/du, dI/dv at the projections
        r_z = S[:, 0] - Y[:, 2]
        sigma_z = np.sqrt(kinect_sigma(S[:, 0]) ** 2 + kinect_sigma(Y[:, 2]) ** 2)
        ok = ((Y[:, 2] > 1e-3) & (np.abs(r_z) < OCCLUSION_SIGMAS * sigma_z)
              & (np.abs(S[:, 1]) + np.abs(S[:, 2]) <= EDGE_SLOPE * S[:, 0]) & np.isfinite(S[:, 3:]).all(axis=1))
    idx = np.flatnonzero(ok)
    if idx.size < 12:
        return None
    Y, iz, S = Y[idx], inv_z[idx], S[idx]
    X_, Y_ = Y[:, 0], Y[:, 1]
    # d(u, v) / d xi for the left perturbation xi = (v, w): dY/dv = I, dY/dw = -[Y]x
    xz, yz = X_ * iz, Y_ * iz
    zero = np.zeros_like(iz)
    J_u = np.stack([fx * iz, zero, -fx * xz * iz, -fx * xz * yz, fx * (1 + xz * xz), -fx * yz], axis=1)
    J_v = np.stack([zero, fy * iz, -fy * yz * iz, -fy * (1 + yz * yz), fy * xz * yz, fy * xz], axis=1)
    J_zdepth = np.stack([zero, zero, zero + 1, Y_, -X_, zero], axis=1)  # d Y_z / d xi
    s_z, s_i = sigma_z[idx], np.float32(sigma_intensity)
    r = np.concatenate([r_z[idx] / s_z, (S[:, 3] - src.point_intensity[idx]) / s_i])
    J = np.concatenate([(S[:, 1:2] * J_u + S[:, 2:3] * J_v - J_zdepth) / s_z[:, None],
                        (S[:, 4:5] * J_u + S[:, 5:6] * J_v) / s_i])
    w, cost = _huber(r)
    Jw = J * w[:, None]
    return (Jw.T @ J).astype(np.float64), (Jw.T @ r).astype(np.float64), int(idx.size), cost


def align(src: DenseFrame, dst: DenseFrame, T_init: np.ndarray, iterations=(6, 4),
          sigma_intensity: float = 0.2) -> DenseResult | None:
    """Refine ``T_init`` (T_dst_src) coarse to fine with Levenberg-Marquardt: ``iterations[k]``
    systems at the k-th used level (coarsest first); a step that raises the robust cost (a pixel
    that leaves the overlap counts as a residual at the Huber threshold) is taken back and the
    damping raised.  None when a level keeps too few pixels (no overlap)."""
    T = np.asarray(T_init, dtype=np.float64).copy()
    used = [k for k in range(len(src.levels) - 1, -1, -1) if src.levels[k] is not None and dst.levels[k] is not None]
    used = used[:len(iterations)]
    if not used:
        return None
    for level, n_iter in zip(used, iterations):
        s, d = src.levels[level], dst.levels[level]
        n_points = s.points.shape[0]

        def evaluate(pose, s=s, d=d, n_points=n_points):  # this level's
            out = _normal_equations(s, d, pose, sigma_intensity)
            if out is None:
                return None, np.inf
            return out, out[3] + 2 * HUBER_K ** 2 * (n_points - out[2])  # depth + intensity at the threshold

        system, cost = evaluate(T)
        if system is None:
            return None
        damping = 1e-4
        for _ in range(n_iter):
            H, g = system[0], system[1]
            xi = -np.linalg.solve(H + damping * np.diag(np.diag(H)) + 1e-9 * np.eye(6), g)
            T_new = _exp_se3(xi) @ T
            new_system, new_cost = evaluate(T_new)
            if new_system is not None and new_cost <= cost:
                T, system, cost = T_new, new_system, new_cost
                damping = max(damping / 3.0, 1e-7)
                if np.abs(xi).max() < STEP_TOLERANCE:
                    break
            else:
                damping *= 8.0
    return DenseResult(T, system[2], int(src.levels[used[-1]].points.shape[0]))
