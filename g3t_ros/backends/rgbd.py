"""The ``rgbd`` backend: gravity-aligned chunks from depth, accelerometer and visual odometry.

No network: pointmaps are the depth images unprojected with the intrinsics (``unproject``),
gravity comes from the accelerometer fused with the visual rotations (``gravity_filter``),
6-DoF relative poses from ORB + PnP visual odometry (``rgbd_vo``), refined by dense RGB-D
alignment on global-shutter sources (``dense_align``) and by a bundle adjustment of the chunk
over its ORB landmarks with depth on rolling-shutter ones (``bundle``).  Output is metric and, when frames carry
accelerometer data, in the gravity frame G1 of the chunk's first frame (y down along gravity);
otherwise in the first camera's frame (``frame="camera"``, logged as a warning).

Gravity: each frame's accelerometer window, rotated into the first camera by the visual
odometry, minus the camera's own acceleration from the odometry positions, averaged over a
Gaussian window (``gravity_filter``): each frame's camera-to-gravity rotation.  The chunk frame
is the first camera's gravity frame by the mean of all the chunk's readings (not the first
frame's window alone: a chunk tilted by its first frame's error tilts against its neighbours,
which GA-Procrustes cannot undo).  The poses stay as tracked.

Registration: frame k is registered to the current keyframe (frame k-1 when that gives more
inliers); a frame that keeps few inliers becomes the next keyframe.  A weak registration is
solved again with more RANSAC iterations (``ransac_retry_iters``), and one that would move the
camera faster than a camera moves (``max_speed_m_s``, ``max_rate_deg_s``: a wrong registration
onto a repeated texture, with many inliers) is refused, so that the frame tries its other
parents.  This limits drift when the
camera rotates back and forth.  A frame that registers to neither is tried against every other
tracked frame of the chunk (relocalisation: after a blurred frame, the camera has often swung
back to a view the chunk saw seconds before).  In a loop chunk the frames are two runs from distant places,
split at the largest gap between stamps; the first frame of the second run is registered to
whichever frame of the first run gives most inliers (at least ``loop_min_inliers``).

Rolling shutter: the Kinect colour camera reads its rows over ~30 ms while TUM freiburg1_rpy
turns at up to ~100 deg/s; every registration is solved again with each of the pair's descriptor
matches turned to its frame's mid-exposure instant by the odometry's angular velocity
(``rolling_shutter_s``), by LM from the first pose and by a fresh PnP-RANSAC, keeping the one with
more inliers (``rgbd_vo.correct_rolling_shutter``: in a fast turn the first, global-shutter RANSAC
fits one band of rows; on freiburg1_rpy the fresh consensus took the mean APE_t over starts from
0.027 / 0.018 / 0.024 m to 0.023 / 0.016 / 0.023 m at keyframe intervals 0.1 / 0.15 / 0.3 s).

Bundle adjustment (``bundle_adjust``, on where dense alignment is off): landmarks from the
tracking's PnP inliers and from matches of each frame to the frames of the ``bundle_window_s``
(1.25 s) before it, guided by the tracked poses (``rgbd_vo.guided_matches``, on the worker
threads), keypoints moved to mid-exposure; the chunk's poses are adjusted with GTSAM
(``bundle``).  On TUM freiburg1_rpy (``g3t map`` defaults, starts 0-5) a 6-frame window took the
mean APE_t from 0.021 to 0.018 m against the 1-frame window's brute-force matches, for 0.31 s of a
chunk's 0.69-0.73 s (``g3t bench backend --sequence``, 2 cores; the brute-force matching it
replaced cost the tracking about as much).  The window is a time, not a count of frames: the
views a frame shares last about as long whatever the keyframe interval (12 frames at 0.1 s took
that interval's mean from 0.023 to 0.0215 m, 4 frames at 0.3 s from 0.0232 to 0.0226 m).

Measured on TUM freiburg1_rpy (every 3rd frame; calibrated on the first half, second half in
25/7 chunks; test/test_rgbd_tum.py): camera-to-gravity R_err mean 1.17 / median 1.07 deg;
per-chunk APE_t median 0.013 m, APE_R median 1.72 deg.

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
"none"), ``refused_jumps`` (registrations refused for implying faster motion than
``max_speed_m_s`` / ``max_rate_deg_s``), ``loop_split`` (loop chunks) and ``timing_s`` (wall
seconds per stage: "features",
"tracking" (PnP and dense alignment), "gravity" (the rolling-shutter re-solve and the gravity
fusion), "pointmaps"; the features of later frames are extracted while earlier frames are
tracked, so "tracking" counts only the time after the last frame's features were ready).

Features: ORB (``g3t_ros.features``) on each frame's undistorted grey image.  ``prepare`` leaves
them on the keyframe (``Frame.orb_features``), where the pipeline's loop detector and keyframe
archive take them; a frame that carries features of the same image at the same budget (a loop
chunk's archived keyframes among them) is not extracted again.  ``predict`` leaves its frames as
they came.

Threads: the per-frame work (depth cleaning, ORB, pointmaps) runs on ``workers`` threads while
the caller's thread tracks; OpenCV and numpy release the GIL for it.  The tracking data (lifted
features, dense pyramid) of the last ``feature_cache`` frames are kept, so that the frames which
overlapping chunks share (the pipeline's 7 of 25) are prepared once; ``prepare`` does a
keyframe's as it arrives, so that a completed chunk is left only its tracking.
"""
from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from g3t_ros.backends import bundle, dense_align
from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.backends.gravity_filter import fuse_up, measured_force
from g3t_ros.backends.options import RgbdOptions, backend_kwargs
from g3t_ros.backends.options import of as options_of
from g3t_ros.backends.rgbd_vo import (
    FrameFeatures,
    PairMatch,
    angular_velocity,
    correct_rolling_shutter,
    features_at_mid_exposure,
    guided_matches,
    lift_features,
    match_pair,
)
from g3t_ros.backends.undistort import has_distortion, undistort_rgbd
from g3t_ros.backends.unproject import depth_confidence, depth_to_colour_size, unproject
from g3t_ros.chunk import ChunkKind, ChunkPrediction
from g3t_ros.features import OrbExtractor, OrbFeatures
from g3t_ros.frame import Frame
from g3t_ros.geometry import R_grav_cam_from_up, rotation_error_deg
from g3t_ros.io.cameras import pinhole_K

