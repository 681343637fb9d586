"""The mapper's one TF transform (REP-105), where tf2 exists.

ROS 2 from PyPI has no tf2_ros (FACTS.md §5): there ``MapTf`` says so once at start and publishes
nothing (``g3t/pose`` and ``g3t/path`` carry the same poses).  In a ROS 2 workspace it broadcasts,
after each optimisation, for the newest keyframe (pose ``T_map_cam`` at stamp ``t``):

* with ``odom_frame`` set and the camera's frame (the images' ``header.frame_id``) known in TF
  under it: ``map -> odom`` = ``T_map_cam @ inv(T_odom_cam(t))``, the correction of the robot's
  odometry, as SLAM nodes publish it (rtabmap, slam_toolbox);
* otherwise ``map -> <camera frame>`` = ``T_map_cam`` (a hand-held camera with no robot model).

Frame names carry the nodes' ``frame_prefix``; the camera frame is used as the images name it.
With several robots (``mapper_node`` with ``robots``) the mapper also broadcasts, on ``/tf_static``,
``map -> <robot>/map`` for each merged robot (``FleetTf``).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import TransformStamped

from g3t_ros.geometry.rotations import pose_from_tq
from g3t_ros.ros import convert


def T_map_odom(T_map_cam: np.ndarray, T_odom_cam: np.ndarray) -> np.ndarray:
    """The map -> odom transform that puts the camera where the map has it: T_map_cam T_cam_odom."""
    return np.asarray(T_map_cam, dtype=np.float64) @ np.linalg.inv(np.asarray(T_odom_cam, dtype=np.float64))


def transform_msg(T_parent_child: np.ndarray, parent: str, child: str, stamp_ns: int) -> TransformStamped:
    """(4, 4) rigid T_parent_child -> geometry_msgs/TransformStamped (header.frame_id = parent)."""
    pose = convert.pose_msg(T_parent_child)
    msg = TransformStamped(header=convert.make_header(stamp_ns, parent), child_frame_id=child)
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        pose.position.x, pose.position.y, pose.position.z)
    msg.transform.rotation = pose.orientation
    return msg


def tf2_module(node, what: str):
    """The tf2_ros module, or None where it is not installed (ROS 2 from PyPI), said once in ``node``'s
    log with ``what`` carries the transforms instead."""
    try:
        import tf2_ros
    except ImportError:
        node.get_logger().info(f"tf2_ros is not installed (ROS 2 from PyPI): this mapper publishes no TF; {what}")
        return None
    return tf2_ros


class MapTf:
    """Broadcasts ``map -> odom`` or ``map -> camera`` (see the module docstring) on ``node``."""

    def __init__(self, node, map_frame: str, odom_frame: str):
        self._node, self._map_frame, self._odom_frame = node, map_frame, odom_frame
        tf2_ros = tf2_module(node, "g3t/pose and g3t/path carry the camera poses")
        self.available = tf2_ros is not None
        if not self.available:
            return
        self._broadcaster = tf2_ros.TransformBroadcaster(node)
        self._buffer = tf2_ros.Buffer() if odom_frame else None
        self._listener = tf2_ros.TransformListener(self._buffer, node) if odom_frame else None
        self.lookups_failed = 0

    def publish(self, T_map_cam: np.ndarray, stamp_ns: int, camera_frame: str) -> None:
        """The transform for the newest keyframe (``camera_frame``: its images' frame id)."""
        if not self.available or not camera_frame:
            return
        if self._odom_frame:
            T_odom_cam = self._lookup(self._odom_frame, camera_frame, stamp_ns)
            if T_odom_cam is None:
                return
            msg = transform_msg(T_map_odom(T_map_cam, T_odom_cam), self._map_frame, self._odom_frame, stamp_ns)
        else:
            msg = transform_msg(T_map_cam, self._map_frame, camera_frame, stamp_ns)
        self._broadcaster.sendTransform(msg)

    def _lookup(self, parent: str, child: str, stamp_ns: int) -> np.ndarray | None:
        from rclpy.time import Time

        try:
            t = self._buffer.lookup_transform(parent, child, Time(nanoseconds=int(stamp_ns)))
        except Exception as exc:  # tf2's LookupException, ExtrapolationException, ...: counted, logged
            self.lookups_failed += 1
            self._node.get_logger().warning(f"no TF {parent} -> {child} at {stamp_ns} ns ({type(exc).__name__}): "
                                            "map -> odom not updated", throttle_duration_sec=5.0)
            return None
        r, p = t.transform.rotation, t.transform.translation
        return pose_from_tq(np.array([p.x, p.y, p.z]), np.array([r.x, r.y, r.z, r.w]))


class FleetTf:
    """Broadcasts ``merged map -> <robot map>`` (``T_merged_robot``, rigid) on ``/tf_static`` where tf2
    exists (nothing otherwise: ``g3t/robots/<robot>/transform`` carries it).  Every robot's newest
    transform goes out in each message: ``/tf_static`` keeps only the last one for late subscribers."""

    def __init__(self, node):
        tf2_ros = tf2_module(node, "g3t/robots/<robot>/transform carries each robot's transform")
        self._broadcaster = None if tf2_ros is None else tf2_ros.StaticTransformBroadcaster(node)
        self._newest: dict[str, TransformStamped] = {}  # child frame -> its newest transform

    def publish(self, msg: TransformStamped) -> None:
        if self._broadcaster is not None:
            self._newest[msg.child_frame_id] = msg
            self._broadcaster.sendTransform(list(self._newest.values()))
