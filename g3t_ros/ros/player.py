"""A bag player: publishes a ROS 1 or ROS 2 bag's messages over DDS with their recorded stamps;
``g3t play`` (g3t_ros.cli.play), a stand-in for ``ros2 bag play``.

What is played is a ``BagSelection`` (topics, start offset, duration; bz2/lz4 chunks of ROS 1
bags decompressed ahead on all cores); ``loop`` plays it again from its start until stopped.
Raw messages are forwarded without deserialising: ROS 2 bags hold CDR already; ROS 1 messages
are converted byte-wise to CDR with the rosbags ROS 2 typestore (``ros1_to_cdr``, which drops
the ROS 1 header ``seq``).  Topics whose type has no installed Python message package (e.g.
ROS 1 ``tf/tfMessage``) are skipped and reported (and are an error when asked for by name).
``/clock`` (rosgraph_msgs/Clock, 40 Hz of bag time) carries the bag time, so nodes with
``use_sim_time`` follow the bag; ``g3t play`` publishes it only with ``--clock``, as ros2 bag play.

Names: a bag's topics are published relative to the player node's namespace (``/imu`` as ``imu``),
so ``--ros-args -r __ns:=/robot1`` plays the bag into ``/robot1/imu`` and so on, beside the
nodes started in that namespace; at the root namespace they keep their recorded names.
``/clock`` stays absolute.  Topics are selected and named by their recorded names.

Pacing: ``rate`` > 0 plays at that multiple of real time; ``rate`` == 0 plays as fast as the
inference node keeps up without dropping: before each colour image the player waits until the
node (its ``g3t/status``) has received every message of the paced topics (``received_keys``:
topic -> status counter; default the colour topic) sent before the image ``max_lag`` images
back, and holds at most ``max_queue`` keyframes in its queue.  Publishers (``qos``): ``lossless``
(default) RELIABLE + KEEP_ALL, which serves reliable and best-effort subscribers alike and never
overwrites an unacknowledged sample; ``reliable`` (keep last 10) and ``sensor_data`` (best effort,
keep last 5) publish as camera drivers do.
"""
from __future__ import annotations

import contextlib
import importlib
import json
import pathlib
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from g3t_ros.io.bag_layout import ROS1, ROS2, TUM_TOPICS, typestore
from g3t_ros.io.bag_selection import BagSelection
from g3t_ros.ros.topics import INFERENCE_STATUS

# publish /clock at most every 25 ms of bag time (40 Hz, as ros2 bag play): every clock message
# costs each use_sim_time node an executor cycle
CLOCK_PERIOD_NS = 25_000_000
PUBLISHER_QOS = {"lossless": 1, "reliable": 10, "sensor_data": 5}  # name -> history depth (keep-last ones)
STALE_STATUS_S = 0.3


