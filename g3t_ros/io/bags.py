"""Frames from ROS 1 bags (incl. bz2/lz4-compressed chunks, decompressed ahead on all cores by
``g3t_ros.io.readahead``) and ROS 2 bags (sqlite3, MCAP) in the TUM layout, through
``rosbags.highlevel.AnyReader`` (no ROS runtime).

One pass in bag-time order.  A colour image becomes a frame once the bag has advanced
``horizon_s`` past it, so that the depth image (nearest header stamp within
``assoc_tol_s``), the accelerometer window (+-``accel_window_s`` around the stamp, mean and
raw samples, accelerometer axes) and the ground truth (``world_frame -> camera_frame`` on
/tf, interpolated) that belong to it have arrived.  Memory stays bounded by ``horizon_s``.
All stamps are header stamps (int ns).

Intrinsics and lens distortion (``intrinsics=``): 'auto' (default; also None) uses camera_info
(K and its plumb-bob D), except that the ROS default (f = 525, c = 319.5, 239.5, no D) that the
official TUM bags carry is replaced by the bag's camera (``g3t_ros.io.cameras``: a camera.yaml
beside the bag, or the Kinect preset its name names: freiburg1/2/3, fr1/2/3); 'camera_info' uses
camera_info as is; a preset name or a (3, 3) pinhole K overrides it.
"""
from __future__ import annotations

import logging
import pathlib
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.geometry.rotations import pose_from_tq
from g3t_ros.io import readahead
from g3t_ros.io.association import accel_window, nearest_within, poses_at
from g3t_ros.io.bag_layout import (
    CAMERA_INFO,
    IMAGE,
    IMU,
    ROS1,
    ROS2,
    TF_TYPES,
    TUM_TOPICS,
    BagTopics,
    same_frame,
    typestore,
)
from g3t_ros.io.cameras import ROS_DEFAULT_K, camera_of_source, opencv_distortion, resolve_calibration
from g3t_ros.io.encodings import decode_image, is_depth_encoding
from g3t_ros.io.errors import BagReadError, ImageDecodeError, InputError, MissingTopicsError, SourceNotFoundError
from g3t_ros.io.trajectory import Trajectory

log = logging.getLogger(__name__)

_EXPECTED_TYPES = {"rgb": {IMAGE}, "depth": {IMAGE}, "rgb_info": {CAMERA_INFO}, "imu": {IMU},
                   "tf": set(TF_TYPES.values())}


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class BagStats:
    """What a pass over a bag yielded and skipped (filled while iterating)."""

    frames: int = 0
    frames_without_depth: int = 0
    skipped_images: int = 0  # undecodable messages
    skipped_out_of_order: int = 0  # colour stamps not after the previous frame's
    topics: dict[str, str] = field(default_factory=dict)  # topic -> message type, as in the bag


def _read_errors() -> tuple[type[BaseException], ...]:
    """Exception types rosbags and its storage layers raise on damaged bags."""
    import sqlite3
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, sqlite3.Error, struct.error, EOFError, OSError,
            ValueError, KeyError, IndexError, AssertionError)


