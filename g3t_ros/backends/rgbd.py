"""The ``rgbd`` backend: gravity-aligned chunks from depth, accelerometer and visual odometry.

No network: pointmaps are the depth images unprojected with the intrinsics (``unproject``),
gravity comes from the accelerometer fused with the visual rotations (``gravity_filter``),
relative poses from ORB + PnP visual odometry refined in yaw and translation only
(``rgbd_vo``).  Output is metric and, when frames carry accelerometer data, in the gravity
frame G1 of the chunk's first frame (y down along gravity); otherwise in the first camera's
frame (``frame="camera"``, logged as a warning).

Gravity: each frame's accelerometer window, rotated into the first camera by the visual
odometry, minus the camera's own acceleration from the odometry positions, averaged over a
Gaussian window (``gravity_filter``); then every frame-to-frame registration is re-solved in
yaw and translation only, with both frames' roll and pitch fixed to that gravity.

Registration: frame k is registered to the current keyframe (frame k-1 when that gives more
inliers); a frame that keeps few inliers becomes the next keyframe.  This limits drift when the
camera rotates back and forth.  In a loop chunk the frames are two runs from distant places,
split at the largest gap between stamps; the first frame of the second run is registered to
whichever frame of the first run gives most inliers (at least ``loop_min_inliers``).

Rolling shutter: the Kinect colour camera reads its rows over ~30 ms while TUM freiburg1_rpy
turns at up to ~100 deg/s; every registration is re-solved with each observation turned to its
frame's mid-exposure instant by the odometry's angular velocity (``rolling_shutter_s``).

Measured on TUM freiburg1_rpy (every 3rd frame; calibrated on the first half, second half in
25/7 chunks; test/test_rgbd_tum.py): camera-to-gravity R_err mean 1.19 / median 1.09 deg;
per-chunk APE_t median 0.024 m, APE_R median 1.64 deg.

Tracking loss: a frame that cannot be registered (fewer than ``min_inliers`` PnP inliers, e.g.
motion blur or no texture) is left out of the prediction (``info["skipped"]``) when the frames
after it register again.  After more than ``max_skipped_frames`` such frames in a row, a
sequential chunk is *cut*: the prediction holds the tracked frames before the first of them,
``k``, and ``info["cut_at"] = k`` (the pipeline starts the next chunk at frame k).  BackendError
is raised when no two frames register, and for any failure inside a loop chunk (loop halves
that do not overlap give "loop halves do not overlap").

``info`` holds per-frame lists ``n_inliers`` (PnP inliers to the parent frame, 0 for frame 0),
``parent`` (index each frame was registered to, -1 for frame 0), ``n_features``,
``features_cached`` (how many input frames' features came from the feature cache),
``gravity_weight`` (accelerometer weight in [0, 1]), plus ``gravity`` ("accelerometer" or
"none"), ``loop_split`` (loop chunks) and ``timing_s`` (wall seconds per stage; the features
of later frames are extracted while earlier frames are tracked, so "tracking" counts only the
time after the last frame's features were ready).

Threads: the per-frame work (depth cleaning, ORB, pointmaps) runs on ``workers`` threads while
the caller's thread tracks; OpenCV and numpy release the GIL for it.  The ORB features of the
last ``feature_cache`` frames are kept, so that the frames which overlapping chunks share (the
pipeline's 7 of 25) are extracted once; ``prepare`` extracts a keyframe's features as it
arrives, so that a completed chunk is left only its tracking.
"""
from __future__ import annotations

import logging
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.backends.gravity_filter import fuse_up, measured_force
from g3t_ros.backends.rgbd_vo import (FrameFeatures, OrbExtractor, PairMatch, angular_velocity,
                                      correct_rolling_shutter, match_pair, refine_yaw_translation)
from g3t_ros.backends.unproject import depth_confidence, depth_to_colour_size, unproject
from g3t_ros.chunk import ChunkKind, ChunkPrediction
from g3t_ros.frame import Frame
from g3t_ros.geometry import R_grav_cam_from_up
from g3t_ros.geometry.rotations import R_from_quat_xyzw
from g3t_ros.io.intrinsics import resolve_intrinsics

log = logging.getLogger(__name__)


