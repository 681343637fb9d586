"""The published preprocessing (VGGT's load_and_preprocess_images, crop mode) on real TUM
images: bit-exact against its formula, RGBA over white, portrait crops, and the pixel map
(CropResize) consistent with Pillow's resampling."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from g3t_ros.io.image_sources import read_rgb
from g3t_ros.io.tum_folder import read_rgb_png
from g3t_ros.model.preprocess import crop_resize_for, preprocess_images


def published_formula(img: Image.Image) -> np.ndarray:
    """The published crop mode as its docstring and code state it: Pillow RGB (RGBA over white),
    BICUBIC to width 518 and height round(h * 518 / w / 14) * 14, / 255 in float32, centre crop of
    the height to at most 518.  (3, h, w) float32."""
    if img.mode == "RGBA":
        img = Image.alpha_composite(Image.new("RGBA", img.size, (255, 255, 255, 255)), img)
    img = img.convert("RGB")
    width, height = img.size
    new_h = round(height * (518 / width) / 14) * 14
    arr = np.asarray(img.resize((518, new_h), Image.Resampling.BICUBIC)).astype(np.float32) / np.float32(255)
    arr = arr.transpose(2, 0, 1)
    if new_h > 518:
        top = (new_h - 518) // 2
        arr = arr[:, top:top + 518]
    return arr


@pytest.fixture(scope="module")
def tum_images(tum_rpy):
    return sorted((tum_rpy / "rgb").glob("*.png"))[::50]


def test_bit_exact_on_tum_images(tum_images):
    assert len(tum_images) >= 4
    pre = preprocess_images([read_rgb(p) for p in tum_images])
    assert pre.images.shape == (len(tum_images), 3, 392, 518)
    for i, path in enumerate(tum_images):
        with Image.open(path) as img:
            np.testing.assert_array_equal(pre.images[i], published_formula(img))
        # the TUM folder reader (OpenCV) decodes the same pixels, so chunks from TUM folders match too
        np.testing.assert_array_equal(read_rgb_png(path), read_rgb(path))
    np.testing.assert_array_equal(pre.images * np.float32(255), pre.colors.transpose(0, 3, 1, 2).astype(np.float32))


def test_rgba_grey_and_portrait_images(tum_images, tmp_path):
    rgb = read_rgb(tum_images[0])
    h, w = rgb.shape[:2]
    alpha = np.tile(np.linspace(0, 255, w).astype(np.uint8), (h, 1))
    rgba_path, grey_path, tall_path = tmp_path / "rgba.png", tmp_path / "grey.png", tmp_path / "tall.png"
    Image.fromarray(np.dstack([rgb, alpha]), "RGBA").save(rgba_path)
    Image.fromarray(rgb[..., 1], "L").save(grey_path)
    Image.fromarray(np.ascontiguousarray(rgb.transpose(1, 0, 2))).save(tall_path)  # 480 x 640, portrait
    composite = read_rgb(rgba_path).astype(float)
    over_white = rgb * (alpha[..., None] / 255.0) + 255.0 * (1 - alpha[..., None] / 255.0)
    assert np.abs(composite - over_white).max() <= 1.0
    np.testing.assert_array_equal(read_rgb(grey_path), np.repeat(rgb[..., 1:2], 3, axis=2))
    for path in (rgba_path, grey_path, tall_path):
        pre = preprocess_images([read_rgb(path)])
        with Image.open(path) as img:
            np.testing.assert_array_equal(pre.images[0], published_formula(img))
    tall = preprocess_images([read_rgb(tall_path)])
    assert tall.images.shape == (1, 3, 518, 518) and tall.maps[0].crop_top == (686 - 518) // 2


def test_pixel_map_matches_the_resampling():
    """A Gaussian blob at a known sub-pixel position of a 640x480 (and a 480x640, cropped) image
    lands, after the resize, where CropResize.pixels_to_network puts it."""
    for h, w, centre in ((480, 640, (203.3, 151.7)), (640, 480, (260.6, 333.2))):
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        blob = 250 * np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * 9.0 ** 2))
        pre = preprocess_images([np.repeat(np.round(blob).astype(np.uint8)[..., None], 3, axis=2)])
        net = pre.images[0, 0].astype(np.float64)
        vn, un = np.mgrid[0:net.shape[0], 0:net.shape[1]]
        found = np.array([(un * net).sum(), (vn * net).sum()]) / net.sum()
        expected = crop_resize_for(h, w).pixels_to_network(np.array(centre))
        np.testing.assert_allclose(found, expected, atol=0.02)
