"""The published preprocessing (VGGT's ``load_and_preprocess_images``, crop mode): resize with
Pillow's BICUBIC filter to width 518 and height round(h * 518 / w / 14) * 14 (keeping the aspect
ratio), scale to [0, 1] (float32, / 255), then centre-crop the height to at most 518.
TUM 640x480 -> 518x392.  For image files read as published (``g3t_ros.io.image_sources.read_rgb``)
the network input is bit-identical to the published loader's.

Pixel convention: integer pixel coordinates at pixel centres (as OpenCV, Pillow's resampling
and VGGT's unprojection use), so a resize by s maps u -> (u + 0.5) s - 0.5.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from PIL import Image

NETWORK_WIDTH = 518
PATCH = 14


class PreprocessError(ValueError):
    """Images that cannot go through the network together."""


@dataclass(frozen=True)
class CropResize:
    """The map from an original image (src_hw) to the network image (net_hw): scale by
    (scale_x, scale_y), then drop ``crop_top`` rows."""

    src_hw: tuple[int, int]
    net_hw: tuple[int, int]
    scale_x: float
    scale_y: float
    crop_top: int

    def pixels_to_network(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack(((uv[..., 0] + 0.5) * self.scale_x - 0.5,
                         (uv[..., 1] + 0.5) * self.scale_y - 0.5 - self.crop_top), axis=-1)

    def pixels_to_original(self, uv_net: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_net, dtype=np.float64)
        return np.stack(((uv[..., 0] + 0.5) / self.scale_x - 0.5,
                         (uv[..., 1] + 0.5 + self.crop_top) / self.scale_y - 0.5), axis=-1)

    def _affine(self) -> np.ndarray:
        """A (3, 3) with [u_net, v_net, 1] = A [u, v, 1]."""
        return np.array([[self.scale_x, 0.0, 0.5 * self.scale_x - 0.5],
                         [0.0, self.scale_y, 0.5 * self.scale_y - 0.5 - self.crop_top],
                         [0.0, 0.0, 1.0]])

    def K_to_network(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics of the original image -> intrinsics of the network image."""
        return self._affine() @ np.asarray(K, dtype=np.float64)

    def K_to_original(self, K_net: np.ndarray) -> np.ndarray:
        """Intrinsics at network resolution (e.g. from the predicted fov) -> original image."""
        return np.linalg.solve(self._affine(), np.asarray(K_net, dtype=np.float64))


def crop_resize_for(height: int, width: int, net_width: int = NETWORK_WIDTH, patch: int = PATCH) -> CropResize:
    """The VGGT crop-mode map for an image of height x width pixels."""
    if height < 1 or width < 1:
        raise PreprocessError(f"empty image {height}x{width}")
    resized_h = int(round(height * (net_width / width) / patch)) * patch
    if resized_h < patch:
        raise PreprocessError(f"image {width}x{height} is too wide to keep one patch row at width {net_width}")
    net_h = min(resized_h, net_width)
    return CropResize((int(height), int(width)), (net_h, net_width), net_width / width,
                      resized_h / height, (resized_h - net_h) // 2)


@dataclass
class Preprocessed:
    images: np.ndarray            # (N, 3, h, w) float32 in [0, 1]
    colors: np.ndarray            # (N, h, w, 3) uint8
    maps: list[CropResize]        # one per image

    @property
    def net_hw(self) -> tuple[int, int]:
        return self.maps[0].net_hw


def preprocess_images(rgbs: Sequence[np.ndarray]) -> Preprocessed:
    """(H_i, W_i, 3) uint8 RGB images -> network inputs.  Images of different sizes are fine as
    long as they map to the same network size (same aspect ratio after rounding); otherwise
    PreprocessError names the sizes."""
    if len(rgbs) == 0:
        raise PreprocessError("no images")
    maps, colors = [], []
    for i, rgb in enumerate(rgbs):
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PreprocessError(f"image {i} must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        m = crop_resize_for(rgb.shape[0], rgb.shape[1])
        if maps and m.net_hw != maps[0].net_hw:
            raise PreprocessError(
                f"images of different shapes in one chunk: image 0 is {maps[0].src_hw[1]}x{maps[0].src_hw[0]} "
                f"-> network {maps[0].net_hw[1]}x{maps[0].net_hw[0]}, image {i} is {rgb.shape[1]}x{rgb.shape[0]} "
                f"-> {m.net_hw[1]}x{m.net_hw[0]}; use one aspect ratio per chunk")
        resized_h = int(round(m.src_hw[0] * m.scale_y))
        resized = Image.fromarray(np.ascontiguousarray(rgb)).resize((m.net_hw[1], resized_h), Image.Resampling.BICUBIC)
        out = np.asarray(resized)
        colors.append(out[m.crop_top:m.crop_top + m.net_hw[0]])
        maps.append(m)
    colors_arr = np.ascontiguousarray(np.stack(colors))
    images = colors_arr.transpose(0, 3, 1, 2).astype(np.float32) / 255.0
    return Preprocessed(images=images, colors=colors_arr, maps=maps)