def _rotation_param(R_cam_imu) -> np.ndarray | None:
    """None, a (3, 3) matrix or an (x, y, z, w) quaternion -> (3, 3) rotation or None."""
    if R_cam_imu is None:
        return None
    R = np.asarray(R_cam_imu, dtype=np.float64)
    if R.shape == (4,):
        return R_from_quat_xyzw(R)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"R_cam_imu must be a (3, 3) rotation or an xyzw quaternion, got {R.tolist()}")
    return R


class RgbdBackend(Backend):
    """Depth + accelerometer + visual odometry backend.

    intrinsics:       K used when a frame has none: None (frames must carry K), a TUM preset
                      ("freiburg1"/"freiburg2"/"freiburg3") or a (3, 3) matrix at the colour size.
    imu_axes:         accelerometer axis convention for ``up_from_accel`` ("tum": Kinect).
    R_cam_imu:        fixed accelerometer-to-camera rotation, (3, 3) or xyzw quaternion, applied
                      after the axis mapping (``g3t calibrate-imu`` estimates it); None = identity.
    gravity_window_s: sigma (s) of the Gaussian window of the gravity fusion.
    accel_norm_sigma: m/s^2; accelerometer samples are weighted by their distance from 1 g.
    min_depth, max_depth: metres; readings outside are invalid (confidence 0).
    n_features:       ORB features per frame.
    ransac_px, ransac_iters: PnP-RANSAC inlier threshold (pixels) and iterations.
    min_inliers:      fewest PnP inliers for a frame to count as tracked.
    keyframe_inliers: a tracked frame with fewer inliers than this becomes the keyframe.
    loop_min_inliers: fewest inliers to accept the bridge between a loop chunk's halves (a
                      false bridge is worse than none, so this is stricter than min_inliers).
    max_skipped_frames: untrackable frames in a row that are left out of a chunk (their stamps
                      are missing from the prediction) before the chunk is cut instead.
    refine_iterations: Gauss-Newton iterations of the yaw + translation refinement.
    rolling_shutter_s: colour readout time, top to bottom row (Kinect v1: about 0.03 s); the
                      registrations are re-solved for it with the odometry's angular velocity.
                      0 for global-shutter cameras.
    workers:          threads for the per-frame work (depth cleaning, ORB, pointmaps), besides
                      the caller's thread, which tracks.
    feature_cache:    frames whose ORB features are kept for later chunks (0: none).
    """

    name = "rgbd"

    def __init__(self, intrinsics=None, imu_axes: str = "tum", R_cam_imu=None, gravity_window_s: float = 1.5,
                 accel_norm_sigma: float = 0.5, min_depth: float = 0.3, max_depth: float = 5.0,
                 n_features: int = 800, ransac_px: float = 3.0, ransac_iters: int = 100,
                 min_inliers: int = 30, keyframe_inliers: int = 100, loop_min_inliers: int = 60,
                 max_skipped_frames: int = 2,
                 refine_iterations: int = 6, rolling_shutter_s: float = 0.03, workers: int = 2,
                 feature_cache: int = 32):
        self.K_default = None if intrinsics is None else resolve_intrinsics(intrinsics, "")
        self.imu_axes = imu_axes
        self.R_cam_imu = _rotation_param(R_cam_imu)
        if gravity_window_s <= 0 or accel_norm_sigma <= 0:
            raise ValueError("gravity_window_s and accel_norm_sigma must be positive")
        if not 0 <= min_depth < max_depth:
            raise ValueError(f"need 0 <= min_depth < max_depth, got {min_depth}, {max_depth}")
        if min_inliers < 4:
            raise ValueError("min_inliers must be at least 4 (PnP needs 4 points)")
        self.gravity_window_s = float(gravity_window_s)
        self.accel_norm_sigma = float(accel_norm_sigma)
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.ransac_px, self.ransac_iters = float(ransac_px), int(ransac_iters)
        self.min_inliers = int(min_inliers)
        self.max_skipped_frames = int(max_skipped_frames)
        self.keyframe_inliers = int(keyframe_inliers)
        self.loop_min_inliers = max(int(loop_min_inliers), self.min_inliers)
        self.refine_iterations = int(refine_iterations)
        if rolling_shutter_s < 0:
            raise ValueError("rolling_shutter_s must be >= 0")
        self.rolling_shutter_s = float(rolling_shutter_s)
        if workers < 1 or feature_cache < 0:
            raise ValueError("need workers >= 1 and feature_cache >= 0")
        self.workers = int(workers)
        self._orb = OrbExtractor(n_features)
        self._features = _FeatureCache(int(feature_cache))

    # -- inputs ---------------------------------------------------------------------------
    def _intrinsics(self, frame: Frame, index: int) -> np.ndarray:
        K = frame.K if frame.K is not None else self.K_default
        if K is None:
            raise BackendError(f"frame {index} (stamp {frame.stamp_ns}) has no intrinsics and the rgbd "
                               "backend has none configured (set intrinsics=...)")
        return np.asarray(K, dtype=np.float64)

    def _depth(self, frame: Frame, index: int) -> np.ndarray:
        if frame.depth is None:
            raise BackendError(f"frame {index} (stamp {frame.stamp_ns}) has no depth image: the rgbd "
                               "backend needs registered depth (use the g3t backend for colour only)")
        return depth_to_colour_size(np.asarray(frame.depth, dtype=np.float32), frame.size_hw)

    # -- prediction -----------------------------------------------------------------------
    def prepare(self, frame: Frame) -> None:
        """Extract and cache the ORB features of ``frame`` (nothing when the cache is off or the
        frame lacks depth or intrinsics: ``predict`` reports those)."""
        if self._features.size == 0:
            return
        try:
            K = self._intrinsics(frame, 0)
            if self._features.get(frame, K) is None:
                depth, _ = depth_confidence(self._depth(frame, 0), self.min_depth, self.max_depth)
                self._features.put(frame, K, self._orb(frame.rgb, depth, K))
        except BackendError:
            return

    def predict(self, frames: Sequence[Frame], chunk_id: int, kind: ChunkKind = "sequential") -> ChunkPrediction:
        frames = list(frames)
        if not frames:
            raise BackendError("empty chunk")
        if len({f.size_hw for f in frames}) != 1:
            raise BackendError("frames of one chunk must share one image size")
        with ThreadPoolExecutor(self.workers, thread_name_prefix="rgbd") as pool:
            return self._predict(frames, chunk_id, kind, pool)

    def _predict(self, frames: list[Frame], chunk_id: int, kind: ChunkKind,
                 pool: ThreadPoolExecutor) -> ChunkPrediction:
        t0 = time.perf_counter()
        Ks = np.stack([self._intrinsics(f, i) for i, f in enumerate(frames)])
        n_input, (h, w) = len(frames), frames[0].size_hw
        depth = np.empty((n_input, h, w), dtype=np.float32)
        conf = np.empty_like(depth)
        features_done = np.zeros(n_input)
        cached = np.zeros(n_input, dtype=bool)

        def frame_features(i: int) -> FrameFeatures:
            depth_confidence(self._depth(frames[i], i), self.min_depth, self.max_depth, out=(depth[i], conf[i]))
            features = self._features.get(frames[i], Ks[i])
            cached[i] = features is not None
            if features is None:
                features = self._orb(frames[i].rgb, depth[i], Ks[i])
                self._features.put(frames[i], Ks[i], features)
            features_done[i] = time.perf_counter()
            return features

        pending = [pool.submit(frame_features, i) for i in range(n_input)]
        stacked_colors = pool.submit(np.stack, [f.rgb for f in frames])
        try:
            split = _loop_split(frames) if kind == "loop" else None
            kept, pairs, cut_at = self._track(_Results(pending), Ks, kind, split)
        finally:  # a frame's input error (no depth, bad size) comes before any tracking error
            features = [f.result() for f in pending]
        t2 = time.perf_counter()
        t1 = min(max(features_done), t2)
        n = len(kept)
        frames, Ks, features = [frames[i] for i in kept], Ks[kept], [features[i] for i in kept]
        colors = stacked_colors.result().astype(np.uint8, copy=False)
        if n < n_input:
            depth, conf, colors = depth[kept], conf[kept], colors[kept]
        split = None if split is None else kept.index(split)

        T_c0_cam = _chain(pairs, [m.T_dst_src for _, m in pairs])
        stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
        stamps_s = (stamps - stamps[0]) * 1e-9
        if self.rolling_shutter_s > 0 and pairs:
            omega = angular_velocity(T_c0_cam[:, :3, :3], stamps_s, split)
            h = frames[0].size_hw[0]
            pairs = [(p, correct_rolling_shutter(m, Ks[k], omega[p], omega[k], self.rolling_shutter_s, h))
                     for k, (p, m) in enumerate(pairs, start=1)]
            T_c0_cam = _chain(pairs, [m.T_dst_src for _, m in pairs])
        force, weight = measured_force(frames, axes=self.imu_axes, R_cam_imu=self.R_cam_imu,
                                       norm_sigma=self.accel_norm_sigma)
        up = None
        if weight.any():
            up = fuse_up(force, weight, stamps_s, T_c0_cam, self.gravity_window_s,
                         fusion_stamps_s=_close_gap(stamps_s, split))
        if up is None:
            log.warning("chunk %d: no usable accelerometer data, predicting in the camera frame", chunk_id)
            frame_name, R_grav_cam, T_chunk_cam = "camera", np.tile(np.eye(3), (n, 1, 1)), T_c0_cam
        else:
            frame_name = "gravity"
            R_grav_cam = np.stack([R_grav_cam_from_up(u) for u in up])
            refined = [refine_yaw_translation(m, Ks[k], R_grav_cam[p], R_grav_cam[k], self.refine_iterations)
                       for (p, m), k in zip(pairs, range(1, n))]
            G0 = np.eye(4)
            G0[:3, :3] = R_grav_cam[0]
            T_chunk_cam = G0 @ _chain(pairs, refined)
        t3 = time.perf_counter()

        points = np.empty(conf.shape + (3,), dtype=np.float32)
        list(pool.map(lambda i: unproject(depth[i], Ks[i], T_chunk_cam[i], out=points[i]), range(n)))
        t4 = time.perf_counter()

        info = {
            "n_inliers": [0] + [m.n_inliers for _, m in pairs],
            "parent": [-1] + [p for p, _ in pairs],
            "n_features": [f.count for f in features],
            "features_cached": int(cached.sum()),
            "skipped": [i for i in range(n_input if cut_at is None else cut_at) if i not in kept],
            "gravity_weight": weight.round(4).tolist(),
            "gravity": "none" if up is None else "accelerometer",
            "timing_s": {"features": round(t1 - t0, 4), "tracking": round(t2 - t1, 4),
                         "refine": round(t3 - t2, 4), "pointmaps": round(t4 - t3, 4)},
        }
        if cut_at is not None:
            info["cut_at"] = cut_at
        if split is not None:
            info["loop_split"] = split
        return ChunkPrediction(
            chunk_id=chunk_id, kind=kind, stamps=stamps, frame=frame_name, points=points, conf=conf,
            colors=colors, T_chunk_cam=T_chunk_cam,
            R_grav_cam=R_grav_cam, intrinsics=Ks[:n], metric=True, depth=depth,
            depth_conf=conf, info=info).validate()

    def _track(self, features, Ks, kind, split) -> tuple[list[int], list[tuple[int, PairMatch]], int | None]:
        """Register every frame to an earlier tracked frame.

        Returns (kept, pairs, cut_at): ``kept`` the indices of the tracked frames in order,
        ``pairs[i] = (parent, match)`` for frame ``kept[i + 1]`` with ``parent`` an index into
        ``kept``, and the index where a sequential chunk was cut (None when it was not).

        Keyframe scheme against drift: frame k is registered to the current keyframe when they
        share at least ``keyframe_inliers`` inliers; otherwise to whichever of the keyframe and
        the last tracked frame gives more, and frame k becomes the keyframe.  A frame that
        registers to neither (motion blur, no texture) is skipped when a later frame registers
        again; a run of more than ``max_skipped_frames`` such frames cuts the chunk at the first
        of them, or, while only the first frame is tracked, drops that frame instead (it was the
        bad one).  The first frame of a loop chunk's second half tries every tracked frame of the
        first half and keeps the one with most inliers.
        """
        kept: list[int] = [0]
        pairs: list[tuple[int, PairMatch]] = []
        keyframe = 0
        skipped: list[int] = []
        k = 0
        while k + 1 < len(features):
            k += 1
            last = len(kept) - 1
            if k == split:
                candidates = range(len(kept))
            else:
                candidates = (keyframe, last) if keyframe < last else (last,)
            best, best_n, best_parent = None, -1, -1
            for p in candidates:
                match, n_inl = self._match(features[kept[p]], features[k], Ks[k])
                if n_inl > best_n:
                    best, best_n, best_parent = match, n_inl, p
                if k != split and n_inl >= self.keyframe_inliers:
                    break
            if k == split and best_n < self.loop_min_inliers:
                best = None
            if best is not None:
                pairs.append((best_parent, best))
                kept.append(k)
                skipped = []
                if best_parent != keyframe or best_n < self.keyframe_inliers or k == split:
                    keyframe = len(kept) - 1
                continue
            if k == split:
                raise BackendError(f"loop halves do not overlap: the first frame of the second half "
                                   f"registers to no frame of the first half ({best_n} inliers, "
                                   f"need {self.loop_min_inliers})")
            if kind == "loop":
                raise BackendError(f"loop chunk: tracking lost at frame {k} ({best_n} inliers, need {self.min_inliers})")
            skipped.append(k)
            if len(skipped) <= self.max_skipped_frames:
                log.info("frame %d of %d registers to no tracked frame (%d inliers): skipped", k, len(features), best_n)
                continue
            if len(kept) == 1:  # start again from the first of them, without the anchor
                log.info("frames %s do not register to frame %d: dropping it", skipped, kept[0])
                kept, keyframe, k, skipped = [skipped[0]], 0, skipped[0], []
                continue
            log.info("tracking lost at frame %d of %d (%d inliers): chunk cut", skipped[0], len(features), best_n)
            return kept, pairs, skipped[0]
        if len(kept) < 2:
            raise BackendError(f"tracking lost: no two of the chunk's {len(features)} frames register "
                               f"(need {self.min_inliers} PnP inliers)")
        return kept, pairs, None

    def _match(self, src, dst, K):
        return match_pair(src, dst, K, min_inliers=self.min_inliers, ransac_px=self.ransac_px,
                          ransac_iters=self.ransac_iters)


