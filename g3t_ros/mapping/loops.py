"""Loop detection over keyframes: appearance and spatial candidates, verified geometrically.

Per keyframe we keep a global appearance descriptor (a small grey thumbnail, band-passed
and L2 normalised; cosine similarity) and ORB features for verification.  A candidate pair (query i,
earlier j) needs a minimum temporal gap, either appearance similarity above a threshold or (for
metric odometry) camera centres closer than a radius with similar viewing directions, and then a
fundamental-matrix RANSAC with enough inliers.  Accepted loops suppress further loops whose query
lies within ``nms_keyframes`` of an accepted one.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

log = logging.getLogger(__name__)

_THUMB_WH = (40, 30)
_ZERO_DESCRIPTOR = np.zeros(_THUMB_WH[0] * _THUMB_WH[1], np.float32)
_NO_FEATURES = (np.zeros((0, 2), np.float32), None)


@dataclass
class LoopConfig:
    """Parameters of loop detection (keyframe indices count keyframes, not raw frames)."""

    min_gap_keyframes: int = 30
    similarity_threshold: float = 0.5
    max_distance_m: float = 0.6
    max_view_angle_deg: float = 35.0
    top_k: int = 5
    nms_keyframes: int = 25
    min_inliers: int = 40
    orb_features: int = 800


@dataclass
class LoopCandidate:
    query: int
    match: int
    similarity: float
    inliers: int
    source: str  # "appearance" or "spatial"


def appearance_descriptor(rgb: np.ndarray) -> np.ndarray:
    """Global descriptor of an RGB image: a 40x30 grey thumbnail, band-passed (difference of
    Gaussians, sigma 1 and 3 thumbnail pixels) so that it ignores exposure and tolerates small
    viewpoint changes, then L2-normalised."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    thumb = cv2.resize(grey, _THUMB_WH, interpolation=cv2.INTER_AREA)
    desc = (cv2.GaussianBlur(thumb, (0, 0), 1.0) - cv2.GaussianBlur(thumb, (0, 0), 3.0)).ravel()
    norm = float(np.linalg.norm(desc))
    return desc / norm if norm > 0 else desc