log = logging.getLogger(__name__)


class RgbdBackend(Backend):
    """Depth + accelerometer + visual odometry backend.  Its keyword options are declared, with
    their defaults, units and checks, in ``g3t_ros.backends.options.RgbdOptions`` (a misspelt
    key or a bad value raises ValueError naming each); the module docstring describes the method.

    A few need more words than a declaration holds:

    intrinsics:       K for frames that carry none: a camera preset name, a (3, 3) matrix or
                      [fx, fy, cx, cy] at the colour size; none: frames must carry K.
    R_cam_imu:        (3, 3) or xyzw quaternion, applied after the ``imu_axes`` mapping; None =
                      identity (``make_backend`` fills it from a camera preset).
    loop_ransac_iters: the pairs bridging a loop chunk's halves hold 30 % inliers or fewer: their
                      4-point AP3P samples need about 850 draws for 99.9 % confidence; at 100 the
                      bridge found its consensus in only about half the draws, which half moving
                      with the CPU's last bits.
    dense:            True, False or "auto" = for global-shutter cameras (``rolling_shutter_s`` 0):
                      the dense residuals do not model a rolling shutter, and on the Kinect's (TUM
                      freiburg1) they made tracking worse.
    dense_max_correction: a PnP pose between frames seconds apart can be centimetres off; a dense
                      result beyond this, or with fewer than ``dense_min_overlap`` of the source
                      pixels in the overlap at the end, keeps the PnP pose.
    rolling_shutter_s: the registrations are re-solved for the readout with the odometry's
                      angular velocity (Kinect v1: about 0.03 s, set by the camera presets).
    bundle_adjust:    True, False or "auto" = where dense alignment is off (rolling-shutter
                      cameras, whose keypoints it moves to mid-exposure).
    bundle_depth_noise_per_m: the Kinect's own depth noise is about 0.0015-0.003 / m, but at ORB
                      keypoints (edges, corners) its readings are far less consistent: on TUM
                      freiburg1_rpy the per-chunk error is lowest at 0.03-0.06 (0.013-0.015 m
                      pose-fit RMSE, against 0.038 m at 0.0015).
    """

    name = "rgbd"
    options = RgbdOptions
    camera_params = ("R_cam_imu", "rolling_shutter_s")

    def __init__(self, **params):
        o = backend_kwargs(options_of(RgbdOptions, **params))
        self.K_default = None if o["intrinsics"] is None else pinhole_K(*o["intrinsics"])
        self.imu_axes = o["imu_axes"]
        self.R_cam_imu = o["R_cam_imu"]
        self.gravity_window_s, self.accel_window_s = o["gravity_window_s"], o["accel_window_s"]
        self.accel_norm_sigma = o["accel_norm_sigma"]
        self.min_depth, self.max_depth = o["min_depth"], o["max_depth"]
        self.ransac_px, self.ransac_iters, self.loop_ransac_iters = o["ransac_px"], o["ransac_iters"], \
            o["loop_ransac_iters"]
        self.ransac_retry_iters = o["ransac_retry_iters"]
        self.min_inliers, self.keyframe_inliers = o["min_inliers"], o["keyframe_inliers"]
        self.loop_min_inliers = max(o["loop_min_inliers"], self.min_inliers)
        self.max_skipped_frames = o["max_skipped_frames"]
        self.rolling_shutter_s = o["rolling_shutter_s"] or 0.0
        self.dense = self.rolling_shutter_s == 0 if o["dense"] == "auto" else o["dense"]
        self.distortion = None if o["distortion"] is None else np.asarray(o["distortion"], dtype=np.float64)
        self.dense_widths = tuple(int(w) for w in o["dense_widths"])
        self.dense_iterations = tuple(int(i) for i in o["dense_iterations"])
        self.dense_points, self.dense_sigma_intensity = o["dense_points"], o["dense_sigma_intensity"]
        self.dense_max_correction, self.dense_min_overlap = o["dense_max_correction"], o["dense_min_overlap"]
        self.bundle_adjust = not self.dense if o["bundle_adjust"] == "auto" else o["bundle_adjust"]
        self.bundle_window_s, self.bundle_min_views = o["bundle_window_s"], o["bundle_min_views"]
        self.bundle_iterations, self.bundle_pixel_sigma = o["bundle_iterations"], o["bundle_pixel_sigma"]
        self.bundle_depth_noise_per_m = o["bundle_depth_noise_per_m"]
        self.bundle_max_correction = o["bundle_max_correction"]
        self.max_speed_m_s, self.max_rate_deg_s = o["max_speed_m_s"], o["max_rate_deg_s"]
        self.workers = o["workers"]
        self._orb = OrbExtractor(o["n_features"])
        self._features = _FeatureCache(o["feature_cache"])

    # -- inputs ---------------------------------------------------------------------------
    def _intrinsics(self, frame: Frame, index: int) -> np.ndarray:
        K = frame.K if frame.K is not None else self.K_default
        if K is None:
            raise BackendError(f"frame {index} (stamp {frame.stamp_ns}) has no intrinsics and the rgbd "
                               "backend has none configured (set intrinsics=...)")
        return np.asarray(K, dtype=np.float64)

    def _distortion(self, frame: Frame) -> np.ndarray | None:
        """The lens distortion of the frame's images: its own, else the backend's ``distortion``."""
        return frame.distortion if frame.distortion is not None else self.distortion

    def _images(self, frame: Frame, index: int, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's colour and depth (at the colour size), undistorted when the frame (or the
        backend's ``distortion``) has lens distortion."""
        if frame.depth is None:
            raise BackendError(f"frame {index} (stamp {frame.stamp_ns}) has no depth image: the rgbd "
                               "backend needs registered depth (use the g3t backend for colour only)")
        depth = depth_to_colour_size(np.asarray(frame.depth, dtype=np.float32), frame.size_hw)
        return undistort_rgbd(frame.rgb, depth, K, self._distortion(frame))

    def missing_input(self, frame: Frame) -> str | None:
        if frame.depth is None:
            return "depth"
        if frame.K is None and self.K_default is None:
            return "intrinsics"
        return None  # a frame without accelerometer data takes gravity from the others of its chunk

    # -- prediction -----------------------------------------------------------------------
    def prepare(self, frame: Frame) -> None:
        """Leave the ORB features of ``frame``'s undistorted image on it and, with the cache on,
        cache its tracking data (lifted features, dense pyramid); nothing when the frame lacks
        depth or intrinsics (``predict`` reports those)."""
        try:
            K = self._intrinsics(frame, 0)
            if self._features.get(frame, K) is not None:
                return
            rgb, depth = self._images(frame, 0, K)
            if self._features.size == 0:
                self._orb_features(frame, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), K, keep=True)
                return
            clean, _ = depth_confidence(depth, self.min_depth, self.max_depth)
            self._features.put(frame, K, self._frame_data(frame, rgb, clean, K, keep=True))
        except BackendError:
            return

    def _frame_data(self, frame: Frame, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray,
                    keep: bool = False) -> "_FrameData":
        """The ORB features of ``frame``'s undistorted colour ``rgb`` lifted with its clean ``depth``
        (0 = invalid) and, with dense alignment, its pyramid; ``keep``: leave the ORB features on
        the frame."""
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        pyramid = None
        if self.dense:
            levels = dense_align.levels_for_widths(gray.shape[1], self.dense_widths)
            pyramid = dense_align.prepare_frame(gray, depth, K, levels, self.dense_points)
        return _FrameData(lift_features(self._orb_features(frame, gray, K, keep), depth, K), pyramid)

    def _orb_features(self, frame: Frame, gray: np.ndarray, K: np.ndarray, keep: bool) -> OrbFeatures:
        """ORB features of ``gray``, the frame's undistorted grey image: those the frame carries when
        they are of that image at this backend's budget, else extracted now (and, with ``keep``,
        left on the frame)."""
        distortion = self._distortion(frame)
        lens = (tuple(K.ravel()), tuple(np.ravel(distortion))) if has_distortion(distortion) else None
        carried = frame.orb_features
        if carried is not None and carried.n_features == self._orb.n_features and carried.lens == lens:
            return carried
        features = self._orb(gray, lens)
        if keep:
            frame.orb_features = features
        return features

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
        colors = [None] * n_input  # undistorted colour images
        features_done = np.zeros(n_input)
        cached = np.zeros(n_input, dtype=bool)

        def frame_data(i: int) -> _FrameData:
            colors[i], raw_depth = self._images(frames[i], i, Ks[i])
            depth_confidence(raw_depth, self.min_depth, self.max_depth, out=(depth[i], conf[i]))
            data = self._features.get(frames[i], Ks[i])
            cached[i] = data is not None
            if data is None:
                data = self._frame_data(frames[i], colors[i], depth[i], Ks[i])
                self._features.put(frames[i], Ks[i], data)
            features_done[i] = time.perf_counter()
            return data

        pending = [pool.submit(frame_data, i) for i in range(n_input)]
        try:
            split = _loop_split(frames) if kind == "loop" else None
            # each registration is refined on the pool as soon as its PnP pose is known
            refine = ((lambda match, src, dst: pool.submit(self._refine, match, pending[src].result(),
                                                           pending[dst].result()))
                      if self.dense else None)
            stamps_in_s = np.array([f.stamp_ns - frames[0].stamp_ns for f in frames], dtype=np.float64) * 1e-9
            kept, pairs, cut_at = self._track(_Results(pending), Ks, kind, split, refine, stamps_in_s)
            pairs = [(parent, match.result() if isinstance(match, Future) else match) for parent, match in pairs]
        finally:  # a frame's input error (no depth, bad size) comes before any tracking error
            data = [f.result() for f in pending]
        t2 = time.perf_counter()
        t1 = min(max(features_done), t2)
        n = len(kept)
        frames, Ks, features = [frames[i] for i in kept], Ks[kept], [data[i].features for i in kept]
        colors = np.stack([colors[i] for i in kept])
        if n < n_input:
            depth, conf = depth[kept], conf[kept]
        split = None if split is None else kept.index(split)

        T_c0_cam = _chain(pairs, [m.T_dst_src for _, m in pairs])
        stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
        stamps_s = (stamps - stamps[0]) * 1e-9
        if self.rolling_shutter_s > 0 and pairs:
            omega = angular_velocity(T_c0_cam[:, :3, :3], stamps_s, split)
            h = frames[0].size_hw[0]
            pairs = list(pool.map(lambda k: (pairs[k - 1][0], self._rolling_shutter_corrected(
                pairs[k - 1][1], features[pairs[k - 1][0]], features[k], Ks[k], omega[pairs[k - 1][0]], omega[k], h,
                self.loop_ransac_iters if k == split else self.ransac_iters)), range(1, n)))
            T_c0_cam = _chain(pairs, [m.T_dst_src for _, m in pairs])
        t_bundle = time.perf_counter()
        bundle_info = None
        if self.bundle_adjust and pairs:
            global_shutter_features = features
            if self.rolling_shutter_s > 0:
                omega = angular_velocity(T_c0_cam[:, :3, :3], stamps_s, split)
                h = frames[0].size_hw[0]
                global_shutter_features = list(pool.map(lambda k: features_at_mid_exposure(
                    features[k], Ks[k], omega[k], self.rolling_shutter_s, h), range(n)))
            T_c0_cam, bundle_info = self._bundle_adjusted(global_shutter_features, Ks, pairs, T_c0_cam, stamps_s,
                                                          split, pool)
        t_bundle = time.perf_counter() - t_bundle
        force, weight = measured_force(frames, axes=self.imu_axes, R_cam_imu=self.R_cam_imu,
                                       norm_sigma=self.accel_norm_sigma)
        fused = fuse_up(force, weight, stamps_s, T_c0_cam, self.gravity_window_s, self.accel_window_s,
                        fusion_stamps_s=_close_gap(stamps_s, split)) if weight.any() else None
        if fused is None:
            log.warning("chunk %d: no usable accelerometer data, predicting in the camera frame", chunk_id)
            frame_name, R_grav_cam, T_chunk_cam = "camera", np.tile(np.eye(3), (n, 1, 1)), T_c0_cam
        else:
            frame_name = "gravity"
            up_cam, up_c0_chunk = fused
            R_grav_cam = np.stack([R_grav_cam_from_up(u) for u in up_cam])
            G0 = np.eye(4)
            G0[:3, :3] = R_grav_cam_from_up(up_c0_chunk)
            T_chunk_cam = G0 @ T_c0_cam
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
            "gravity": "none" if fused is None else "accelerometer",
            "dense_refined": sum(m.T_sparse is not None for _, m in pairs),
            "refused_jumps": self.refused_jumps,
            "bundle": bundle_info,
            "timing_s": {"features": round(t1 - t0, 4), "tracking": round(t2 - t1, 4),
                         "bundle": round(t_bundle, 4), "gravity": round(t3 - t2 - t_bundle, 4),
                         "pointmaps": round(t4 - t3, 4)},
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

    def _track(self, data, Ks, kind, split, refine=None,
               stamps_s: np.ndarray | None = None) -> tuple[list[int], list[tuple[int, PairMatch]], int | None]:
        """Register every frame to an earlier tracked frame.

        Returns (kept, pairs, cut_at): ``kept`` the indices of the tracked frames in order,
        ``pairs[i] = (parent, match)`` for frame ``kept[i + 1]`` with ``parent`` an index into
        ``kept``, and the index where a sequential chunk was cut (None when it was not).
        ``refine(match, src_frame, dst_frame)``, when given, replaces each match as it is made
        (e.g. by a future of its refinement).

        Keyframe scheme against drift: frame k is registered to the current keyframe when they
        share at least ``keyframe_inliers`` inliers; otherwise to whichever of the keyframe and
        the last tracked frame gives more, and frame k becomes the keyframe.  A frame that
        registers to neither is tried against every other tracked frame (relocalisation: one PnP
        each, for lost frames only) and keeps the one with most inliers.  A frame that registers
        to none (motion blur, no texture) is skipped when a later frame registers again; a run
        of more than ``max_skipped_frames`` such frames cuts the chunk at the first of them, or,
        while only the first frame is tracked, drops that frame instead (it was the bad one).
        The first frame of a loop chunk's second half tries every tracked frame of the first
        half and keeps the one with most inliers.
        """
        kept: list[int] = [0]
        pairs: list[tuple[int, PairMatch]] = []
        T_c0_kept = [np.eye(4)]  # the tracked frames' PnP poses in the first one's camera
        keyframe = 0
        self.refused_jumps = 0  # registrations refused as implausible motion in this chunk (info)

        def plausible(match: PairMatch, parent: int, k: int) -> bool:
            """The motion ``match`` implies from the last tracked frame is one a camera makes:
            at most ``max_speed_m_s`` and ``max_rate_deg_s`` (a wrong registration with many
            inliers, e.g. onto a repeated texture, jumps)."""
            if stamps_s is None:
                return True
            step = np.linalg.inv(T_c0_kept[-1]) @ T_c0_kept[parent] @ np.linalg.inv(match.T_dst_src)
            dt = max(stamps_s[k] - stamps_s[kept[-1]], 1e-3)
            ok = (np.linalg.norm(step[:3, 3]) <= self.max_speed_m_s * dt
                  and rotation_error_deg(step[:3, :3], np.eye(3)) <= self.max_rate_deg_s * dt)
            self.refused_jumps += not ok
            return ok
        skipped: list[int] = []
        k = 0
        while k + 1 < len(data):
            k += 1
            last = len(kept) - 1
            if k == split:
                candidates = range(len(kept))
            else:
                candidates = (keyframe, last) if keyframe < last else (last,)
            if k == split:
                best, best_n, best_parent = self._best_parent(data, Ks, kept, k, candidates, self.loop_ransac_iters)
                if best_n < self.loop_min_inliers:
                    best = None
            else:
                accept = functools.partial(plausible, k=k)
                best, best_n, best_parent = self._best_parent(data, Ks, kept, k, candidates, self.ransac_iters,
                                                              enough=self.keyframe_inliers, accept=accept)
                if best is None:  # lost: relocalise against the chunk's other tracked frames
                    others = [p for p in range(len(kept)) if p not in candidates]
                    found = self._best_parent(data, Ks, kept, k, others, self.ransac_iters, accept=accept)
                    if found[1] > best_n:
                        best, best_n, best_parent = found
                best, best_n = self._retried(best, best_n, data[kept[best_parent]].features, data[k].features, Ks[k],
                                             functools.partial(plausible, parent=best_parent, k=k))
            if best is not None:
                pairs.append((best_parent, best if refine is None else refine(best, kept[best_parent], k)))
                T_c0_kept.append(T_c0_kept[best_parent] @ np.linalg.inv(best.T_dst_src))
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
                raise BackendError(f"loop chunk: tracking lost at frame {k} ({best_n} inliers, need "
                                   f"{self.min_inliers})")
            skipped.append(k)
            if len(skipped) <= self.max_skipped_frames:
                log.info("frame %d of %d registers to no tracked frame (%d inliers): skipped", k, len(data), best_n)
                continue
            if len(kept) == 1:  # start again from the first of them, without the anchor
                log.info("frames %s do not register to frame %d: dropping it", skipped, kept[0])
                kept, keyframe, k, skipped = [skipped[0]], 0, skipped[0], []
                continue
            log.info("tracking lost at frame %d of %d (%d inliers): chunk cut", skipped[0], len(data), best_n)
            return kept, pairs, skipped[0]
        if len(kept) < 2:
            raise BackendError(f"tracking lost: no two of the chunk's {len(data)} frames register "
                               f"(need {self.min_inliers} PnP inliers)")
        return kept, pairs, None

    def _bundle_adjusted(self, features: list[FrameFeatures], Ks: np.ndarray, pairs: list[tuple[int, PairMatch]],
                         T_c0_cam: np.ndarray, stamps_s: np.ndarray, split: int | None,
                         pool: ThreadPoolExecutor) -> tuple[np.ndarray, dict]:
        """``T_c0_cam`` of the tracked frames (stamps ``stamps_s``, seconds) bundle-adjusted
        (``bundle``) over the tracking's inliers and the matches of each frame to the frames of the
        ``bundle_window_s`` before it that the tracked poses guide (``guided_matches``, on the pool;
        not across a loop chunk's ``split``), with a summary for ``info``; the tracked poses and the
        reason when the adjustment fails or moves a pose by more than ``bundle_max_correction`` (a
        wrong minimum)."""
        matches = [(parent, k, m.src_idx, m.dst_idx) for k, (parent, m) in enumerate(pairs, start=1)]
        near = [(i, k) for k in range(1, len(stamps_s)) for i in range(k)
                if stamps_s[k] - stamps_s[i] <= self.bundle_window_s and i != pairs[k - 1][0]
                and not (split is not None and i < split <= k)]
        matches += pool.map(lambda ik: (*ik, *guided_matches(features[ik[0]], features[ik[1]],
                                                             np.linalg.inv(T_c0_cam[ik[1]]) @ T_c0_cam[ik[0]],
                                                             Ks[ik[1]], self.ransac_px)), near)
        tracks = bundle.link_tracks([f.count for f in features], matches, self.bundle_min_views)
        try:
            result = bundle.adjust(features, Ks, T_c0_cam, tracks, pixel_sigma=self.bundle_pixel_sigma,
                                   depth_noise_per_m=self.bundle_depth_noise_per_m,
                                   iterations=self.bundle_iterations)
        except RuntimeError as error:
            log.warning("bundle adjustment failed, keeping the tracked poses: %s", error)
            return T_c0_cam, {"failed": str(error)}
        summary = {"landmarks": result.landmarks, "observations": result.observations, "held": result.held,
                   "iterations": result.iterations, "cost_before": round(result.error_before, 2),
                   "cost_after": round(result.error_after, 2)}
        shift_m, turn_deg = _largest_correction(T_c0_cam, result.T_c0_cam)
        if shift_m > self.bundle_max_correction[0] or turn_deg > self.bundle_max_correction[1]:
            log.warning("bundle adjustment moved a pose by %.3f m / %.2f deg: keeping the tracked poses",
                        shift_m, turn_deg)
            return T_c0_cam, {**summary, "rejected": f"moved a pose by {shift_m:.3f} m / {turn_deg:.2f} deg"}
        return result.T_c0_cam, summary

    def _best_parent(self, data, Ks, kept: list[int], k: int, parents, ransac_iters: int,
                     enough: int | None = None, accept=None) -> tuple[PairMatch | None, int, int]:
        """(match, inliers, parent) of the ``parents`` (indices into ``kept``) frame ``k`` registers
        to with the most inliers (the match None when even those are too few); stops at the first
        with ``enough``.  A match that ``accept(match, parent)`` refuses counts as none."""
        best, best_n, best_parent = None, -1, -1
        for p in parents:
            match, n = self._match(data[kept[p]].features, data[k].features, Ks[k], ransac_iters)
            if match is not None and accept is not None and not accept(match, p):
                match, n = None, 0
            if n > best_n:
                best, best_n, best_parent = match, n, p
            if enough is not None and n >= enough:
                break
        return best, best_n, best_parent

    def _retried(self, match: PairMatch | None, n: int, src, dst, K, accept) -> tuple[PairMatch | None, int]:
        """A weak registration (fewer than ``keyframe_inliers`` inliers, but at least a third of
        ``min_inliers``) solved again with up to ``ransac_retry_iters`` RANSAC iterations: its inlier
        ratio is low, and the first cap stops RANSAC short of its confidence (a consensus smaller
        than that is no overlap).  Once per frame, for its best parent.  On freiburg1_rpy 8 of 485
        registrations succeeded only so, and weak ones kept 9 more inliers."""
        if not (self.ransac_retry_iters > self.ransac_iters and self.min_inliers // 3 <= n < self.keyframe_inliers):
            return match, n
        retry, n_retry = self._match(src, dst, K, self.ransac_retry_iters)
        if retry is not None and not accept(retry):  # accept(match) -> bool
            return match, n
        return (retry, n_retry) if n_retry > n else (match, n)

    def _rolling_shutter_corrected(self, match: PairMatch, src: FrameFeatures, dst: FrameFeatures, K: np.ndarray,
                                   omega_src: np.ndarray, omega_dst: np.ndarray, height: int,
                                   ransac_iters: int) -> PairMatch:
        """``correct_rolling_shutter`` for a match whatever refined it: the correction that the
        rolling-shutter solve makes to the PnP pose is applied to the match's (dense) pose."""
        def corrected(m: PairMatch) -> PairMatch:
            return correct_rolling_shutter(m, src, dst, K, omega_src, omega_dst, self.rolling_shutter_s, height,
                                           min_inliers=self.min_inliers, ransac_px=self.ransac_px,
                                           ransac_iters=ransac_iters)
        if match.T_sparse is None:
            return corrected(match)
        sparse = corrected(dataclasses.replace(match, T_dst_src=match.T_sparse, T_sparse=None))
        delta = sparse.T_dst_src @ np.linalg.inv(match.T_sparse)
        return dataclasses.replace(sparse, T_dst_src=delta @ match.T_dst_src, T_sparse=sparse.T_dst_src)

    def _match(self, src, dst, K, ransac_iters: int):
        return match_pair(src, dst, K, min_inliers=self.min_inliers, ransac_px=self.ransac_px,
                          ransac_iters=ransac_iters)

    def _refine(self, match: PairMatch, src: "_FrameData", dst: "_FrameData") -> PairMatch:
        """``match`` with its pose refined by dense alignment from the PnP pose (kept as
        ``T_sparse``), or unchanged when dense alignment is off, keeps too little overlap, or
        moves the pose by more than ``dense_max_correction`` (a wrong local minimum)."""
        if src.dense is None or dst.dense is None:
            return match
        result = dense_align.align(src.dense, dst.dense, match.T_dst_src, self.dense_iterations,
                                   self.dense_sigma_intensity)
        if result is None or result.inliers < self.dense_min_overlap * result.points:
            return match
        correction = result.T_dst_src @ np.linalg.inv(match.T_dst_src)
        angle = rotation_error_deg(correction[:3, :3], np.eye(3))
        if np.linalg.norm(correction[:3, 3]) > self.dense_max_correction[0] or angle > self.dense_max_correction[1]:
            return match
        return dataclasses.replace(match, T_dst_src=result.T_dst_src, T_sparse=match.T_dst_src)


@dataclass(frozen=True)
class _FrameData:
    """One frame as tracking sees it: its lifted ORB features and dense pyramid."""

    features: FrameFeatures
    dense: dense_align.DenseFrame | None


class _FeatureCache:
    """The features of the last ``size`` frames predicted, by stamp.  An entry serves only the
    very same colour and depth arrays (held by weak reference: no image is kept alive) with
    the same intrinsics.  Thread-safe."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict[int, tuple] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, frame: Frame, K: np.ndarray) -> _FrameData | None:
        with self._lock:
            entry = self._entries.get(frame.stamp_ns)
            if entry is None:
                return None
            rgb, depth, K_entry, features = entry
            if rgb() is not frame.rgb or depth() is not frame.depth or not np.array_equal(K_entry, K):
                return None
            self._entries.move_to_end(frame.stamp_ns)
            return features

    def put(self, frame: Frame, K: np.ndarray, features: _FrameData) -> None:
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


def _largest_correction(T_before: np.ndarray, T_after: np.ndarray) -> tuple[float, float]:
    """The largest change of a camera centre (metres) and orientation (degrees) between two
    (N, 4, 4) pose sets."""
    shift = float(np.linalg.norm(T_after[:, :3, 3] - T_before[:, :3, 3], axis=1).max())
    return shift, float(rotation_error_deg(T_after[:, :3, :3], T_before[:, :3, :3]).max())


def _chain(pairs: list[tuple[int, PairMatch]], T_dst_src: list[np.ndarray]) -> np.ndarray:
    """(N, 4, 4) poses T_c0_ck from per-frame registrations T_k_parent(k), parents before children."""
    T = np.tile(np.eye(4), (len(pairs) + 1, 1, 1))
    for k, ((parent, _), T_k_p) in enumerate(zip(pairs, T_dst_src), start=1):
        T[k] = T[parent] @ np.linalg.inv(T_k_p)
    return T
