"""Loop detection over keyframes: appearance and spatial candidates, verified geometrically.

Per keyframe we keep a global appearance descriptor (a small grey thumbnail, band-passed
and L2 normalised; cosine similarity) and its ORB features for verification (the keyframe's one
extraction, ``g3t_ros.features``, which the backend's tracking shares).  A candidate pair (query i,
earlier j) needs a minimum temporal gap, either appearance similarity above a threshold or (for
metric odometry) camera centres closer than a radius with similar viewing directions, and then a
fundamental-matrix RANSAC with enough inliers.  Accepted loops suppress further loops whose query
lies within ``nms_keyframes`` of an accepted one.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from g3t_ros.features import ORB_FEATURES, OrbFeatures, mutual_nearest
from g3t_ros.settings import at_least, in_range, non_negative, positive, setting, validate

log = logging.getLogger(__name__)

_THUMB_WH = (40, 30)
_DESCRIPTOR_SIZE = _THUMB_WH[0] * _THUMB_WH[1]
_NO_FEATURES = OrbFeatures(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8), 0)


@dataclass
class LoopConfig:
    """Parameters of loop detection (keyframe indices count keyframes, not raw frames)."""

    min_gap_keyframes: int = setting(30, "Minimum keyframe distance between the two ends of a loop.", at_least(1))
    similarity_threshold: float = setting(0.5, "Appearance cosine similarity that makes a loop candidate.",
                                          positive)
    max_distance_m: float = setting(0.6, "Spatial loop candidates (metric backends): camera centres at most this "
                                    "far apart (metres) ...", non_negative)
    max_view_angle_deg: float = setting(35.0, "... and viewing directions at most this many degrees apart.",
                                        in_range(0.0, 180.0))
    top_k: int = setting(5, "Candidates per keyframe verified geometrically (the most similar / nearest).",
                         at_least(1))
    nms_keyframes: int = setting(25, "A loop suppresses further loops whose query keyframe lies within this many "
                                 "keyframes of its own.", non_negative)
    min_inliers: int = setting(40, "Fundamental-matrix RANSAC inliers (of mutual-nearest ORB matches) that verify "
                               "a candidate.", at_least(8))
    orb_features: int = setting(ORB_FEATURES, "ORB budget of the keyframe features the pipeline extracts itself "
                                "(for keyframes that the backend's preparation left without).", at_least(8))

    def __post_init__(self) -> None:
        validate(self)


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

    def __init__(self, config: LoopConfig | None = None):
        self.config = config or LoopConfig()
        self._descriptors = np.zeros((64, _DESCRIPTOR_SIZE), np.float32)  # rows [0, len) in use; grows x2
        self._count = 0
        self._features: list[OrbFeatures] = []
        self._centres: dict[int, np.ndarray] = {}
        self._view_dirs: dict[int, np.ndarray] = {}
        self._accepted_queries: list[int] = []
        self.rejected_unverified = 0

    def __len__(self) -> int:
        return self._count

    def add(self, rgb: np.ndarray, features: OrbFeatures) -> int:
        """Register the next keyframe: its RGB image and ORB features; returns its keyframe index."""
        if self._count == len(self._descriptors):
            self._descriptors = np.concatenate([self._descriptors, np.zeros_like(self._descriptors)])
        self._descriptors[self._count] = appearance_descriptor(rgb)
        self._features.append(features)
        self._count += 1
        return self._count - 1

    def set_pose(self, index: int, T_odom_cam: np.ndarray) -> None:
        """Odometry pose of keyframe ``index`` (metric, one segment) for spatial candidates."""
        self._centres[index] = np.asarray(T_odom_cam[:3, 3], dtype=np.float64)
        self._view_dirs[index] = np.asarray(T_odom_cam[:3, 2], dtype=np.float64)

    def forget(self, index: int) -> None:
        """Keyframe ``index`` can no longer be a loop match (its frames were thinned out of the
        keyframe archive): free its features; its descriptor becomes zero (similarity 0)."""
        self._descriptors[index] = 0.0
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
        similarity = self._descriptors[: last + 1] @ self._descriptors[query]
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
        """Fundamental-matrix RANSAC inliers between ORB matches (mutual nearest) of keyframes i, j."""
        features_i, features_j = self._features[i], self._features[j]
        if features_i.count < 8 or features_j.count < 8:
            return 0
        qi, ti = mutual_nearest(features_i.desc, features_j.desc)
        if qi.size < 8:
            return 0
        _, mask = cv2.findFundamentalMat(features_i.uv[qi], features_j.uv[ti], cv2.FM_RANSAC, 1.5, 0.999)
        return 0 if mask is None else int(mask.sum())

    def reset(self) -> None:
        self.__init__(self.config)
