"""The topic contract's names (README, "Topic contract"), relative to a node's namespace.

``-r __ns:=/robot1`` on the executables moves a whole pipeline (``/robot1/g3t/map``, ...); at the
root namespace the names resolve to ``/g3t/...``.  ``/diagnostics`` stays absolute
(``g3t_ros.ros.status``), as every ROS 2 node's does, and so does ``/clock``.
"""
from __future__ import annotations

from g3t_ros.io.bag_layout import TUM_TOPICS

CHUNK_POINTS, CHUNK_POSES, CHUNK_INFO = "g3t/chunk/points", "g3t/chunk/poses", "g3t/chunk/info"
CHUNK_TOPICS = {"points": CHUNK_POINTS, "poses": CHUNK_POSES, "info": CHUNK_INFO}  # one chunk's three parts
CAMERA_TO_GRAVITY = "g3t/camera_to_gravity"
PLACES = "g3t/places"
MAP, PATH, POSE, GRID = "g3t/map", "g3t/path", "g3t/pose", "g3t/grid"
INFERENCE_STATUS, MAPPER_STATUS = "g3t/status", "g3t/mapper/status"
PREFIX = "g3t/"

# name -> message type; the latched ones are RELIABLE + TRANSIENT_LOCAL (a late subscriber gets them)
CONTRACT = {
    CHUNK_POINTS: "sensor_msgs/msg/PointCloud2", CHUNK_POSES: "nav_msgs/msg/Path", CHUNK_INFO: "std_msgs/msg/String",
    CAMERA_TO_GRAVITY: "geometry_msgs/msg/PoseStamped", MAP: "sensor_msgs/msg/PointCloud2",
    PATH: "nav_msgs/msg/Path", POSE: "geometry_msgs/msg/PoseStamped", GRID: "nav_msgs/msg/OccupancyGrid",
    INFERENCE_STATUS: "std_msgs/msg/String", MAPPER_STATUS: "std_msgs/msg/String",
    PLACES: "sensor_msgs/msg/PointCloud2",
}
LATCHED = (MAP, PATH, GRID, CHUNK_POINTS, CHUNK_POSES, CHUNK_INFO, PLACES)
# a mapper with robots: per robot, its path (nav_msgs/Path) and, once merged, its map frame's
# transform into the merged map (geometry_msgs/TransformStamped), both latched
ROBOT_PATH, ROBOT_TRANSFORM = "path", "transform"


def robot_topic(robot: str, name: str) -> str:
    """``g3t/robots/<robot>/<name>``: a mapper's output about one of its robots."""
    return f"g3t/robots/{robot}/{name}"


def in_namespace(namespace: str, topic: str) -> str:
    """``topic`` of the pipeline in the relative ``namespace`` (``robot1/g3t/chunk/points``); the
    topic itself for the node's own namespace ("")."""
    return f"{namespace}/{topic}" if namespace else topic

# the inference node's inputs (relative names) -> their TUM names, relative too so that a
# namespace moves them (``/robot1/camera/rgb/image_color``); a user's -r image:=... wins
TUM_BAG_TOPICS = {"image": TUM_TOPICS.rgb, "depth": TUM_TOPICS.depth, "camera_info": TUM_TOPICS.rgb_info,
                  "imu": TUM_TOPICS.imu}  # the names in the bags
TUM_INPUTS = {name: topic.lstrip("/") for name, topic in TUM_BAG_TOPICS.items()}

# the nodes' services, relative to their namespace (the nodes declare them private: ~/flush)
FLUSH, SAVE_MAP, RESET = "inference_node/flush", "mapper_node/save_map", "mapper_node/reset"
