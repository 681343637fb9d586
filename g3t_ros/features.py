"""ORB features of a keyframe, extracted once and shared by everything that matches it (the loop
detector's geometric verification, the rgbd backend's tracking), and the matcher they share.

One setup for every consumer: OpenCV's ORB defaults (8 pyramid levels, scale 1.2, FAST threshold
20) with a budget of ``n_features`` keypoints on the grey image of the whole frame.  A keyframe
carries its features (``Frame.orb_features``): those of the image its backend tracks when the
backend's ``prepare`` extracted them (rgbd: the undistorted image), else those of the image as
delivered.  Keypoints ``uv`` are (x, y) pixels of that image, float32; descriptors are 256-bit
(32 uint8), matched by Hamming distance.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

ORB_FEATURES = 800  # keypoints per frame, the default of both consumers


@dataclass(frozen=True)
class OrbFeatures:
    """ORB features of one image: uv (M, 2) float32 pixels, desc (M, 32) uint8 (M may be 0), at a
    budget of ``n_features``; ``lens`` names the undistortion the image had (the producer's key,
    e.g. its K and distortion coefficients), None for the image as delivered."""

    uv: np.ndarray
    desc: np.ndarray
    n_features: int
    lens: tuple | None = None

    @property
    def count(self) -> int:
        return int(self.uv.shape[0])


class OrbExtractor:
    """ORB with a fixed feature budget; thread-safe (one OpenCV detector per calling thread)."""

    def __init__(self, n_features: int = ORB_FEATURES):
        self.n_features = int(n_features)
        self._local = threading.local()

    def __call__(self, gray: np.ndarray, lens: tuple | None = None) -> OrbFeatures:
        """Features of an (H, W) uint8 grey image (undistorted as ``lens`` names)."""
        orb = getattr(self._local, "orb", None)
        if orb is None:
            orb = self._local.orb = cv2.ORB_create(nfeatures=self.n_features)
        keypoints, desc = orb.detectAndCompute(gray, None)
        if desc is None or not keypoints:
            uv, desc = np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        else:
            uv = cv2.KeyPoint_convert(keypoints).reshape(-1, 2).astype(np.float32, copy=False)
        return OrbFeatures(uv, desc, self.n_features, lens)

    def of_rgb(self, rgb: np.ndarray) -> OrbFeatures:
        """Features of an (H, W, 3) uint8 RGB image as delivered (no undistortion)."""
        return self(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))


def mutual_nearest(desc_src: np.ndarray, desc_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cross-checked nearest neighbours of (n, 32) and (m, 32) uint8 ORB descriptors under the
    Hamming distance (``cv2.BFMatcher(NORM_HAMMING, crossCheck=True)``, which runs without the
    GIL): (src indices ascending, their dst indices), the pairs that are each other's nearest."""
    if len(desc_src) == 0 or len(desc_dst) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    matches = _matcher().match(np.ascontiguousarray(desc_src), np.ascontiguousarray(desc_dst))
    pairs = np.array(sorted((m.queryIdx, m.trainIdx) for m in matches), dtype=np.intp).reshape(-1, 2)
    return pairs[:, 0], pairs[:, 1]


_MATCHERS = threading.local()


def _matcher() -> cv2.BFMatcher:
    """One cross-checking Hamming matcher per thread."""
    matcher = getattr(_MATCHERS, "bf", None)
    if matcher is None:
        matcher = _MATCHERS.bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    return matcher
