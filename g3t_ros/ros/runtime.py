"""What every g3t_ros executable shares: rclpy start-up with default remappings, QoS profiles,
spinning until SIGINT / shutdown, and a clean exit code."""
from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_policy_name_from_kind,
    qos_profile_sensor_data,
)
from rclpy.task import Future

from g3t_ros.allocator import tune_process
from g3t_ros.backends.base import BackendError
from g3t_ros.ros.dds_profile import use_default_profile
from g3t_ros.ros.params import ParameterError


def with_default_remaps(argv: list[str] | None, remaps: dict[str, str]) -> list[str]:
    """``argv`` plus ``--ros-args -r name:=target`` for each default.

    rcl applies the first matching rule and the user's come first, so any remapping given on the
    command line or by a launch file wins over these defaults."""
    argv = list(sys.argv if argv is None else argv)
    if not remaps:
        return argv
    extra = ["--ros-args"]
    for name, target in remaps.items():
        extra += ["-r", f"{name}:={target}"]
    return argv + extra


def sensor_qos(depth: int = 5):
    return QoSProfile(reliability=qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability, history=qos_profile_sensor_data.history,
                      depth=depth)


def reliable_qos(depth: int = 10, latched: bool = False):
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=depth,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def input_qos(kind: str, depth: int):
    """Input subscriptions: 'sensor_data' (best effort, keep last ``depth``), 'reliable' (keep last
    ``depth``: when the node falls behind, the oldest unread sample is overwritten) or 'lossless'
    (reliable + keep all: a reliable publisher waits for the node, as a bag replay wants)."""
    if kind == "sensor_data":
        return sensor_qos(depth)
    if kind == "lossless":
        return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
    return reliable_qos(depth)


def publisher_events():
    """``event_callbacks`` for the publishers: no QoS event handlers.

    rclpy gives every publisher and subscription two handlers by default (warnings on an
    incompatible QoS or type), and the executor walks every handler in Python on every wake-up:
    with the inference node's 11 topics that was 0.47 against 0.26 ms CPU per message taken
    (``bench``-style loop of 2,000 messages).  A subscriber's own side reports an incompatible
    publisher, so the publishers go without; the input subscriptions keep one handler
    (``subscription_events``)."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def subscription_events(on_incompatible_qos: Callable[[str], None] | None = None):
    """``event_callbacks`` for a subscription: only ``on_incompatible_qos(policy_name)``, called
    (on the executor thread) when a publisher on the topic offers QoS this subscription cannot
    match, so it will deliver nothing here; None: no handlers (see ``publisher_events``)."""
    if on_incompatible_qos is None:
        return SubscriptionEventCallbacks(use_default_callbacks=False)
    return SubscriptionEventCallbacks(
        incompatible_qos=lambda event: on_incompatible_qos(qos_policy_name_from_kind(event.last_policy_kind)),
        use_default_callbacks=False)


def spin_node(make_node: Callable, argv: list[str] | None, remaps: dict[str, str] | None = None) -> int:
    """rclpy.init, build the node, spin it until SIGINT or shutdown.

    The executor is single-threaded: rclpy's MultiThreadedExecutor (9.x) re-queues callbacks that
    have not started yet and then spins without waiting, which cost a node about one core at
    300 messages/s and as much when idle.  Heavy work runs on the nodes' worker threads, blocking
    service work through ``ServiceOffload``, so that the executor only takes messages.

    The process uses g3t_ros's Fast DDS profile unless the user has their own
    (``g3t_ros.ros.dds_profile``).

    ``make_node()`` may raise ``g3t_ros.ros.params.ParameterError``, ValueError or BackendError
    (e.g. a bad checkpoint) for a bad configuration: it is printed as one line and the exit code
    is 2."""
    tune_process()
    use_default_profile()
    rclpy.init(args=with_default_remaps(argv, remaps or {}))
    node = None
    try:
        try:
            node = make_node()
        except (ParameterError, ValueError, ImportError, BackendError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RCLError:
            if rclpy.ok():
                raise
            # SIGINT shut the context down while a callback was publishing: a clean stop
        return 0
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


class BackgroundSpinner:
    """Spins ``node`` on a single-threaded executor in a daemon thread, for processes whose main
    thread does other work (the player, the replay).  ``close()`` stops the loop and joins the
    thread *before* shutting the executor down: rclpy 9.1's ``Executor.shutdown`` destroys the
    executor's guard condition at once, and a thread still waiting on it was seen to spin
    forever holding the GIL."""

    def __init__(self, node):
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f"{node.get_name()}_spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.2)
        except ExternalShutdownException:  # rclpy shut down (SIGINT) under us
            pass

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self.executor.wake()
        self._thread.join(timeout=timeout_s)
        self.executor.shutdown(timeout_sec=0)


class ServiceOffload:
    """Services whose callbacks block (wait for a worker, write files) without blocking the executor.

    ``offload.create_service(Trigger, "~/save_map", fn)``: each request runs ``fn(request,
    response)`` on one helper thread (the requests of all the node's offloaded services in
    arrival order, never two at once) while the executor goes on taking messages; an async
    callback awaits it and a guard condition wakes the executor to send the response.  Services
    and guard share a reentrant callback group: a pending request holds no group that the node's
    other callbacks (default group) need.  An exception in ``fn`` is logged and answered with
    ``success=False``."""

    def __init__(self, node):
        self._node = node
        self._group = ReentrantCallbackGroup()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{node.get_name()}_services")
        self._wake = node.create_guard_condition(lambda: None, callback_group=self._group)

    def create_service(self, srv_type, name: str, fn: Callable):
        async def serve(request, response):
            done = Future()
            self._pool.submit(self._run, fn, request, response, done)
            return await done

        return self._node.create_service(srv_type, name, serve, callback_group=self._group)

    def _run(self, fn: Callable, request, response, done) -> None:
        try:
            response = fn(request, response)
        except Exception as exc:  # noqa: BLE001 - answer the caller instead of killing the service
            self._node.get_logger().error(f"service failed: {type(exc).__name__}: {exc}")
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
        done.set_result(response)
        try:
            self._wake.trigger()
        except InvalidHandle:  # the node is being destroyed: nobody waits for the answer
            pass

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def steady_clock():
    """A wall (steady) clock for the nodes' housekeeping timers, which must keep running when a
    replay with ``use_sim_time`` stops publishing /clock."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def interrupt_and_wait(proc, timeout_s: float) -> int:
    """Stop a child process as Ctrl-C does (SIGINT), killing it if it is still there after
    ``timeout_s``; its exit code."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode
