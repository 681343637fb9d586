"""Keyframe selection by time or by count from a stream whose stamps strictly increase, and the
compressed archive of keyframes that loop chunks are built from."""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from g3t_ros.features import OrbFeatures
from g3t_ros.frame import Frame

log = logging.getLogger(__name__)

KEYFRAME_INTERVAL_S = 0.15  # every 5th image of a 30 Hz stream (the paper's TUM keyframes), every 2nd at 10 Hz


class KeyframeSelector:
    """Selects a keyframe whenever ``interval_s`` seconds of stamps have passed since the last one
    (``every`` = 0), or every ``every``-th frame (``every`` >= 1).  By time, one default suits a
    30 Hz stream and a subsampled folder alike; stamps jitter, so a frame short of the interval by
    at most a quarter of its own stamp step counts as on time (a stream whose frames are at least
    4/5 of the interval apart thus keyframes every frame).  Frames whose stamp does not
    increase (duplicates, out-of-order delivery) are rejected, logged and counted in
    ``skipped_stamps``."""

    def __init__(self, every: int = 0, interval_s: float = KEYFRAME_INTERVAL_S):
        if every < 0:
            raise ValueError(f"keyframe_every must be >= 0 (0: by keyframe_interval_s), got {every}")
        if every == 0 and interval_s < 0:
            raise ValueError(f"keyframe_interval_s must be >= 0, got {interval_s}")
        self.every = int(every)
        self.interval_ns = int(round(interval_s * 1e9))
        self._count = 0
        self._last_stamp_ns: int | None = None
        self._last_keyframe_ns: int | None = None
        self.skipped_stamps = 0

    def accept(self, frame: Frame) -> bool:
        """True when ``frame`` becomes a keyframe."""
        if self._last_stamp_ns is not None and frame.stamp_ns <= self._last_stamp_ns:
            self.skipped_stamps += 1
            log.warning("frame stamp %d ns does not increase (last %d ns): skipped (%d so far)",
                        frame.stamp_ns, self._last_stamp_ns, self.skipped_stamps)
            return False
        step_ns = None if self._last_stamp_ns is None else frame.stamp_ns - self._last_stamp_ns
        self._last_stamp_ns = frame.stamp_ns
        if self.every:
            is_keyframe = self._count % self.every == 0
            self._count += 1
        else:
            is_keyframe = (self._last_keyframe_ns is None
                           or frame.stamp_ns - self._last_keyframe_ns >= self.interval_ns - step_ns // 4)
        if is_keyframe:
            self._last_keyframe_ns = frame.stamp_ns
        return is_keyframe

    def reset(self) -> None:
        self._count = 0
        self._last_stamp_ns = self._last_keyframe_ns = None


class KeyframeArchive:
    """Compressed keyframes, so that loop chunks can be predicted from old frames without
    keeping raw images in memory.  Colour is JPEG at quality 95 without chroma subsampling (a
    loop chunk needs its features, not its exact pixels: about 3 ms and 120 KB a VGA frame,
    mean error 1.4 grey levels, against 20-45 ms and 480 KB as PNG); depth is lossless: uint16 in
    TUM units (5000 per metre, 0 = no reading, depths beyond 13.1 m become no reading),
    LZ4-compressed.  A keyframe's ORB features, when given,
    are kept with it: its frame comes back carrying them, so that a loop chunk is tracked on the
    features of the original image instead of extracting the JPEG's (they are the loop detector's,
    about 32 KB a keyframe at 800 features, and not counted in the budget below).

    Memory budget: with ``max_bytes`` > 0, whenever the compressed images exceed it the
    archive's spacing doubles (1, 2, 4, ... keyframes) and every keyframe older than the newest
    ``keep_recent`` whose index is not a multiple of the spacing is dropped.  The whole history
    thus stays covered evenly (loop closure to old places remains possible, with frames at most
    ``spacing`` keyframes from the wanted ones: see ``nearest``) while memory stays bounded by
    about ``max_bytes``.  ``max_bytes`` = 0 keeps everything.
    """

    DEPTH_SCALE = 5000.0

    def __init__(self, max_bytes: int = 0, keep_recent: int = 64):
        if max_bytes < 0 or keep_recent < 0:
            raise ValueError(f"max_bytes and keep_recent must be >= 0, got {max_bytes}, {keep_recent}")
        self.max_bytes, self.keep_recent = int(max_bytes), int(keep_recent)
        self.spacing = 1
        self.thinned = 0  # keyframes dropped by the budget
        self._store: dict[int, tuple] = {}
        self._nbytes = 0

    def __len__(self) -> int:
        return len(self._store)

    def __contains__(self, index: int) -> bool:
        return index in self._store

    @property
    def nbytes(self) -> int:
        """Bytes of the compressed images held."""
        return self._nbytes

    def add(self, index: int, frame: Frame, features: OrbFeatures | None = None) -> list[int]:
        """Archive keyframe ``index`` (with its ORB ``features``, if given); returns the indices the
        budget thinned out (oldest first)."""
        import cv2
        import lz4.frame

        _, rgb_jpeg = cv2.imencode(".jpg", frame.rgb, [cv2.IMWRITE_JPEG_QUALITY, 95, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                                       cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
        depth_lz4 = None
        if frame.depth is not None:
            scaled = np.nan_to_num(frame.depth * self.DEPTH_SCALE, nan=0.0, posinf=0.0, neginf=0.0)
            scaled[(scaled < 0) | (scaled > 65535)] = 0
            depth_lz4 = (frame.depth.shape, lz4.frame.compress(np.round(scaled).astype(np.uint16).tobytes()))
        others = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)
                  if f.init and f.name not in ("rgb", "depth")}
        self._store[index] = (frame.stamp_ns, rgb_jpeg, depth_lz4, others, features)
        self._nbytes += _entry_bytes(self._store[index])
        thinned: list[int] = []
        while self.max_bytes and self._nbytes > self.max_bytes and self._thin(index, thinned):
            pass
        return thinned

    def _thin(self, newest: int, thinned: list[int]) -> bool:
        """Drop the old keyframes off the spacing (appended to ``thinned``), doubling it when none
        are; False when nothing can go (the recent keyframes alone fill the budget)."""
        old_ones = [i for i in self._store if i < newest - self.keep_recent]
        spacing = self.spacing
        while spacing <= newest:
            drop = [i for i in old_ones if i % spacing]
            if drop:
                break
            spacing *= 2
        else:
            return False
        self.spacing = spacing
        for i in drop:
            self._nbytes -= _entry_bytes(self._store.pop(i))
        thinned += drop
        self.thinned += len(drop)
        log.info("keyframe archive over %.1f MB: keeping every %d-th old keyframe (%d dropped so far)",
                 self.max_bytes / 2**20, self.spacing, self.thinned)
        return True

    def nearest(self, index: int) -> int:
        """The archived keyframe index nearest to ``index`` (the older one on a tie)."""
        if not self._store:
            raise KeyError("the keyframe archive is empty")
        return min(self._store, key=lambda i: (abs(i - index), i))

    def rgb(self, index: int) -> np.ndarray:
        """Keyframe ``index``'s (H, W, 3) uint8 RGB image."""
        import cv2

        return cv2.imdecode(self._store[index][1], cv2.IMREAD_UNCHANGED)

    def get(self, index: int) -> Frame:
        """Keyframe ``index`` as archived, carrying its ORB features when they were kept."""
        import lz4.frame

        _, _, depth_lz4, others, features = self._store[index]
        depth = None
        if depth_lz4 is not None:
            shape, data = depth_lz4
            depth = np.frombuffer(lz4.frame.decompress(data), np.uint16).reshape(shape) / np.float32(self.DEPTH_SCALE)
            depth[depth == 0] = np.nan
        frame = Frame(rgb=self.rgb(index), depth=depth, **others)
        frame.orb_features = features
        return frame

    def clear(self) -> None:
        self._store.clear()
        self._nbytes, self.spacing, self.thinned = 0, 1, 0


def _entry_bytes(entry: tuple) -> int:
    _, rgb_jpeg, depth_lz4, *_ = entry
    return len(rgb_jpeg) + (0 if depth_lz4 is None else len(depth_lz4[1]))