@dataclass
class PlayStats:
    messages: int = 0
    images: int = 0
    bag_seconds: float = 0.0
    wall_seconds: float = 0.0
    publish_retries: int = 0  # publishes repeated because a subscriber was behind
    passes: int = 0  # complete passes over the selection (more than 1 with loop)
    per_topic: dict[str, int] = field(default_factory=dict)  # messages published per topic
    skipped_topics: dict[str, str] = field(default_factory=dict)  # topic -> reason

    @property
    def realtime_factor(self) -> float:
        return self.bag_seconds / self.wall_seconds if self.wall_seconds > 0 else float("nan")


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class; None when its package is not installed."""
    package, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        return None


class BagPlayer:
    """Plays ``bag`` on ``node`` (which the caller spins in another thread).

    bag: a bag path (played whole) or a ``BagSelection``; the player closes it after ``play``.
    loop: play the selection again and again until ``play``'s ``stop`` is set or rclpy shuts down
    (Ctrl-C)."""

    def __init__(self, node, bag: str | pathlib.Path | BagSelection, *, rate: float = 1.0,
                 image_topic: str = TUM_TOPICS.rgb, status_topic: str = INFERENCE_STATUS, publish_clock: bool = True,
                 max_lag: int = 15, max_queue: int = 8, received_keys: dict[str, str] | None = None,
                 loop: bool = False, qos: str = "lossless"):
        if float(rate) < 0:
            raise ValueError(f"rate must be >= 0 (0 = as fast as the pipeline keeps up), got {rate}")
        self.selection = bag if isinstance(bag, BagSelection) else BagSelection(bag)
        try:
            self._setup(node, float(rate), image_topic, status_topic, publish_clock, max_lag, max_queue,
                        received_keys, loop, qos)
        except BaseException:
            self.selection.close()
            raise

    def _setup(self, node, rate, image_topic, status_topic, publish_clock, max_lag, max_queue, received_keys, loop,
               qos):
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String

        from g3t_ros.ros.runtime import input_qos, publisher_events, reliable_qos, subscription_events

        self.node, self.path, self.rate, self.loop = node, self.selection.path, rate, loop
        self.image_topic, self.max_lag, self.max_queue = image_topic, max_lag, max_queue
        self._fmt = self.selection.fmt
        self._ros2_store = typestore(ROS2)
        if qos not in PUBLISHER_QOS:
            raise ValueError(f"qos must be one of {', '.join(PUBLISHER_QOS)}, got {qos!r}")
        # lossless = RELIABLE + KEEP_ALL: a keep-last writer would overwrite samples a slow subscriber
        # has not acknowledged yet; this one waits instead (see _publish).  reliable / sensor_data:
        # keep-last writers as camera drivers use them.
        topic_qos = input_qos(qos, PUBLISHER_QOS[qos])
        self.stats = PlayStats()
        self.current_ns = self.selection.start_ns  # bag time of the latest published message
        self._publishers = {}
        events = publisher_events()  # none: the subscribers report a QoS mismatch
        for conn in self.selection.connections:
            if conn.topic in self._publishers or conn.topic in self.stats.skipped_topics:
                continue
            cls = message_class(conn.msgtype)
            if cls is None or conn.msgtype not in self._ros2_store.fielddefs:
                self.stats.skipped_topics[conn.topic] = f"type {conn.msgtype} has no ROS 2 Python message installed"
                continue
            self._publishers[conn.topic] = node.create_publisher(cls, conn.topic.lstrip("/"), topic_qos,
                                                                 event_callbacks=events)
        asked = [t for t in self.selection.requested_topics or () if t in self.stats.skipped_topics]
        if asked:
            raise ValueError(f"cannot play {asked[0]}: {self.stats.skipped_topics[asked[0]]}")
        self._clock_pub = (node.create_publisher(Clock, "/clock", reliable_qos(10), event_callbacks=events)
                           if publish_clock else None)
        self._status: dict = {}
        self._status_time = 0.0
        # paced topics -> the g3t/status counter of messages the inference node received on them
        self.received_keys = {t: k for t, k in (received_keys or {image_topic: "images_received"}).items()
                              if t in self._publishers}
        self._sent_at_image: deque[dict] = deque(maxlen=max(1, max_lag))
        self._status_changed = threading.Condition()
        if self.rate == 0:
            node.create_subscription(String, status_topic, self._on_status, reliable_qos(10),
                                     event_callbacks=subscription_events())

    @property
    def duration_s(self) -> float:
        """Seconds of bag one pass plays."""
        return self.selection.seconds

    def message_count(self, topic: str) -> int:
        """Messages the whole bag holds on ``topic`` (0 when it is not played)."""
        if topic not in self._publishers:
            return 0
        return sum(c.msgcount for c in self.selection.connections if c.topic == topic)

    @property
    def topics(self) -> list[str]:
        return sorted(self._publishers)

    def _on_status(self, msg) -> None:
        with self._status_changed:
            self._status = json.loads(msg.data)
            self._status_time = time.monotonic()
            self._status_changed.notify_all()

    def wait_for_subscribers(self, topics: list[str], timeout_s: float = 30.0) -> None:
        """Block until each of ``topics`` has a subscriber (and, when pacing, status arrives)."""
        deadline = time.monotonic() + timeout_s
        missing = [t for t in topics if t in self._publishers]
        while missing or (self.rate == 0 and not self._status):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscriber for {', '.join(missing) or 'the pacing status'} after {timeout_s} s")
            time.sleep(0.05)
            missing = [t for t in missing if self._publishers[t].get_subscription_count() == 0]
        time.sleep(0.5)  # let the subscribers' readers match our writers too (volatile samples)

    def _wait_for_pipeline(self, timeout_s: float = 120.0) -> None:
        """Before the next colour image: the node must have received every input message that was
        sent before the image ``max_lag`` images ago, and hold at most ``max_queue`` keyframes."""
        due = self._sent_at_image[0] if len(self._sent_at_image) >= self.max_lag else {}
        deadline = time.monotonic() + timeout_s
        with self._status_changed:
            while True:
                s = self._status
                # (Not the images still pairing: they wait for the depth / IMU this player sends next.)
                caught_up = all(s.get(self.received_keys[t], 0) >= n for t, n in due.items())
                # A status sample held up in DDS repair (reliable, in order) must not stall the
                # replay: after STALE_STATUS_S without news, only the keyframe queue is checked.
                stale = time.monotonic() - self._status_time > STALE_STATUS_S
                if (caught_up or stale) and s.get("queue_length", 0) <= self.max_queue:
                    return
                if time.monotonic() > deadline:
                    raise TimeoutError(f"inference node stalled: sent {self.stats.per_topic}, status {s}")
                self._status_changed.wait(timeout=0.05)

    def _publish(self, publisher, data: bytes, timeout_s: float = 30.0) -> None:
        """Publish, waiting while a reliable writer's history is full of unacknowledged samples
        (Fast DDS then refuses the sample after its max_blocking_time): backpressure, not loss."""
        from rclpy._rclpy_pybind11 import RCLError

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                publisher.publish(data)
                return
            except RCLError:
                if not self.node.context.ok():  # rclpy shut down (SIGINT / SIGTERM): the pass stops
                    return
                self.stats.publish_retries += 1
                if time.monotonic() > deadline:
                    stuck = f"{publisher.topic_name}: subscribers took no message for {timeout_s:.0f} s"
                    raise TimeoutError(stuck) from None
                time.sleep(0.01)

    def play(self, progress=None, stop: threading.Event | None = None) -> PlayStats:
        """Publish the selection in bag order (again with ``loop``, each pass paced from its own
        start); ``progress(stats, bag_ns)`` is called about once a second."""
        started, played_ns = time.monotonic(), 0  # played_ns: bag time of the completed passes
        self._last_progress = started
        try:
            while True:
                span_ns = self._play_pass(progress, stop, started, played_ns)
                if span_ns is None:  # stopped, or nothing to play
                    break
                self.stats.passes += 1
                played_ns += span_ns
                if not self.loop:
                    break
        finally:
            self.selection.close()
        self.stats.wall_seconds = time.monotonic() - started
        return self.stats

    def wait_for_acks(self, timeout_s: float = 10.0) -> bool:
        """After playing: wait (up to ``timeout_s`` per topic) until every subscriber has
        acknowledged every message, so that none is lost when this process exits at once."""
        from rclpy.duration import Duration

        return all([p.wait_for_all_acked(Duration(seconds=timeout_s)) for p in self._publishers.values()])

    def _play_pass(self, progress, stop, started: float, played_ns: int) -> int | None:
        """One pass; returns the bag time it spanned (ns), None when stopped or empty."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock

        pass_wall, first_ns, last_clock = time.monotonic(), None, None
        with contextlib.closing(self.selection.messages(topics=self._publishers)) as messages:
            for conn, bag_ns, raw in messages:
                if (stop is not None and stop.is_set()) or not self.node.context.ok():
                    return None
                first_ns = bag_ns if first_ns is None else first_ns
                if self.rate > 0:
                    delay = pass_wall + (bag_ns - first_ns) * 1e-9 / self.rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                elif conn.topic == self.image_topic:
                    self._wait_for_pipeline()
                    self._sent_at_image.append({t: self.stats.per_topic.get(t, 0) for t in self.received_keys})
                if self._clock_pub is not None and (last_clock is None or bag_ns - last_clock >= CLOCK_PERIOD_NS):
                    sec, nanosec = divmod(bag_ns, 1_000_000_000)
                    self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
                    last_clock = bag_ns
                data = self._ros2_store.ros1_to_cdr(raw, conn.msgtype) if self._fmt == ROS1 else raw
                self._publish(self._publishers[conn.topic], bytes(data))
                self.current_ns = bag_ns
                self.stats.messages += 1
                self.stats.per_topic[conn.topic] = self.stats.per_topic.get(conn.topic, 0) + 1
                self.stats.images += conn.topic == self.image_topic
                self.stats.bag_seconds = (played_ns + bag_ns - first_ns) * 1e-9
                self.stats.wall_seconds = time.monotonic() - started
                if progress is not None and time.monotonic() - self._last_progress >= 1.0:
                    self._last_progress = time.monotonic()
                    progress(self.stats, bag_ns)
        return None if first_ns is None else self.current_ns - first_ns

