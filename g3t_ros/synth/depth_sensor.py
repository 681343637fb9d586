"""What a structured-light depth camera makes of an exact depth image: holes, noise, quantisation.

Depth is metres along the optical axis (TUM), NaN where the sensor reads nothing.  The camera is
OpenCV optical (x right, y down, z forward); K the (3, 3) pinhole matrix.  The parameters are
fields of ``sensor.SensorModel``.
"""
from __future__ import annotations

import cv2
import numpy as np

from g3t_ros.synth.sensor import SensorModel

_GREY = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R 601 luma weights of R, G, B


def depth_sigma(z: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Axial noise std (m) at depth ``z`` (m): sigma0 + k (max(z, z0) - z0)^2."""
    sigma0, k, z0 = sensor.depth_noise_m
    return sigma0 + k * np.square(np.maximum(z, z0) - z0)


def quantise_depth(z: np.ndarray, step_per_m: float) -> np.ndarray:
    """Depths on the disparity grid 1 / (c n), n whole (c = ``step_per_m``): neighbouring levels
    at depth z are 1 / (c n (n + 1)), about c z^2, apart."""
    n = np.maximum(np.rint(1.0 / (step_per_m * z)), 1.0)
    return (1.0 / (step_per_m * n)).astype(z.dtype)


def edge_holes(depth: np.ndarray, jump: float, width_px: int) -> np.ndarray:
    """(H, W) bool: pixels on either side of a depth discontinuity (a step between 4-neighbours
    larger than ``jump`` x the nearer depth), widened to ``width_px`` pixels on each side."""
    mask = np.zeros(depth.shape, np.uint8)
    for axis in (0, 1):
        a, b = (depth[:-1], depth[1:]) if axis == 0 else (depth[:, :-1], depth[:, 1:])
        step = np.abs(a - b) > jump * np.minimum(a, b)
        if axis == 0:
            mask[:-1] |= step
            mask[1:] |= step
        else:
            mask[:, :-1] |= step
            mask[:, 1:] |= step
    if width_px > 1:
        mask = cv2.dilate(mask, np.ones((2 * width_px - 1, 2 * width_px - 1), np.uint8))
    return mask.astype(bool)


def incidence_cos(face: np.ndarray, normals_world: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) cosine of the angle between each pixel's ray and the normal of the face it sees
    (``face`` (H, W) ids into ``normals_world`` (F, 3))."""
    h, w = face.shape
    n_cam = (normals_world @ R_world_cam).astype(np.float32)[face]  # R_cam_world n, per pixel
    x = ((np.arange(w) - K[0, 2]) / K[0, 0]).astype(np.float32)
    y = ((np.arange(h) - K[1, 2]) / K[1, 1]).astype(np.float32)
    dot = n_cam[..., 0] * x[None, :] + n_cam[..., 1] * y[:, None] + n_cam[..., 2]
    return np.abs(dot) / np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


def border_mask(shape: tuple[int, int], fractions: tuple) -> np.ndarray:
    """(H, W) bool: the (left, top, right, bottom) fractions of the image at its borders."""
    h, w = shape
    left, top, right, bottom = (int(round(f * n)) for f, n in zip(fractions, (w, h, w, h)))
    mask = np.zeros(shape, bool)
    mask[:, :left] = True
    mask[:, w - right:] = True  # w - 0 = w: an empty slice
    mask[:top] = True
    mask[h - bottom:] = True
    return mask


def record_depth(depth: np.ndarray, face: np.ndarray, rgb: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray,
                 normals_world: np.ndarray, sensor: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 depth as ``sensor`` reads the exact ``depth`` (with the ``face`` ids and
    exact colour ``rgb`` of the same render, seen from rotation R_world_cam): noise, then
    quantisation, then holes (NaN) at edges, on dark and grazing surfaces, at the borders and
    outside the sensor's range."""
    z = depth.astype(np.float32, copy=True)
    if sensor.depth_noise_m[0] > 0 or sensor.depth_noise_m[1] > 0:
        z += (depth_sigma(z, sensor) * rng.standard_normal(z.shape)).astype(np.float32)
    if sensor.disparity_step_per_m > 0:
        z = quantise_depth(np.maximum(z, np.float32(1e-3)), sensor.disparity_step_per_m)
    holes = (z < sensor.depth_range_m[0]) | (z > sensor.depth_range_m[1])
    if sensor.edge_hole_px > 0:
        holes |= edge_holes(depth, sensor.edge_jump, sensor.edge_hole_px)
    if sensor.dark_hole_level > 0:
        holes |= (rgb.astype(np.float32) @ _GREY) < sensor.dark_hole_level
    if sensor.grazing_hole_deg < 90:
        holes |= incidence_cos(face, normals_world, R_world_cam, K) < np.cos(np.deg2rad(sensor.grazing_hole_deg))
    if any(sensor.border_holes):
        holes |= border_mask(depth.shape, sensor.border_holes)
    z[holes] = np.nan
    return z
