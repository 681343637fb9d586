"""The official TUM RGB-D bag layout (topics, frame ids, message types) and the rosbags
typestores used to read and write it.

ROS 1 frame names start with '/', which ROS 2 rejects: the writer drops the slash in ROS 2
bags and the reader compares frame names without it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

ROS1, ROS2 = "ros1", "ros2"
STORAGES = ("sqlite3", "mcap")  # ROS 2 storage plugins


@dataclass(frozen=True)
class BagTopics:
    """Topic and frame names of an RGB-D(-IMU) bag; defaults are the TUM RGB-D bags'.

    ``world_frame -> camera_frame`` on ``tf`` is the ground-truth pose T_world_cam of the
    colour camera's optical centre (TUM: /world -> /kinect).  Set a topic to "" to ignore it.
    """

    rgb: str = "/camera/rgb/image_color"
    depth: str = "/camera/depth/image"
    rgb_info: str = "/camera/rgb/camera_info"
    depth_info: str = "/camera/depth/camera_info"
    imu: str = "/imu"
    tf: str = "/tf"
    world_frame: str = "/world"
    camera_frame: str = "/kinect"
    optical_frame: str = "/openni_rgb_optical_frame"  # header.frame_id of images (depth is registered)
    imu_frame: str = "/openni_accelerometer_frame"


TUM_TOPICS = BagTopics()
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMU = "sensor_msgs/msg/Imu"
TF_TYPES = {ROS1: "tf/msg/tfMessage", ROS2: "tf2_msgs/msg/TFMessage"}
_TF_MSGDEF = "geometry_msgs/TransformStamped[] transforms"


def frame_name(name: str, fmt: str) -> str:
    """A frame id as written in a bag of ``fmt``: '/x' in ROS 1, 'x' in ROS 2."""
    bare = name.lstrip("/")
    return "/" + bare if fmt == ROS1 else bare


def same_frame(a: str, b: str) -> bool:
    """Frame names equal up to the leading '/' of ROS 1."""
    return a.lstrip("/") == b.lstrip("/")


@lru_cache(maxsize=None)
def typestore(fmt: str):
    """rosbags typestore for ``fmt`` (ROS 1 Noetic, ROS 2 Kilted), both knowing both tf message types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if fmt not in (ROS1, ROS2):
        raise ValueError(f"bag format must be {ROS1!r} or {ROS2!r}, got {fmt!r}")
    store = get_typestore(Stores.ROS1_NOETIC if fmt == ROS1 else Stores.ROS2_KILTED)
    missing = {name: _TF_MSGDEF for name in TF_TYPES.values() if name not in store.fielddefs}
    for name, msgdef in missing.items():
        store.register(get_types_from_msg(msgdef, name))
    return store
