"""Write RGB-D + accelerometer + ground truth as a bag in the TUM layout (rosbags, no ROS runtime).

ROS 1 bags (``.bag``, optionally bz2-compressed chunks as in the official TUM bags) or ROS 2
bag folders (sqlite3 or MCAP storage, optionally zstd-compressed messages).  Every message's
bag time equals its header stamp.  Call the ``write_*`` methods in time order.
"""
from __future__ import annotations

import pathlib
import shutil

import numpy as np

from g3t_ros.geometry.rotations import tq_from_pose
from g3t_ros.io.bag_layout import (
    CAMERA_INFO,
    IMAGE,
    IMU,
    ROS1,
    ROS2,
    STORAGES,
    TF_TYPES,
    TUM_TOPICS,
    BagTopics,
    frame_name,
    typestore,
)
from g3t_ros.io.encodings import encode_image
from g3t_ros.io.errors import BagWriteError


class TumBagWriter:
    """Context manager writing one bag; on an exception the partial output is removed.

    fmt: 'ros1' (``path`` must end in .bag) or 'ros2' (``path`` is the bag folder).
    compress: bz2 chunks (ROS 1) or zstd per message (ROS 2).  storage: ROS 2 only.
    """

    def __init__(self, path: str | pathlib.Path, fmt: str = ROS1, *, compress: bool = False,
                 storage: str = "sqlite3", topics: BagTopics = TUM_TOPICS) -> None:
        self.path = pathlib.Path(path)
        self.fmt = fmt
        self.topics = topics
        self.store = typestore(fmt)
        self._types = self.store.types
        if self.path.exists():
            raise BagWriteError(f"{self.path} exists already, not overwriting")
        if fmt == ROS1:
            from rosbags.rosbag1 import Writer

            if self.path.suffix != ".bag":
                raise BagWriteError(f"a ROS 1 bag path must end in .bag: {self.path}")
            self._writer = Writer(self.path)
            if compress:
                self._writer.set_compression(Writer.CompressionFormat.BZ2)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer
            from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

            if storage not in STORAGES:
                raise BagWriteError(f"ROS 2 storage must be one of {STORAGES}, got {storage!r}")
            if self.path.suffix == ".bag":
                raise BagWriteError(f"a ROS 2 bag is a folder; drop the .bag suffix: {self.path}")
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
            if compress:
                self._writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        self._connections: dict[str, object] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> TumBagWriter:
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._writer.close()
        if exc_type is not None:
            if self.path.is_dir():
                shutil.rmtree(self.path, ignore_errors=True)
            else:
                self.path.unlink(missing_ok=True)

    # -- message building -------------------------------------------------------------------
    def _header(self, topic: str, stamp_ns: int, frame_id: str):
        stamp = self._types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                           nanosec=int(stamp_ns % 1_000_000_000))
        fields = {"stamp": stamp, "frame_id": frame_name(frame_id, self.fmt)}
        if self.fmt == ROS1:
            fields["seq"] = self._seq.get(topic, 0)
            self._seq[topic] = fields["seq"] + 1
        return self._types["std_msgs/msg/Header"](**fields)

    def _write(self, topic: str, msgtype: str, stamp_ns: int, msg) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
        raw = self.store.serialize_ros1(msg, msgtype) if self.fmt == ROS1 else self.store.serialize_cdr(msg, msgtype)
        self._writer.write(self._connections[topic], int(stamp_ns), raw)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _image(self, topic: str, stamp_ns: int, array: np.ndarray, encoding: str) -> None:
        data, step = encode_image(array, encoding)
        msg = self._types[IMAGE](
            header=self._header(topic, stamp_ns, self.topics.optical_frame), height=array.shape[0],
                                 width=array.shape[1],
            encoding=encoding, is_bigendian=0, step=step, data=np.frombuffer(data, dtype=np.uint8),
        )
        self._write(topic, IMAGE, stamp_ns, msg)

    # -- public writers ---------------------------------------------------------------------
    def write_rgb(self, stamp_ns: int, rgb: np.ndarray, encoding: str = "rgb8") -> None:
        """(H, W, 3) uint8 RGB on the colour topic."""
        self._image(self.topics.rgb, stamp_ns, rgb, encoding)

    def write_depth(self, stamp_ns: int, depth_m: np.ndarray, encoding: str = "32FC1") -> None:
        """(H, W) metres (NaN = no reading) on the depth topic; 32FC1 keeps NaN, 16UC1 writes 0."""
        self._image(self.topics.depth, stamp_ns, depth_m, encoding)

    def write_camera_info(self, stamp_ns: int, K: np.ndarray, width: int, height: int, *, depth: bool = False,
                          distortion: np.ndarray | None = None) -> None:
        """camera_info of the (unrectified) images: K and the plumb-bob ``distortion`` (zeros: none)."""
        topic = self.topics.depth_info if depth else self.topics.rgb_info
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        P = np.hstack([K, np.zeros((3, 1))])
        roi = self._types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                              do_rectify=False)
        D = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
        matrices = {"D": D, "K": K.ravel(), "R": np.eye(3).ravel(), "P": P.ravel()}
        if self.fmt == ROS2:
            matrices = {key.lower(): value for key, value in matrices.items()}
        msg = self._types[CAMERA_INFO](
            header=self._header(topic, stamp_ns, self.topics.optical_frame), height=int(height), width=int(width),
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **matrices,
        )
        self._write(topic, CAMERA_INFO, stamp_ns, msg)

    def write_imu(self, stamp_ns: int, accel: np.ndarray) -> None:
        """Accelerometer sample (3,) m/s^2; orientation and angular velocity marked unknown (cov[0] = -1)."""
        unknown = np.zeros(9)
        unknown[0] = -1.0
        vec3, quat = self._types["geometry_msgs/msg/Vector3"], self._types["geometry_msgs/msg/Quaternion"]
        ax, ay, az = (float(v) for v in accel)
        msg = self._types[IMU](
            header=self._header(self.topics.imu, stamp_ns, self.topics.imu_frame),
            orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=unknown,
            angular_velocity=vec3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=unknown.copy(),
            linear_acceleration=vec3(x=ax, y=ay, z=az), linear_acceleration_covariance=np.zeros(9),
        )
        self._write(self.topics.imu, IMU, stamp_ns, msg)

    def write_groundtruth(self, stamp_ns: int, T_world_cam: np.ndarray) -> None:
        """``world_frame -> camera_frame`` = T_world_cam on tf, plus an identity
        ``camera_frame -> optical_frame`` so image frame ids connect to the world."""
        t, q = tq_from_pose(np.asarray(T_world_cam, dtype=np.float64))
        identity = np.eye(4)
        transforms = [
            self._transform(stamp_ns, self.topics.world_frame, self.topics.camera_frame, t, q),
            self._transform(stamp_ns, self.topics.camera_frame, self.topics.optical_frame, *tq_from_pose(identity)),
        ]
        msgtype = TF_TYPES[self.fmt]
        self._write(self.topics.tf, msgtype, stamp_ns, self._types[msgtype](transforms=transforms))

    def _transform(self, stamp_ns: int, parent: str, child: str, t: np.ndarray, q: np.ndarray):
        types = self._types
        transform = types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )
        return types["geometry_msgs/msg/TransformStamped"](
            header=self._header(self.topics.tf, stamp_ns, parent), child_frame_id=frame_name(child, self.fmt),
            transform=transform,
        )
