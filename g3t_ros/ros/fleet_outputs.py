"""A multi-robot mapper's per-robot outputs (names relative to its namespace, ``g3t_ros.ros.topics``).

* ``g3t/robots/<robot>/path`` nav_msgs/Path, latched: the robot's keyframe poses, in the merged
  ``map`` frame once the robot is merged, in its own ``<robot>/map`` frame before (the header's
  frame_id says which);
* ``g3t/robots/<robot>/transform`` geometry_msgs/TransformStamped, latched, once merged:
  ``map -> <robot>/map`` (``T_merged_robot``, rigid: a non-metric robot's scale is in the status),
  sent at the merge and again whenever the robot graph moves it; the same on ``/tf_static`` where
  tf2 exists (``g3t_ros.ros.tf.FleetTf``).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Path
from rclpy.node import Node

from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.frames import rigid_from_similarity
from g3t_ros.ros import convert
from g3t_ros.ros.runtime import publisher_events, reliable_qos
from g3t_ros.ros.tf import FleetTf, transform_msg
from g3t_ros.ros.topics import ROBOT_PATH, ROBOT_TRANSFORM, robot_topic


class RobotOutputs:
    """``own_frame(robot)``: the frame id of a robot's own map (e.g. ``robot1/map``)."""

    def __init__(self, node: Node, robots: list[str], merged_frame: str, own_frame: Callable[[str], str]):
        latched, events = reliable_qos(1, latched=True), publisher_events()
        self._merged_frame, self._own_frame = merged_frame, own_frame
        self._path = {r: node.create_publisher(Path, robot_topic(r, ROBOT_PATH), latched, event_callbacks=events)
                      for r in robots}
        self._transform = {r: node.create_publisher(TransformStamped, robot_topic(r, ROBOT_TRANSFORM), latched,
                                                    event_callbacks=events) for r in robots}
        self._tf = FleetTf(node)
        self._sent: dict[str, np.ndarray] = {}  # the transform last sent per robot

    def publish(self, robot: str, trajectory: Trajectory, T_merged_robot: np.ndarray | None, stamp_ns: int) -> bool:
        """The robot's path, and its transform when it is merged and the transform changed since
        the last one sent; True when a transform was sent."""
        frame = self._merged_frame if T_merged_robot is not None else self._own_frame(robot)
        self._path[robot].publish(convert.path_msg(trajectory.stamps_ns, trajectory.T_world_cam, frame, stamp_ns))
        if T_merged_robot is None or (robot in self._sent and np.array_equal(self._sent[robot], T_merged_robot)):
            return False
        msg = transform_msg(rigid_from_similarity(T_merged_robot), self._merged_frame, self._own_frame(robot), stamp_ns)
        self._transform[robot].publish(msg)
        self._tf.publish(msg)
        self._sent[robot] = np.array(T_merged_robot)
        return True
