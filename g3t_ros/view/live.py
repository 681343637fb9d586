"""``g3t view --live``: an rclpy node that shows the mapper's outputs as they come.

Subscribes (relative names, so ``--ros-args -r __ns:=/robot1`` moves it with the nodes) to
``g3t/map`` (PointCloud2 x, y, z, rgb; RELIABLE + TRANSIENT_LOCAL, so a viewer started late gets
the current map), ``g3t/path`` (nav_msgs/Path, latched) and ``g3t/pose`` (PoseStamped).  The
executor thread only keeps the newest message of each topic; a worker thread
(``g3t_ros.ros.worker``, one waiting wake-up at most) decodes them (``g3t_ros.ros.convert``) and
updates the scene, so a map republished faster than it can be shown costs only the newest (the
log line of each map shown counts the ones skipped).  A message that cannot be decoded is skipped
and counted (a warning the first time, then at most every 5 s).  The mapper republishes the whole map after each
optimisation; the scene sends the browser only the tiles that changed, at most its point cap.
"""
from __future__ import annotations

import threading
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from g3t_ros.counting import CountingWarner
from g3t_ros.ros import convert
from g3t_ros.ros.runtime import reliable_qos, subscription_events
from g3t_ros.ros.worker import Worker
from g3t_ros.view.scene import ViewScene

TOPICS = {"map": ("g3t/map", PointCloud2), "path": ("g3t/path", Path), "pose": ("g3t/pose", PoseStamped)}


class LiveViewNode(Node):
    """Feeds ``scene`` from the topics above."""

    def __init__(self, scene: ViewScene, **kwargs):
        super().__init__("g3t_view", **kwargs)
        self._scene = scene
        self._lock = threading.Lock()
        self._newest: dict = {}
        self._maps_skipped = 0  # since the last map shown
        self._skip = CountingWarner(self.get_logger(), {})  # messages that cannot be shown, by topic
        self._worker = Worker("g3t_view_worker", self._show_newest, 1, self._on_error)
        for kind, (topic, msg_type) in TOPICS.items():
            qos = reliable_qos(10) if kind == "pose" else reliable_qos(1, latched=True)
            events = subscription_events(lambda policy, topic=topic: self.get_logger().warning(
                f"a publisher on {topic} offers QoS this viewer cannot match ({policy}): it shows nothing of it"))
            self.create_subscription(msg_type, topic, lambda msg, kind=kind: self._on_message(kind, msg), qos,
                                     event_callbacks=events)
        names = ", ".join(self.resolve_topic_name(topic) for topic, _ in TOPICS.values())
        self.get_logger().info(f"showing {names}")

    def _on_message(self, kind: str, msg) -> None:
        with self._lock:
            if kind == "map" and "map" in self._newest:
                self._maps_skipped += 1
            self._newest[kind] = msg
        self._worker.put(None)

    def _show_newest(self, _wake) -> None:
        with self._lock:
            newest, self._newest = self._newest, {}
        for kind in ("path", "map", "pose"):  # the path first: the map's height cut follows the cameras
            if kind not in newest:
                continue
            try:
                self._show(kind, newest[kind])
            except ValueError as exc:  # MessageError, or a pose with an invalid quaternion
                self._skip(f"{kind}_invalid", f"{TOPICS[kind][0]}: not shown: {exc}")

    def _show(self, kind: str, msg) -> None:
        if kind == "path":
            self._scene.show_trajectory(convert.path_to_arrays(msg)[1])
        elif kind == "pose":
            self._scene.show_pose(convert.pose_to_matrix(msg.pose))
        else:
            started = time.perf_counter()
            update = self._scene.show_map(*convert.cloud_to_xyz_rgb(msg))
            with self._lock:
                skipped, self._maps_skipped = self._maps_skipped, 0
            self.get_logger().info(
                f"map {update.points_in} points: {len(update.changed)} tiles sent ({update.bytes / 1e3:.0f} kB), "
                f"{len(update.removed)} removed, in {1e3 * (time.perf_counter() - started):.0f} ms"
                + (f" ({skipped} older maps skipped)" if skipped else ""))

    def _on_error(self, _item, exc: Exception) -> None:
        self.get_logger().error(f"viewer update failed: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        self._worker.close()
