"""Depth image -> pointmap in the camera frame, with a Kinect-like confidence.

Camera frame: OpenCV optical (x right, y down, z forward), metres.  The confidence of a depth
reading z follows the axial noise of a structured-light Kinect (Khoshelham and Elberink 2012,
Nguyen et al. 2012): ``sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` metres, and
``conf = SIGMA_MIN / sigma(max(z, 0.4))``, so conf is 1 at 0.4 m and below, 0.64 at 1 m, 0.09 at
3 m, 0.03 at 5 m.  Invalid readings (NaN, inf, <= 0, outside [min_depth, max_depth]) get conf 0,
depth 0 and point (0, 0, 0): every output array is finite.
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

from g3t_ros.backends.base import BackendError

SIGMA_MIN = 0.0012  # m, axial noise at and below Z_MIN_NOISE
Z_MIN_NOISE = 0.4  # m


def kinect_sigma(z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Axial depth noise (m) of a Kinect reading at depth ``z`` (m); ``out``: optional array to
    write into (may be ``z`` itself)."""
    sigma = np.maximum(z, Z_MIN_NOISE, out=out)
    sigma -= Z_MIN_NOISE
    sigma *= sigma
    sigma *= 0.0019
    sigma += SIGMA_MIN
    return sigma


def depth_confidence(depth: np.ndarray, min_depth: float, max_depth: float,
                     out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(clean depth with 0 where invalid, conf in [0, 1]) both float32, for a (H, W) depth image.
    ``out``: optional pair of (H, W) float32 arrays to write them into."""
    z_in = np.asarray(depth, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z_in) & (z_in > 0) & (z_in >= min_depth) & (z_in <= max_depth)
    z, conf = (np.empty_like(z_in), None) if out is None else out
    z.fill(0)
    np.copyto(z, z_in, where=valid)
    conf = kinect_sigma(z, out=conf)
    np.divide(SIGMA_MIN, conf, out=conf)
    conf *= valid
    return z, conf


@functools.lru_cache(maxsize=8)
def _normalised_coords(fx: float, fy: float, cx: float, cy: float, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Read-only float32 (W,) x/z and (H,) y/z of the pixel centres for one K, cached per K."""
    x = (np.arange(w, dtype=np.float32) - np.float32(cx)) / np.float32(fx)
    y = (np.arange(h, dtype=np.float32) - np.float32(cy)) / np.float32(fy)
    x.flags.writeable = y.flags.writeable = False
    return x, y


def unproject(depth: np.ndarray, K: np.ndarray, T_dst_cam: np.ndarray | None = None,
              out: np.ndarray | None = None) -> np.ndarray:
    """(H, W) clean float32 depth (0 = invalid) -> (H, W, 3) float32 points, in the camera frame
    or, given ``T_dst_cam`` (4, 4), in frame dst; invalid pixels are (0, 0, 0).  ``out``:
    optional (H, W, 3) float32 array to write into.

    The camera points (x z, y z, z) are turned by R in one ``cv2.transform`` pass (invalid
    pixels stay exactly 0) and t is added under the valid mask, without broadcast (H, W, 3)
    arithmetic.
    """
    h, w = depth.shape
    x, y = _normalised_coords(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(h), int(w))
    if out is None:
        out = np.empty((h, w, 3), dtype=np.float32)
    elif out.shape != (h, w, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous ({h}, {w}, 3) float32 array")
    T = np.eye(4) if T_dst_cam is None else np.asarray(T_dst_cam, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float32)
    cv2.transform(cv2.merge([depth * x[None, :], depth * y[:, None], depth]), T[:3, :3], dst=out)
    if np.any(T[:3, 3]):
        cv2.add(out, tuple(T[:3, 3].tolist()), dst=out, mask=(depth > 0).view(np.uint8))
    return out


def depth_to_colour_size(depth: np.ndarray, hw: tuple[int, int], rel_tol: float = 0.01) -> np.ndarray:
    """Resize a registered depth image to the colour size ``hw`` by nearest neighbour.

    Only a uniform rescale is accepted (same aspect ratio within ``rel_tol``, e.g. 320x240 depth
    with 640x480 colour); any other mismatch raises BackendError, since the depth could not be
    registered to the colour pixels.
    """
    h, w = hw
    dh, dw = depth.shape[:2]
    if (dh, dw) == (h, w):
        return depth
    if abs((dw / dh) / (w / h) - 1.0) > rel_tol:
        raise BackendError(f"depth {dw}x{dh} and colour {w}x{h} differ in aspect ratio; "
                           "depth must be registered to the colour image")
    return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
