"""The nodes' data topics (messages built by g3t_ros.ros.convert; stamps are int nanoseconds).

Names relative to the node's namespace (``g3t_ros.ros.topics``; ``/g3t/...`` at the root).

Inference node (``ChunkOutput``): ``g3t/chunk/info``, ``g3t/chunk/poses``, ``g3t/chunk/points``,
RELIABLE + TRANSIENT_LOCAL with the newest ``history`` chunks kept for subscribers that join late
(a mapper or recorder started later, or restarted); ``g3t/camera_to_gravity``, one PoseStamped
per sequential keyframe (orientation = R_grav_cam, stamp = source image stamp, each stamp once
and increasing); ``g3t/places``, one PointCloud2 per keyframe (``g3t_ros.ros.places_msg``), latched
with the places of about the chunks in the history.

Mapper node (``MapOutput``): ``g3t/map`` (PointCloud2 x, y, z, rgb), ``g3t/grid``
(nav_msgs/OccupancyGrid at floor height) and ``g3t/path`` (every keyframe's camera pose), all
latched, and ``g3t/pose`` (the newest keyframe's), in ``frame_id`` (z-up).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.io.nav2_map import OccupancyGrid as OccupancyGrid2D
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.places.place import Place
from g3t_ros.ros import convert
from g3t_ros.ros.places_msg import place_msg
from g3t_ros.ros.runtime import publisher_events, reliable_qos
from g3t_ros.ros.topics import CAMERA_TO_GRAVITY, CHUNK_TOPICS, GRID, MAP, PATH, PLACES, POSE


class ChunkOutput:
    def __init__(self, node: Node, history: int, stride: int, gravity_frame_id: str, frame_prefix: str = "",
                 places_history: int = 1):
        """``frame_prefix`` goes before the chunk frames' names (``<prefix>g3t_chunk_<id>``);
        ``gravity_frame_id`` is used as given (the node prefixes it too); ``places_history``: places
        kept for late subscribers."""
        self._stride, self._gravity_frame_id, self._frame_prefix = stride, gravity_frame_id, frame_prefix
        chunk_qos, events = reliable_qos(history, latched=True), publisher_events()
        self._points = node.create_publisher(PointCloud2, CHUNK_TOPICS["points"], chunk_qos,
                                             event_callbacks=events)
        self._poses = node.create_publisher(Path, CHUNK_TOPICS["poses"], chunk_qos, event_callbacks=events)
        self._info = node.create_publisher(String, CHUNK_TOPICS["info"], chunk_qos, event_callbacks=events)
        self._gravity = node.create_publisher(PoseStamped, CAMERA_TO_GRAVITY, reliable_qos(100),
                                              event_callbacks=events)
        self._places = node.create_publisher(PointCloud2, PLACES, reliable_qos(places_history, latched=True),
                                             event_callbacks=events)
        self._newest_gravity_stamp = -1

    def publish(self, pred: ChunkPrediction) -> None:
        """The chunk's three messages (info first), then its keyframes' gravity if sequential."""
        self._info.publish(convert.chunk_info_msg(pred, self._stride))
        self._poses.publish(convert.chunk_poses_msg(pred, self._frame_prefix))
        self._points.publish(convert.chunk_cloud_msg(pred, self._stride, self._frame_prefix))
        if pred.kind != "sequential":
            return
        for stamp, R in zip(pred.stamps, pred.R_grav_cam):
            if stamp > self._newest_gravity_stamp:
                self._gravity.publish(convert.rotation_stamped(R, int(stamp), self._gravity_frame_id))
                self._newest_gravity_stamp = int(stamp)

    def publish_places(self, places: list[Place]) -> None:
        """One ``g3t/places`` message per place (after its chunk's messages)."""
        for place in places:
            self._places.publish(place_msg(place, self._frame_prefix))


class MapOutput:
    def __init__(self, node: Node, frame_id: str):
        self._frame_id, events = frame_id, publisher_events()
        latched = reliable_qos(1, latched=True)
        self._map = node.create_publisher(PointCloud2, MAP, latched, event_callbacks=events)
        self._path = node.create_publisher(Path, PATH, latched, event_callbacks=events)
        self._pose = node.create_publisher(PoseStamped, POSE, reliable_qos(10), event_callbacks=events)
        self._grid = node.create_publisher(OccupancyGrid, GRID, latched, event_callbacks=events)

    def publish_map(self, xyz: np.ndarray, rgb: np.ndarray, stamp_ns: int) -> None:
        """(M, 3) float32 map points, (M, 3) uint8 colours; header stamp ``stamp_ns``."""
        self._map.publish(convert.map_cloud_msg(xyz, rgb, stamp_ns, self._frame_id))

    def publish_grid(self, grid: OccupancyGrid2D, stamp_ns: int) -> None:
        """The occupancy grid at floor height (``g3t_ros.io.nav2_map.OccupancyGrid``)."""
        self._grid.publish(convert.occupancy_grid_msg(grid, self._frame_id, stamp_ns))

    def publish_path(self, trajectory: Trajectory, stamp_ns: int) -> None:
        """The trajectory (T_map_cam per keyframe) as the path, its last pose as the pose."""
        stamps, poses = trajectory.stamps_ns, trajectory.T_world_cam
        self._path.publish(convert.path_msg(stamps, poses, self._frame_id, stamp_ns))
        if len(stamps):
            self._pose.publish(convert.pose_stamped(poses[-1], int(stamps[-1]), self._frame_id))