class BagSource:
    """An opened bag in the TUM layout; iterate ``frames()`` once.  Opening validates the bag
    (readable, colour topic present with an Image type) and raises BagReadError subclasses."""

    def __init__(self, path: str | pathlib.Path, *, topics: BagTopics = TUM_TOPICS, assoc_tol_s: float = 0.02,
                 accel_window_s: float = 0.05, intrinsics="auto", gt_max_gap_s: float = 0.05,
                 horizon_s: float = 1.0) -> None:
        self.path = pathlib.Path(path)
        self.topics = topics
        self.tol_ns = int(round(assoc_tol_s * 1e9))
        self.half_window_ns = int(round(accel_window_s * 1e9))
        self.gt_gap_ns = int(round(gt_max_gap_s * 1e9))
        self.horizon_ns = int(round(horizon_s * 1e9))
        self.stats = BagStats()
        self._K_info: tuple[np.ndarray, np.ndarray | None] | None = None  # K, distortion of the latest camera_info
        self._last_stamp = -1  # of the last frame yielded
        self._errors = _read_errors()
        self._intrinsics_spec = "auto" if intrinsics is None else intrinsics
        self._override = None  # (K, distortion) that replace camera_info
        if not (isinstance(self._intrinsics_spec, str) and self._intrinsics_spec in ("auto", "camera_info")):
            self._override = resolve_calibration(self._intrinsics_spec, self.path)
        self._camera = camera_of_source(self.path) if self._intrinsics_spec == "auto" else None
        self._reader = open_reader(self.path)
        self.stats.topics = {c.topic: c.msgtype for c in self._reader.connections}
        self._connections = self._select_connections()

    def _select_connections(self) -> dict[str, list]:
        selected: dict[str, list] = {}
        for role, types in _EXPECTED_TYPES.items():
            topic = getattr(self.topics, role)
            conns = [c for c in self._reader.connections if topic and c.topic == topic]
            wrong = [c.msgtype for c in conns if c.msgtype not in types]
            if wrong:
                self._reader.close()
                raise MissingTopicsError(f"{self.path}: topic {topic} has type {wrong[0]}, "
                                         f"expected {' or '.join(sorted(types))}")
            selected[role] = conns
        if not selected["rgb"]:
            have = ", ".join(f"{t} ({m})" for t, m in sorted(self.stats.topics.items())) or "none"
            self._reader.close()
            raise MissingTopicsError(f"{self.path}: no colour image topic {self.topics.rgb}; the bag has: {have}")
        for role in ("depth", "imu", "tf"):
            if not selected[role]:
                log.info("%s: no %s topic %s; frames carry no %s", self.path, role, getattr(self.topics, role), role)
        return selected

    def close(self) -> None:
        if self._reader.stack is not None:
            self._reader.close()

    # -- the single pass ---------------------------------------------------------------------
    def frames(self) -> Iterator[Frame]:
        """Frames in colour-stamp order."""
        try:
            yield from self._frames()
        except InputError:
            raise
        except self._errors as err:
            raise BagReadError(f"{self.path}: bag unreadable ({_describe(err)})") from err
        finally:
            self.close()

    def _frames(self) -> Iterator[Frame]:
        roles = {c.id: role for role, conns in self._connections.items() for c in conns}
        wanted = [c for conns in self._connections.values() for c in conns]
        pending: list[tuple[int, int, np.ndarray]] = []  # (log_ns, stamp_ns, rgb)
        depth_buf: deque = deque()  # (log_ns, stamp_ns, depth)
        imu_buf: deque = deque()  # (log_ns, stamp_ns, accel)
        tf_buf: deque = deque()  # (log_ns, stamp_ns, T_world_cam)
        for conn, log_ns, raw in readahead.messages(self._reader, wanted):
            role = roles[conn.id]
            msg = self._reader.deserialize(raw, conn.msgtype)
            if role in ("rgb", "depth"):
                image = self._decode(msg, depth=role == "depth")
                if image is not None:
                    (pending if role == "rgb" else depth_buf).append((log_ns, _stamp_ns(msg.header), image))
            elif role == "imu":
                a = msg.linear_acceleration
                imu_buf.append((log_ns, _stamp_ns(msg.header), (a.x, a.y, a.z)))
            elif role == "tf":
                tf_buf.extend((log_ns, stamp, T) for stamp, T in self._groundtruth(msg))
            else:
                self._K_info = self._camera_info_K(msg)
            if pending and pending[0][0] < log_ns - self.horizon_ns:
                ready = [p for p in pending if p[0] < log_ns - self.horizon_ns]
                pending = [p for p in pending if p[0] >= log_ns - self.horizon_ns]
                yield from self._emit(ready, depth_buf, imu_buf, tf_buf)
            for buf in (depth_buf, imu_buf, tf_buf):
                while buf and buf[0][0] < log_ns - 3 * self.horizon_ns:
                    buf.popleft()
        yield from self._emit(pending, depth_buf, imu_buf, tf_buf)
        if self.stats.frames_without_depth and self._connections["depth"]:
            log.warning("%s: %d frame(s) without depth within %.3f s", self.path, self.stats.frames_without_depth,
                        self.tol_ns * 1e-9)

    def _decode(self, msg, *, depth: bool) -> np.ndarray | None:
        if is_depth_encoding(msg.encoding) != depth:  # raises UnsupportedEncodingError for unknown ones
            kind = "depth" if depth else "colour"
            raise ImageDecodeError(f"{self.path}: the {kind} topic carries {msg.encoding} images")
        try:
            return decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data, bool(msg.is_bigendian))
        except ImageDecodeError as err:
            self.stats.skipped_images += 1
            log.warning("%s: skipped image at %d ns (%s)", self.path, _stamp_ns(msg.header), err)
            return None

    def _groundtruth(self, msg) -> list[tuple[int, np.ndarray]]:
        out = []
        for tf in msg.transforms:
            if (same_frame(tf.header.frame_id, self.topics.world_frame)
                    and same_frame(tf.child_frame_id, self.topics.camera_frame)):
                t, q = tf.transform.translation, tf.transform.rotation
                T_world_cam = pose_from_tq(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w]))
                out.append((_stamp_ns(tf.header), T_world_cam))
        return out

    def _camera_info_K(self, msg) -> tuple[np.ndarray, np.ndarray | None]:
        """(K, distortion) of a camera_info, or of the bag's camera when it holds the ROS default."""
        K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(3, 3)
        if self._camera is not None and np.allclose(K, ROS_DEFAULT_K):
            if self._K_info is None:
                log.info("%s: camera_info holds the ROS default intrinsics; using the calibrated %s camera", self.path,
                         self._camera.name)
            return self._camera.K.copy(), self._camera.distortion_array
        try:
            return K, opencv_distortion(msg.d if hasattr(msg, "d") else msg.D, getattr(msg, "distortion_model", ""))
        except ValueError as err:
            if self._K_info is None:
                log.warning("%s: camera_info %s: the images are used without undistortion", self.path, err)
            return K, None

    def _emit(self, ready, depth_buf, imu_buf, tf_buf) -> Iterator[Frame]:
        if not ready:
            return
        ready.sort(key=lambda p: p[1])
        depth_stamps = np.array([d[1] for d in depth_buf], dtype=np.int64)
        depth_order = np.argsort(depth_stamps, kind="stable")
        imu_stamps = np.array([s[1] for s in imu_buf], dtype=np.int64)
        imu_order = np.argsort(imu_stamps, kind="stable")
        imu_values = np.array([s[2] for s in imu_buf], dtype=np.float64).reshape(-1, 3)[imu_order]
        poses = poses_at(_trajectory(tf_buf), [p[1] for p in ready], self.gt_gap_ns)
        match = nearest_within([p[1] for p in ready], depth_stamps[depth_order], self.tol_ns)
        K, distortion = self._override or self._K_info or (None, None)
        for (_, stamp, rgb), pose, j in zip(ready, poses, match):
            if stamp <= self._last_stamp:
                self.stats.skipped_out_of_order += 1
                log.warning("%s: skipped colour image at %d ns (not after the previous one)", self.path, stamp)
                continue
            self._last_stamp = stamp
            depth = depth_buf[depth_order[j]][2] if j >= 0 else None
            if depth is not None and depth.shape != rgb.shape[:2]:
                log.warning("%s: depth %s and colour %s sizes differ at %d ns; depth dropped", self.path, depth.shape,
                            rgb.shape[:2], stamp)
                depth = None
            self.stats.frames_without_depth += depth is None
            mean, samples = accel_window(imu_stamps[imu_order], imu_values, stamp, self.half_window_ns)
            self.stats.frames += 1
            yield Frame(stamp_ns=stamp, rgb=rgb, depth=depth, accel=mean, accel_samples=samples,
                        K=None if K is None else K.copy(), distortion=None if distortion is None else distortion.copy(),
                        T_world_cam_gt=pose)


