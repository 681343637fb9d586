"""The nodes' executor set-up (g3t_ros.ros.runtime) over real DDS, in a separate node process.

``ServiceOffload``: a service whose work blocks must leave the executor free: the work here
waits for a message that only the same node's subscription callback can deliver, so the
request is answered only if the executor keeps taking messages meanwhile.  A failing service
answers ``success=False``, and the node's idle CPU stays near zero after traffic.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import ros_helpers as rh

SERVER = r'''
import threading
from std_msgs.msg import String
from std_srvs.srv import Trigger
from rclpy.node import Node
from g3t_ros.ros.runtime import ServiceOffload, reliable_qos, spin_node


class Server(Node):
    def __init__(self):
        super().__init__("offload_server")
        self.released = threading.Event()
        self.received = 0
        self.create_subscription(String, "/offload/release", self._on_release, reliable_qos(10))
        self.create_subscription(String, "/offload/traffic", self._on_traffic, reliable_qos(1000))
        self._offload = ServiceOffload(self)
        self._offload.create_service(Trigger, "~/wait_release", self._wait_release)
        self._offload.create_service(Trigger, "~/fail", self._fail)

    def _on_release(self, msg):
        self.released.set()

    def _on_traffic(self, msg):
        self.received += 1

    def _wait_release(self, request, response):
        response.success = self.released.wait(timeout=20.0)
        response.message = f"released after {self.received} traffic messages"
        return response

    def _fail(self, request, response):
        raise RuntimeError("disk full")

    def close(self):
        self._offload.close()


raise SystemExit(spin_node(Server, None))
'''


def _cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.fixture
def server(ros_env, tmp_path):
    env = dict(ros_env, PYTHONUNBUFFERED="1")
    log = open(tmp_path / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-c", SERVER], env=env, stdout=log, stderr=subprocess.STDOUT)
    yield proc
    rh.stop_node(proc)
    log.close()


def test_offloaded_service_leaves_the_executor_taking_messages(server, ros_env):
    import rclpy
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from g3t_ros.ros.runtime import reliable_qos

    rclpy.init()
    node = rclpy.create_node("offload_client")
    try:
        wait_client = node.create_client(Trigger, "/offload_server/wait_release")
        fail_client = node.create_client(Trigger, "/offload_server/fail")
        release = node.create_publisher(String, "/offload/release", reliable_qos(10))
        traffic = node.create_publisher(String, "/offload/traffic", reliable_qos(1000))
        rh.spin_until(node, lambda: wait_client.service_is_ready() and fail_client.service_is_ready()
                      and release.get_subscription_count() > 0 and traffic.get_subscription_count() > 0,
                      30, "the offload server", [server])
        waiting = wait_client.call_async(Trigger.Request())
        rh.spin_for(node, 0.5)
        assert not waiting.done()  # the work is blocked on the release message
        for i in range(300):
            traffic.publish(String(data=str(i)))
        release.publish(String(data="go"))
        rh.spin_until(node, waiting.done, 20, "the blocked service to answer", [server])
        assert waiting.result().success, waiting.result().message

        failing = fail_client.call_async(Trigger.Request())
        rh.spin_until(node, failing.done, 20, "the failing service to answer", [server])
        assert not failing.result().success
        assert failing.result().message == "RuntimeError: disk full"

        # and the executor is idle when nothing arrives
        rh.spin_for(node, 0.5)
        before = _cpu_seconds(server.pid)
        time.sleep(2.0)
        idle_cpu = _cpu_seconds(server.pid) - before
        assert idle_cpu < 0.4, f"idle node used {idle_cpu:.2f} CPU-s in 2 s"
        assert server.poll() is None
    finally:
        node.destroy_node()
        rclpy.shutdown()


def test_background_spinner_takes_messages_and_stops_cleanly(ros_env):
    """Spin, take, close, destroy, shut down: twenty times in a row, none may hang or leave the
    spinning thread behind (rclpy's own Executor.shutdown from another thread could)."""
    import threading

    import rclpy
    from std_msgs.msg import String

    from g3t_ros.ros.runtime import BackgroundSpinner, reliable_qos

    for round_ in range(20):
        rclpy.init()
        node = rclpy.create_node("spinner_test")
        received = threading.Event()
        node.create_subscription(String, "/spinner_test", lambda msg, got=received: got.set(), reliable_qos(10))
        publisher = node.create_publisher(String, "/spinner_test", reliable_qos(10))
        spinner = BackgroundSpinner(node)
        try:
            deadline = time.monotonic() + 10
            while not received.is_set() and time.monotonic() < deadline:
                publisher.publish(String(data=str(round_)))
                received.wait(0.05)
            assert received.is_set(), f"round {round_}: nothing taken"
        finally:
            started = time.monotonic()
            spinner.close()
            node.destroy_node()
            rclpy.shutdown()
        assert time.monotonic() - started < 1.0
        assert not spinner._thread.is_alive()
