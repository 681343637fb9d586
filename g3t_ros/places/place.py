"""One keyframe's place: its ORB keypoints with valid 3-D positions in its chunk's gravity frame.

A place is made once per keyframe, from the first sequential chunk holding it (``place_of``): the
chunk's pointmap and confidence of that keyframe sampled at its keypoints (nearest pixel; the
caller maps keypoint pixels onto the pointmap grid, which for network backends is not the image's),
keeping the keypoints whose point is finite and whose confidence exceeds ``conf_rel`` x the
median positive confidence of the frame.  Frames: ``xyz_chunk`` is in the gravity frame of chunk
``chunk_id`` (y along gravity, down; metres for metric backends, the chunk's units otherwise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.places.words import TABLES, words_of


class PlaceError(ValueError):
    """A place whose arrays do not fit together (shapes, dtypes, non-finite points, words that are
    not the descriptors' words)."""


@dataclass(frozen=True)
class Place:
    """stamp_ns: the keyframe's source stamp (int ns); chunk_id: the chunk whose gravity frame holds
    the points; xyz_chunk (M, 3) float32; desc (M, 32) uint8 ORB descriptors; words (M, TABLES)
    uint16 (``words.words_of(desc)``)."""

    stamp_ns: int
    chunk_id: int
    xyz_chunk: np.ndarray
    desc: np.ndarray
    words: np.ndarray

    @property
    def count(self) -> int:
        return int(self.xyz_chunk.shape[0])

    @property
    def nbytes(self) -> int:
        return self.xyz_chunk.nbytes + self.desc.nbytes + self.words.nbytes

    def validate(self) -> "Place":
        """Raise PlaceError naming the first problem; return self."""
        m = self.count
        for name, array, shape, dtype in (("xyz_chunk", self.xyz_chunk, (m, 3), np.float32),
                                          ("desc", self.desc, (m, 32), np.uint8),
                                          ("words", self.words, (m, TABLES), np.uint16)):
            if array.shape != shape or array.dtype != dtype:
                raise PlaceError(f"place {self.stamp_ns}: {name} must be {shape} {np.dtype(dtype).name}, got "
                                 f"{array.shape} {array.dtype}")
        if not np.all(np.isfinite(self.xyz_chunk)):
            raise PlaceError(f"place {self.stamp_ns}: points hold NaN or inf")
        if not np.array_equal(self.words, words_of(self.desc)):
            raise PlaceError(f"place {self.stamp_ns}: words are not its descriptors' words (another LSH?)")
        return self


def place_of(stamp_ns: int, chunk_id: int, points: np.ndarray, conf: np.ndarray, uv_pointmap: np.ndarray,
             desc: np.ndarray, conf_rel: float) -> Place:
    """The place of one keyframe: ``points`` (H, W, 3) and ``conf`` (H, W) its pointmap and confidence
    in the chunk frame, ``uv_pointmap`` (M, 2) its keypoints as (x, y) pixels of that pointmap,
    ``desc`` (M, 32) their descriptors."""
    points, conf = np.asarray(points), np.asarray(conf)
    h, w = conf.shape
    uv = np.rint(np.asarray(uv_pointmap, dtype=np.float64).reshape(-1, 2)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    idx = np.flatnonzero(inside)
    xyz = points[uv[idx, 1], uv[idx, 0]].astype(np.float32)
    c = conf[uv[idx, 1], uv[idx, 0]]
    positive = conf[conf > 0]
    threshold = conf_rel * float(np.median(positive)) if positive.size else np.inf
    keep = np.all(np.isfinite(xyz), axis=1) & (c > 0) & (c > threshold)
    desc = np.ascontiguousarray(np.asarray(desc, dtype=np.uint8).reshape(-1, 32)[idx[keep]])
    return Place(int(stamp_ns), int(chunk_id), np.ascontiguousarray(xyz[keep]), desc, words_of(desc))
