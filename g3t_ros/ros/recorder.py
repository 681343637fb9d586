"""Records every ``g3t/*`` topic of its node's namespace (as discovered; ``/g3t/*`` at the root) to
a ROS 2 bag in MCAP storage (rosbags writer), under the resolved names.

Messages are stored as received (raw CDR, no deserialisation).  Latched topics (``g3t/map``,
``g3t/path``, ``g3t/grid``, the chunk topics) are subscribed RELIABLE + TRANSIENT_LOCAL so what they hold is
recorded even if it was published before the recorder saw the topic.  The log time of each message is
``now_ns()`` (the replay passes the player's bag time, so the recording lines up with the input
bag in Foxglove).
"""
from __future__ import annotations

import pathlib
import threading
import time
from typing import Callable

from g3t_ros.ros.topics import CONTRACT, LATCHED, PREFIX


class TopicRecorder:
    """The contract's topics are subscribed at once (not only when discovered), so nothing
    published after the recorder starts can be missed while discovery catches up; ``counts`` and
    the bag's connections are keyed by resolved names (``/g3t/map``)."""

    def __init__(self, node, out: str | pathlib.Path, prefix: str = PREFIX,
                 now_ns: Callable[[], int] | None = None):
        from rosbags.rosbag2 import StoragePlugin, Writer

        from g3t_ros.io.bag_layout import ROS2, typestore

        self.node, self.prefix = node, node.resolve_topic_name(prefix.rstrip("/")) + "/"
        self._latched = {node.resolve_topic_name(t) for t in LATCHED}
        self.path = pathlib.Path(out)
        self._store = typestore(ROS2)
        self._now_ns = now_ns or time.time_ns
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._lock = threading.Lock()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self._closed = False
        for topic, msgtype in CONTRACT.items():
            topic = node.resolve_topic_name(topic)
            if topic.startswith(self.prefix):
                self._subscribe(topic, msgtype)
        self._timer = node.create_timer(0.2, self.discover)

    def discover(self) -> None:
        """Subscribe to every new topic under the prefix."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic.startswith(self.prefix) and topic not in self._connections and topic not in self.skipped:
                self._subscribe(topic, types[0])

    def _subscribe(self, topic: str, msgtype: str) -> None:
        from g3t_ros.ros.player import message_class
        from g3t_ros.ros.runtime import reliable_qos, subscription_events

        cls = message_class(msgtype)
        if cls is None or msgtype not in self._store.fielddefs:
            self.skipped[topic] = f"type {msgtype} unknown"
            return
        with self._lock:
            if self._closed:
                return
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)
            self.counts[topic] = 0
        qos = reliable_qos(10, latched=True) if topic in self._latched else reliable_qos(100)
        self.node.create_subscription(cls, topic, lambda data, t=topic: self._write(t, data), qos, raw=True,
                                      event_callbacks=subscription_events())

    def _write(self, topic: str, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._connections[topic], self._now_ns(), data)
            self.counts[topic] += 1

    def close(self) -> dict[str, int]:
        """Finish the bag; returns messages per topic."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self.node.destroy_timer(self._timer)
                self._writer.close()
        return dict(self.counts)
