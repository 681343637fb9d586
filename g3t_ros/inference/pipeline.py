"""The streaming inference pipeline, free of ROS: frames in, ChunkPredictions out.

frames -> keyframe selection -> backend.prepare (per keyframe, as it arrives)
       -> ORB features (once per keyframe) -> keyframe archive, loop detector
       -> chunker (size / overlap) -> backend.predict (sequential chunks)
                             -> loop detector -> backend.predict (loop chunks: frames around
                                                 both loop ends, which also lie in older chunks)

With loops on, each keyframe's ORB features (``g3t_ros.features``) are extracted once: by the
backend's ``prepare`` from the image it tracks (rgbd), else here from the image as delivered.  They
stay on the keyframe's Frame and in the keyframe archive; the loop detector verifies with them and
the backend tracks with them, in sequential and loop chunks alike.

The inference node and the offline ``g3t map`` both drive this class; the mapper needs nothing
beyond the predictions (a loop chunk is just a chunk sharing frames with two older chunks).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.chunk import ChunkKind, ChunkPrediction, ChunkValidationError
from g3t_ros.counting import CountingWarner
from g3t_ros.features import OrbExtractor
from g3t_ros.frame import Frame
from g3t_ros.inference.chunker import Chunker
from g3t_ros.inference.keyframes import KEYFRAME_INTERVAL_S, KeyframeArchive, KeyframeSelector
from g3t_ros.inference.loops import LoopConfig, LoopDetector
from g3t_ros.places.place import Place, place_of
from g3t_ros.settings import at_least, in_range, non_negative, setting, validate

log = logging.getLogger(__name__)


@dataclass
class PipelineConfig:
    """How frames become chunks (also the inference node's parameters; see ``g3t_ros.settings``)."""

    chunk_size: int = setting(25, "Keyframes per sequential chunk.", at_least(2))
    overlap: int = setting(7, "Keyframes shared by consecutive chunks (used to align them).", at_least(1))
    keyframe_every: int = setting(0, "Use every k-th frame as a keyframe (0: one whenever keyframe_interval_s of "
                                  "stamps passed); the inference node does not decode the others.", non_negative)
    keyframe_interval_s: float = setting(KEYFRAME_INTERVAL_S, "With keyframe_every 0: seconds of image stamps "
                                         "between keyframes (every 5th image at 30 Hz, every 2nd at 10 Hz).",
                                         non_negative)
    min_chunk_fraction: float = setting(0.3, "A sequential chunk with fewer than ceil(this x chunk_size) keyframes "
                                        "left (keyframes without depth / intrinsics, or that the backend cannot "
                                        "track, are left out) is skipped and counted.", in_range(0.0, 1.0))
    loops: bool = setting(True, "Detect loops and predict loop chunks.")
    loop_chunk_size: int = setting(3, "Keyframes taken around each end of a detected loop (the paper's 3).",
                                   at_least(1))
    places: bool = setting(True, "Make a place of every keyframe of a gravity-frame sequential chunk (its ORB "
                           "keypoints with their 3-D points in the chunk frame, g3t/places), for matching across "
                           "robots and sessions.")
    place_conf_rel: float = setting(0.5, "A keypoint enters its place when the confidence of its pointmap pixel "
                                    "exceeds this fraction of the frame's median positive confidence.", non_negative)
    archive_max_mb: float = setting(256.0, "Memory budget of the compressed keyframe archive loop chunks are built "
                                    "from; over it, old keyframes are thinned evenly (every 2nd, 4th, ... kept); "
                                    "0 = keep all.", non_negative)
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        validate(self)
        if self.overlap >= self.chunk_size:
            raise ValueError(f"overlap ({self.overlap}) must be smaller than chunk_size ({self.chunk_size})")

    def to_dict(self) -> dict:
        return asdict(self)


UNTAKEN_CHUNKS = 10  # places kept for ``take_places``: this many chunks' keyframes; older ones are dropped


@dataclass
class _Keyframe:
    index: int
    frame: Frame


class InvalidFrameError(ValueError):
    """A frame the pipeline cannot use (wrong type, shape or dtype)."""


def check_frame(frame: Frame) -> None:
    """Raise InvalidFrameError unless ``frame`` satisfies the Frame contract."""
    rgb = frame.rgb
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InvalidFrameError(f"rgb must be (H, W, 3) uint8, got "
                                f"{getattr(rgb, 'shape', None)} {getattr(rgb, 'dtype', type(rgb).__name__)}")
    if min(rgb.shape[:2]) < 8:
        raise InvalidFrameError(f"image too small: {rgb.shape[1]}x{rgb.shape[0]}")
    if frame.depth is not None and (frame.depth.ndim != 2 or frame.depth.dtype != np.float32):
        raise InvalidFrameError(f"depth must be (H, W) float32, got {frame.depth.shape} {frame.depth.dtype}")


class InferencePipeline:
    """Turns a time-ordered frame stream into chunk predictions with a backend."""

    def __init__(self, backend: Backend, config: PipelineConfig | None = None):
        self.backend = backend
        self.config = config or PipelineConfig()
        cfg = self.config
        self.min_chunk_keyframes = max(1, math.ceil(cfg.min_chunk_fraction * cfg.chunk_size))
        self._keyframes = KeyframeSelector(cfg.keyframe_every, cfg.keyframe_interval_s)
        self._chunker: Chunker[_Keyframe] = Chunker(cfg.chunk_size, cfg.overlap)
        # The newest keyframes (the chunk being filled, loop queries' neighbours) are never thinned.
        self._archive = KeyframeArchive(int(cfg.archive_max_mb * 2**20), keep_recent=2 * cfg.chunk_size)
        self._loops = LoopDetector(cfg.loop) if cfg.loops else None
        self._orb = OrbExtractor(cfg.loop.orb_features)
        self._next_chunk_id = 0
        self._num_keyframes = 0
        self._loop_checked = -1
        self._T_odom_cam: dict[int, np.ndarray] = {}
        self.counters = {"frames_in": 0, "frames_invalid": 0, "keyframes": 0, "keyframes_without_depth": 0,
                         "keyframes_without_intrinsics": 0, "keyframes_without_imu": 0, "chunks": 0,
                         "chunks_too_few_keyframes": 0, "loop_chunks": 0, "chunk_cuts": 0, "backend_failures": 0,
                         "loop_failures": 0, "loops_unverified": 0, "places": 0, "places_camera_frame": 0,
                         "places_not_taken": 0}
        self._skip = CountingWarner(log, self.counters)
        self._places: list[Place] = []  # made, not yet taken (at most UNTAKEN_CHUNKS chunks' worth)
        self._newest_place_stamp = -1
        self.last_chunk_seconds = float("nan")  # wall time of the newest successful backend call
        self.max_chunk_seconds = 0.0

    @property
    def stats(self) -> dict:
        stats = dict(self.counters)
        stats["stamps_skipped"] = self._keyframes.skipped_stamps
        stats["pending_keyframes"] = len(self._chunker)
        stats["archive_keyframes"] = len(self._archive)
        stats["archive_bytes"] = self._archive.nbytes
        stats["archive_spacing"] = self._archive.spacing
        # backend latency per chunk, seconds (0 before the first chunk)
        stats["chunk_seconds_last"] = 0.0 if np.isnan(self.last_chunk_seconds) else round(self.last_chunk_seconds, 4)
        stats["chunk_seconds_max"] = round(self.max_chunk_seconds, 4)
        if self._loops is not None:
            stats["loops_unverified"] = self._loops.rejected_unverified
        return stats

    def push(self, frame: Frame) -> list[ChunkPrediction]:
        """Add one frame; return the chunks it completed (a sequential one, then any loop chunks).

        Invalid frames, non-increasing stamps and keyframes lacking an input the backend needs
        (``Backend.missing_input``) are logged, counted and left out; they cost no chunk."""
        self.counters["frames_in"] += 1
        try:
            check_frame(frame)
        except InvalidFrameError as err:
            self._skip("frames_invalid", f"frame {frame.stamp_ns} ns skipped: {err}")
            return []
        if not self._keyframes.accept(frame):
            return []
        missing = self.backend.missing_input(frame)
        if missing is not None:
            self._skip(f"keyframes_without_{missing}", f"keyframe {frame.stamp_ns} ns has no {missing}: left out "
                                                       f"of its chunk ({self.backend.name} backend needs it)")
            return []
        try:  # per-frame work now, while the chunk is still filling; it may extract the ORB features
            self.backend.prepare(frame)
        except Exception as err:  # noqa: BLE001 - predict reports (or survives) the same frame
            log.warning("backend.prepare failed on frame %d ns: %s: %s", frame.stamp_ns, type(err).__name__, err)
        chunk = self._chunker.push(self._register(frame))
        return self._run_sequential(chunk) if chunk else []

    def _register(self, frame: Frame) -> _Keyframe:
        keyframe = _Keyframe(self._num_keyframes, frame)
        self._num_keyframes += 1
        self.counters["keyframes"] += 1
        features = frame.orb(self._orb) if self._loops is not None else None
        thinned = self._archive.add(keyframe.index, frame, features)
        if self._loops is not None:
            self._loops.add(frame.rgb, features)
            for index in thinned:  # a loop match must be a frame a loop chunk can use
                self._loops.forget(index)
        return keyframe

    def resume_point(self) -> tuple[int, list[Frame]]:
        """What a restarted pipeline needs to go on with this one's chunks: the next chunk id and
        the keyframes the next sequential chunk starts with (right after a chunk: its overlap)."""
        return self._next_chunk_id, [k.frame for k in self._chunker.buffered]

    def resume(self, next_chunk_id: int, keyframes: list[Frame]) -> None:
        """Continue from a ``resume_point`` of a stopped pipeline: chunk ids go on from
        ``next_chunk_id`` and the next chunk starts with ``keyframes``, which an earlier chunk
        covered (so ``flush`` does not predict them again).  Loop detection starts afresh."""
        self.reset()
        self._next_chunk_id = int(next_chunk_id)
        if keyframes:  # the stamp order and the keyframe phase go on from the last keyframe
            self._keyframes.accept(keyframes[-1])
        self._chunker.restart([self._register(f) for f in keyframes], covered=True)
        self._loop_checked = self._num_keyframes - 1
        if keyframes:  # their places went out with the chunk that covered them
            self._newest_place_stamp = keyframes[-1].stamp_ns

    def flush(self) -> list[ChunkPrediction]:
        """End of stream: predict the last partial chunk (and its loops)."""
        chunk = self._chunker.flush()
        return self._run_sequential(chunk, final=True) if chunk else []

    def reset(self) -> None:
        self.__init__(self.backend, self.config)

    def _run_sequential(self, keyframes: list[_Keyframe], final: bool = False) -> list[ChunkPrediction]:
        pred = self._predict([k.frame for k in keyframes], "sequential")
        if pred is None:
            return []
        predicted = set(pred.stamps.tolist())  # a backend may leave untrackable frames out
        covered = [k for k in keyframes if k.frame.stamp_ns in predicted]
        cut_at = pred.info.get("cut_at")
        if cut_at is not None:
            # Restart at the lost frame, keeping the last tracked one so that the next chunk can
            # still bridge the gap (and share a frame with this one) if tracking recovers.
            self.counters["chunk_cuts"] += 1
            log.warning("chunk %d cut at frame %d of %d (tracking lost); the next chunk starts there",
                        pred.chunk_id, cut_at, len(keyframes))
            self._chunker.restart([covered[-1]] + keyframes[cut_at:])
        out = []
        if pred.num_frames < self.min_chunk_keyframes:
            self._skip("chunks_too_few_keyframes", f"chunk {pred.chunk_id} skipped: {pred.num_frames} of its "
                                                   f"{len(keyframes)} keyframes tracked, fewer than "
                                                   f"{self.min_chunk_keyframes} (min_chunk_fraction)")
        else:
            self.counters["chunks"] += 1
            self._update_odometry(covered, pred)
            self._make_places(covered, pred)
            out = [pred] + self._run_loops(covered[-1].index)
        if cut_at is not None and final:
            tail = self._chunker.flush()
            out += self._run_sequential(tail, final=True) if tail else []
        return out

    def take_places(self) -> list[Place]:
        """The places made since the last call, in stamp order (one per keyframe, from the first
        sequential chunk holding it; at most ``UNTAKEN_CHUNKS`` chunks' worth wait, the older ones
        are dropped and counted as ``places_not_taken``)."""
        places, self._places = self._places, []
        return places

    def _make_places(self, keyframes: list[_Keyframe], pred: ChunkPrediction) -> None:
        """A place of each keyframe of a sequential chunk that no earlier chunk held: its keypoints
        mapped onto the pointmap grid by the backend, sampled there (``places.place_of``)."""
        if not self.config.places:
            return
        frames = {k.frame.stamp_ns: k.frame for k in keyframes}
        new = [i for i, stamp in enumerate(pred.stamps.tolist()) if stamp > self._newest_place_stamp]
        if not new:
            return
        self._newest_place_stamp = int(pred.stamps[new[-1]])
        if pred.frame != "gravity":  # a camera-frame chunk's points cannot be matched by yaw alone
            self.counters["places_camera_frame"] += len(new)
            return
        for i in new:
            frame = frames[int(pred.stamps[i])]
            features = frame.orb(self._orb)
            uv = self.backend.pointmap_uv(features.uv, frame.size_hw, pred.size_hw)
            self._places.append(place_of(frame.stamp_ns, pred.chunk_id, pred.points[i], pred.conf[i], uv,
                                         features.desc, self.config.place_conf_rel))
            self.counters["places"] += 1
        excess = len(self._places) - UNTAKEN_CHUNKS * self.config.chunk_size
        if excess > 0:  # a caller that never takes them (a benchmark driving the pipeline alone)
            del self._places[:excess]
            self.counters["places_not_taken"] += excess

    def _predict(self, frames: list[Frame], kind: ChunkKind) -> ChunkPrediction | None:
        chunk_id = self._next_chunk_id
        started = time.perf_counter()
        try:
            pred = self.backend.predict(frames, chunk_id, kind).validate()
        except (BackendError, ChunkValidationError) as err:
            self.counters["loop_failures" if kind == "loop" else "backend_failures"] += 1
            log.warning("%s chunk of %d frames (%d..%d ns) skipped: %s", kind, len(frames),
                        frames[0].stamp_ns, frames[-1].stamp_ns, err)
            return None
        self.last_chunk_seconds = time.perf_counter() - started
        self.max_chunk_seconds = max(self.max_chunk_seconds, self.last_chunk_seconds)
        self._next_chunk_id += 1
        return pred

    def _update_odometry(self, keyframes: list[_Keyframe], pred: ChunkPrediction) -> None:
        """Chain metric sequential chunks into odometry poses for spatial loop candidates."""
        if self._loops is None or not pred.metric:
            return
        first = keyframes[0].index
        if first in self._T_odom_cam:
            T_odom_chunk = self._T_odom_cam[first] @ np.linalg.inv(pred.T_chunk_cam[0])
        else:  # first chunk of a new, disconnected segment
            self._T_odom_cam.clear()
            self._loops.forget_poses()
            T_odom_chunk = np.eye(4)
        for keyframe, T_chunk_cam in zip(keyframes, pred.T_chunk_cam):
            if keyframe.index not in self._T_odom_cam:
                self._T_odom_cam[keyframe.index] = T_odom_chunk @ T_chunk_cam
                self._loops.set_pose(keyframe.index, self._T_odom_cam[keyframe.index])

    def _run_loops(self, last_covered: int) -> list[ChunkPrediction]:
        """Detect loops for keyframes newly covered by a chunk; predict a loop chunk for each."""
        if self._loops is None:
            return []
        half = self.config.loop_chunk_size // 2
        out = []
        for query in range(self._loop_checked + 1, last_covered - half + 1):
            self._loop_checked = query
            candidate = self._loops.detect(query)
            if candidate is None:
                continue
            older = range(max(0, candidate.match - half), candidate.match + half + 1)
            newer = range(max(0, query - half), min(last_covered, query + half) + 1)
            # An old end may have been thinned out of the archive: take the nearest kept keyframes.
            indices = sorted({self._archive.nearest(i) for i in (*older, *newer)})
            pred = self._predict([self._archive.get(i) for i in indices], "loop")
            if pred is None:  # its frames cannot be tracked: let nearby queries try other matches
                self._loops.release(candidate, half)
                continue
            self.counters["loop_chunks"] += 1
            pred.info.setdefault("loop", {"query": query, "match": candidate.match,
                                          "inliers": candidate.inliers, "source": candidate.source})
            out.append(pred)
        return out
