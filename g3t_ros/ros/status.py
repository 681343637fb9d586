"""A node's health output: its status dict as JSON on a status topic and on ``/diagnostics``.

The status topic (std_msgs/String, RELIABLE, depth 10) carries ``json.dumps(status())``.  The
diagnostics carry one DiagnosticStatus named ``name``, hardware id ``g3t_ros``,
every status value as a string, level WARN while any of the ``warn_when`` entries is non-zero
(else OK), and ``summary(status)`` as its message.
"""
from __future__ import annotations

import json
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Header, String

from g3t_ros.ros.runtime import publisher_events, reliable_qos

DIAGNOSTICS_TOPIC = "/diagnostics"


class StatusReporter:
    def __init__(self, node: Node, topic: str, name: str, status: Callable[[], dict],
                 summary: Callable[[dict], str], warn_when: tuple[str, ...]):
        self._node, self._name, self._status = node, name, status
        self._summary, self._warn_when = summary, warn_when
        events = publisher_events()
        self._pub_status = node.create_publisher(String, topic, reliable_qos(10), event_callbacks=events)
        self._pub_diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, reliable_qos(10),
                                                      event_callbacks=events)
        self.last: dict = {}  # the newest status published

    def publish(self, diagnostics: bool = False) -> None:
        """Publish the status now, and the diagnostics too with ``diagnostics``."""
        status = self.last = self._status()
        self._pub_status.publish(String(data=json.dumps(status)))
        if diagnostics:
            level = DiagnosticStatus.WARN if any(status[k] for k in self._warn_when) else DiagnosticStatus.OK
            entry = DiagnosticStatus(level=level, name=self._name, hardware_id="g3t_ros",
                                     message=self._summary(status),
                                     values=[KeyValue(key=k, value=str(v)) for k, v in status.items()])
            header = Header(stamp=self._node.get_clock().now().to_msg())
            self._pub_diagnostics.publish(DiagnosticArray(header=header, status=[entry]))