class _FeatureCache:
    """The features of the last ``size`` frames predicted, by stamp.  An entry serves only the
    very same colour and depth arrays (held by weak reference: no image is kept alive) with
    the same intrinsics.  Thread-safe."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict[int, tuple] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, frame: Frame, K: np.ndarray) -> FrameFeatures | None:
        with self._lock:
            entry = self._entries.get(frame.stamp_ns)
            if entry is None:
                return None
            rgb, depth, K_entry, features = entry
            if rgb() is not frame.rgb or depth() is not frame.depth or not np.array_equal(K_entry, K):
                return None
            self._entries.move_to_end(frame.stamp_ns)
            return features

    def put(self, frame: Frame, K: np.ndarray, features: FrameFeatures) -> None:
        if self.size == 0:
            return
        try:
            rgb, depth = weakref.ref(frame.rgb), weakref.ref(frame.depth)
        except TypeError:  # not numpy arrays: nothing to tell a later frame by
            return
        with self._lock:
            self._entries[frame.stamp_ns] = (rgb, depth, K.copy(), features)
            self._entries.move_to_end(frame.stamp_ns)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)


class _Results(Sequence):
    """The results of a list of futures, each awaited when first read."""

    def __init__(self, futures: list[Future]):
        self._futures = futures

    def __len__(self) -> int:
        return len(self._futures)

    def __getitem__(self, index):
        return self._futures[index].result()


def _loop_split(frames: Sequence[Frame]) -> int:
    """Index of the first frame of a loop chunk's second half: after the largest stamp gap."""
    if len(frames) < 2:
        raise BackendError("a loop chunk needs frames from two places")
    return int(np.argmax(np.diff([f.stamp_ns for f in frames]))) + 1


def _close_gap(stamps_s: np.ndarray, split: int | None) -> np.ndarray:
    """Stamps with a loop chunk's gap between its halves shrunk to one frame interval."""
    if split is None or not 0 < split < len(stamps_s):
        return stamps_s
    steps = np.diff(stamps_s)
    typical = float(np.median(np.delete(steps, split - 1))) if steps.size > 1 else 0.0
    out = stamps_s.copy()
    out[split:] -= steps[split - 1] - typical
    return out


def _chain(pairs: list[tuple[int, PairMatch]], T_dst_src: list[np.ndarray]) -> np.ndarray:
    """(N, 4, 4) poses T_c0_ck from per-frame registrations T_k_parent(k), parents before children."""
    T = np.tile(np.eye(4), (len(pairs) + 1, 1, 1))
    for k, ((parent, _), T_k_p) in enumerate(zip(pairs, T_dst_src), start=1):
        T[k] = T[parent] @ np.linalg.inv(T_k_p)
    return T
