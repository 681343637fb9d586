"""sensor_msgs/Image encodings <-> numpy arrays.

Colour encodings (rgb8, bgr8, rgba8, bgra8, mono8) decode to (H, W, 3) uint8 in RGB order
(alpha dropped, mono replicated).  Depth encodings decode to (H, W) float32 metres with NaN
where there is no reading: 16UC1 holds millimetres (0 = no reading), 32FC1 metres (0, NaN,
inf and negative values = no reading).  Rows may be padded (``step`` >= width * pixel size).
"""
from __future__ import annotations

import numpy as np

from g3t_ros.io.errors import ImageDecodeError, UnsupportedEncodingError

# encoding -> (numpy dtype of one channel, channels)
_LAYOUT: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "mono8": ("u1", 1),
    "16UC1": ("u2", 1),
    "32FC1": ("f4", 1),
}
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "32FC1")
MM_PER_M = 1000.0


def _layout(encoding: str) -> tuple[str, int]:
    try:
        return _LAYOUT[encoding]
    except KeyError:
        raise UnsupportedEncodingError(
            f"unsupported image encoding {encoding!r}; supported: {', '.join(_LAYOUT)}"
        ) from None


def is_depth_encoding(encoding: str) -> bool:
    """True for the depth encodings (16UC1, 32FC1); raises for unknown encodings."""
    _layout(encoding)
    return encoding in DEPTH_ENCODINGS


def decode_image(encoding: str, height: int, width: int, step: int, data, is_bigendian: bool = False) -> np.ndarray:
    """Message fields -> (H, W, 3) uint8 RGB (colour) or (H, W) float32 metres, NaN = invalid (depth)."""
    kind, channels = _layout(encoding)
    dtype = np.dtype(kind).newbyteorder(">" if is_bigendian else "<")
    height, width, step = int(height), int(width), int(step)
    row_bytes = width * channels * dtype.itemsize
    buf = data.view(np.uint8).ravel() if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
    needed = step * (height - 1) + row_bytes
    if height <= 0 or width <= 0 or step < row_bytes or buf.size < needed:
        raise ImageDecodeError(
            f"{encoding} image {width}x{height} needs step >= {row_bytes} and >= {max(needed, 0)} bytes; "
            f"got step {step} and {buf.size} bytes"
        )
    rows = np.lib.stride_tricks.as_strided(buf, shape=(height, row_bytes), strides=(step, 1))
    pixels = rows.copy().view(dtype).reshape(height, width, channels)  # owned and writable
    if encoding == "16UC1":
        depth = pixels[..., 0].astype(np.float32) / np.float32(MM_PER_M)
        depth[pixels[..., 0] == 0] = np.nan
        return depth
    if encoding == "32FC1":
        depth = pixels[..., 0].astype(np.float32)
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
        return depth
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=2)
    rgb = pixels[..., :3]
    if encoding.startswith("bgr"):
        rgb = rgb[..., ::-1]
    return np.ascontiguousarray(rgb)


def encode_image(array: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """(H, W, 3) uint8 RGB or (H, W) metres -> (little-endian data bytes, step) in ``encoding``.

    Depth: no reading (NaN, inf, <= 0) is written as NaN in 32FC1 (REP 118, the TUM bags) and
    as 0 in 16UC1, which rounds to millimetres and clips at 65535 mm.  mono8 accepts (H, W) uint8
    or (H, W, 3) RGB (converted to luma, ITU-R 601).
    """
    kind, channels = _layout(encoding)
    array = np.asarray(array)
    if encoding in DEPTH_ENCODINGS:
        if array.ndim != 2:
            raise ImageDecodeError(f"{encoding} needs an (H, W) depth array, got shape {array.shape}")
        metres = array.astype(np.float32)
        valid = np.isfinite(metres) & (metres > 0)
        if encoding == "32FC1":
            out = np.where(valid, metres, np.float32(np.nan)).astype("<f4")
        else:
            mm = np.clip(np.round(np.where(valid, metres, 0.0) * MM_PER_M), 0, 65535)
            out = mm.astype("<u2")
    else:
        if array.dtype != np.uint8:
            raise ImageDecodeError(f"{encoding} needs uint8 pixels, got {array.dtype}")
        if encoding == "mono8":
            if array.ndim == 3 and array.shape[2] == 3:
                import cv2

                array = cv2.cvtColor(np.ascontiguousarray(array), cv2.COLOR_RGB2GRAY)
            if array.ndim != 2:
                raise ImageDecodeError(f"mono8 needs an (H, W) or (H, W, 3) array, got shape {array.shape}")
            out = array
        else:
            if array.ndim != 3 or array.shape[2] != 3:
                raise ImageDecodeError(f"{encoding} needs an (H, W, 3) RGB array, got shape {array.shape}")
            out = array[..., ::-1] if encoding.startswith("bgr") else array
            if channels == 4:
                alpha = np.full(out.shape[:2] + (1,), 255, np.uint8)
                out = np.concatenate([out, alpha], axis=2)
    out = np.ascontiguousarray(out)
    return out.tobytes(), int(out.shape[1] * channels * np.dtype(kind).itemsize)