def _trajectory(tf_buf) -> Trajectory | None:
    if not tf_buf:
        return None
    stamps = np.array([s for _, s, _ in tf_buf], dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], np.stack([tf_buf[i][2] for i in order])
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    return Trajectory(stamps[keep], poses[keep])


def open_reader(path: str | pathlib.Path):
    """An open ``rosbags.highlevel.AnyReader`` of a ROS 1 .bag, a ROS 2 bag folder or a .mcap/.db3
    file (typestore of its format for bags without message definitions).  Raises
    SourceNotFoundError when it is missing and BagReadError when it is not a readable bag."""
    from rosbags.highlevel import AnyReader

    path = pathlib.Path(path)
    if not path.exists():
        raise SourceNotFoundError(f"bag not found: {path}")
    if path.is_file() and path.suffix not in (".bag", ".mcap", ".db3"):
        raise BagReadError(f"{path}: expected a ROS 1 .bag file, a ROS 2 bag folder or a .mcap/.db3 file")
    try:
        reader = AnyReader([path], default_typestore=typestore(bag_format(path)))
        reader.open()
    except _read_errors() as err:
        raise BagReadError(f"{path}: not a readable ROS 1 or ROS 2 bag ({_describe(err)})") from err
    return reader


def bag_format(path: str | pathlib.Path) -> str:
    """ROS1 for a .bag file, else ROS2 (a bag folder or a .mcap/.db3 file)."""
    return ROS1 if pathlib.Path(path).suffix == ".bag" else ROS2


def _describe(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0]


def read_bag(path: str | pathlib.Path, *, topics: BagTopics = TUM_TOPICS, assoc_tol_s: float = 0.02,
             accel_window_s: float = 0.05, intrinsics="auto", gt_max_gap_s: float = 0.05,
             horizon_s: float = 1.0) -> Iterator[Frame]:
    """Frames of a ROS 1 (.bag) or ROS 2 (folder) bag in colour-stamp order; see the module docstring.

    Opening errors (missing file, unreadable bag, missing colour topic) are raised here, at once;
    damage found later in the bag raises BagReadError from the iterator.
    """
    return BagSource(path, topics=topics, assoc_tol_s=assoc_tol_s, accel_window_s=accel_window_s,
                     intrinsics=intrinsics, gt_max_gap_s=gt_max_gap_s, horizon_s=horizon_s).frames()