class LoopDetector:
    """Streaming loop detector; ``add`` each keyframe in order, then ``detect`` for queries."""

    def __init__(self, image_of: Callable[[int], np.ndarray], config: LoopConfig | None = None):
        """``image_of(index)`` returns keyframe ``index``'s RGB image: ORB features for the
        geometric verification are computed only for keyframes that become candidates."""
        self.config = config or LoopConfig()
        self._image_of = image_of
        self._orb = cv2.ORB_create(nfeatures=self.config.orb_features)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self._descriptors: list[np.ndarray] = []
        self._features: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._centres: dict[int, np.ndarray] = {}
        self._view_dirs: dict[int, np.ndarray] = {}
        self._accepted_queries: list[int] = []
        self.rejected_unverified = 0

    def __len__(self) -> int:
        return len(self._descriptors)

    def add(self, rgb: np.ndarray) -> int:
        """Register the next keyframe's image; returns its keyframe index."""
        self._descriptors.append(appearance_descriptor(rgb))
        return len(self._descriptors) - 1

    def _features_of(self, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """ORB keypoints (M, 2) and descriptors of keyframe ``index``, computed once."""
        if index not in self._features:
            grey = cv2.cvtColor(self._image_of(index), cv2.COLOR_RGB2GRAY)
            keypoints, descriptors = self._orb.detectAndCompute(grey, None)
            points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
            self._features[index] = (points, descriptors)
        return self._features[index]

    def set_pose(self, index: int, T_odom_cam: np.ndarray) -> None:
        """Odometry pose of keyframe ``index`` (metric, one segment) for spatial candidates."""
        self._centres[index] = np.asarray(T_odom_cam[:3, 3], dtype=np.float64)
        self._view_dirs[index] = np.asarray(T_odom_cam[:3, 2], dtype=np.float64)

    def forget(self, index: int) -> None:
        """Keyframe ``index`` can no longer be a loop match (its frames were thinned out of the
        keyframe archive): free its features; its descriptor becomes zero (similarity 0)."""
        self._descriptors[index] = _ZERO_DESCRIPTOR
        self._features[index] = _NO_FEATURES  # never verified against again
        self._centres.pop(index, None)
        self._view_dirs.pop(index, None)

    def forget_poses(self) -> None:
        """Drop odometry poses (a new, disconnected segment started)."""
        self._centres.clear()
        self._view_dirs.clear()

    def detect(self, query: int) -> LoopCandidate | None:
        """Best verified loop for keyframe ``query`` against keyframes at least the gap older."""
        cfg = self.config
        if any(abs(query - q) <= cfg.nms_keyframes for q in self._accepted_queries):
            return None
        last = query - cfg.min_gap_keyframes
        if last < 0:
            return None
        similarity = np.stack(self._descriptors[: last + 1]) @ self._descriptors[query]
        candidates: dict[int, str] = {}
        for j in np.argsort(-similarity)[: cfg.top_k]:
            if similarity[j] >= cfg.similarity_threshold:
                candidates[int(j)] = "appearance"
        for j in self._spatial_neighbours(query, last):
            candidates.setdefault(j, "spatial")
        best: LoopCandidate | None = None
        for j, source in candidates.items():
            inliers = self._verify(query, j)
            if inliers >= cfg.min_inliers and (best is None or inliers > best.inliers):
                best = LoopCandidate(query, j, float(similarity[j]), inliers, source)
        if best is None:
            self.rejected_unverified += int(bool(candidates))
            return None
        self._accepted_queries.append(query)
        log.info("loop candidate: keyframe %d ~ %d (%s, similarity %.2f, %d inliers)",
                 best.query, best.match, best.source, best.similarity, best.inliers)
        return best

    def release(self, candidate: LoopCandidate, radius: int) -> None:
        """The loop chunk of ``candidate`` (returned by ``detect``) could not be built, e.g. the
        backend cannot track the frames around its match: its query stops suppressing the
        queries near it, and the keyframes within ``radius`` of the match stop being loop
        matches (their frames are what failed)."""
        self._accepted_queries.remove(candidate.query)
        for index in range(max(0, candidate.match - radius), min(len(self), candidate.match + radius + 1)):
            self.forget(index)

    def _spatial_neighbours(self, query: int, last: int) -> list[int]:
        if query not in self._centres:
            return []
        cfg = self.config
        cos_max = np.cos(np.radians(cfg.max_view_angle_deg))
        found = []
        for j, centre in self._centres.items():
            if j > last:
                continue
            close = np.linalg.norm(centre - self._centres[query]) <= cfg.max_distance_m
            if close and float(self._view_dirs[j] @ self._view_dirs[query]) >= cos_max:
                found.append(j)
        found.sort(key=lambda j: np.linalg.norm(self._centres[j] - self._centres[query]))
        return found[: cfg.top_k]

    def _verify(self, i: int, j: int) -> int:
        """Fundamental-matrix RANSAC inliers between ORB matches of keyframes i and j."""
        (pts_i, des_i), (pts_j, des_j) = self._features_of(i), self._features_of(j)
        if des_i is None or des_j is None or len(pts_i) < 8 or len(pts_j) < 8:
            return 0
        matches = self._matcher.match(des_i, des_j)
        if len(matches) < 8:
            return 0
        src = pts_i[[m.queryIdx for m in matches]]
        dst = pts_j[[m.trainIdx for m in matches]]
        _, mask = cv2.findFundamentalMat(src, dst, cv2.FM_RANSAC, 1.5, 0.999)
        return 0 if mask is None else int(mask.sum())

    def reset(self) -> None:
        self.__init__(self._image_of, self.config)
