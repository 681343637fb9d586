"""Lens undistortion of a registered colour + depth pair (OpenCV's plumb-bob model).

``distortion`` holds (k1, k2, p1, p2, k3) for the colour camera with intrinsics K at the image
size; the undistorted images are pinhole images with the same K, so every pixel ray is
K^-1 [u, v, 1] afterwards.  The depth image is registered to the distorted colour image, so it is
resampled with the same map (nearest neighbour: depth is never blended across an edge).  Pixels
that the map takes from outside the image become black / NaN.
"""
from __future__ import annotations

import functools

import cv2
import numpy as np


def has_distortion(distortion) -> bool:
    return distortion is not None and bool(np.any(np.asarray(distortion, dtype=np.float64) != 0))


@functools.lru_cache(maxsize=8)
def _maps(K: tuple, distortion: tuple, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    K_arr = np.array(K, dtype=np.float64).reshape(3, 3)
    return cv2.initUndistortRectifyMap(K_arr, np.array(distortion, dtype=np.float64), None, K_arr, (w, h),
                                       cv2.CV_32FC1)


def undistort_rgbd(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, distortion) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 colour and (H, W) float32 depth (metres, NaN or 0 = none) -> the same,
    undistorted; returned unchanged when ``distortion`` is None or all zero."""
    if not has_distortion(distortion):
        return rgb, depth
    h, w = rgb.shape[:2]
    map_x, map_y = _maps(tuple(np.asarray(K, dtype=np.float64).ravel()),
                         tuple(np.asarray(distortion, dtype=np.float64).ravel()), h, w)
    rgb_u = cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    depth_u = cv2.remap(depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return rgb_u, depth_u
