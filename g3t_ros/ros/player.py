"""A bag player: publishes a ROS 1 or ROS 2 bag's messages over DDS with their recorded stamps.

Raw messages are forwarded without deserialising: ROS 2 bags hold CDR already; ROS 1 messages
are converted byte-wise to CDR with the rosbags ROS 2 typestore (``ros1_to_cdr``, which drops
the ROS 1 header ``seq``).  Topics whose type has no installed Python message package (e.g.
ROS 1 ``tf/tfMessage``) are skipped and reported.  ``/clock`` (rosgraph_msgs/Clock) carries the
bag time, so nodes with ``use_sim_time`` follow the bag.

Pacing: ``rate`` > 0 plays at that multiple of real time; ``rate`` == 0 plays as fast as the
inference node keeps up without dropping: before each colour image the player waits until the
node (its ``/g3t/status``) has received every message of the paced topics (``received_keys``:
topic -> status counter; default the colour topic) sent before the image ``max_lag`` images
back, and holds at most ``max_queue`` keyframes in its queue.  All publishers are RELIABLE + KEEP_ALL (they serve
reliable and best-effort subscribers alike, and never overwrite an unacknowledged sample).
"""
from __future__ import annotations

import argparse
import importlib
import json
import pathlib
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from g3t_ros.io.bag_layout import ROS1, ROS2, TUM_TOPICS, typestore
from g3t_ros.io.errors import BagReadError, SourceNotFoundError

# publish /clock at most every 25 ms of bag time (40 Hz, as ros2 bag play): every clock message
# costs each use_sim_time node an executor cycle
CLOCK_PERIOD_NS = 25_000_000
STALE_STATUS_S = 0.3


@dataclass
class PlayStats:
    messages: int = 0
    images: int = 0
    bag_seconds: float = 0.0
    wall_seconds: float = 0.0
    publish_retries: int = 0  # publishes repeated because a subscriber was behind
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
    """Plays ``bag`` on ``node`` (which the caller spins in another thread)."""

    def __init__(self, node, bag: str | pathlib.Path, *, rate: float = 1.0, image_topic: str = TUM_TOPICS.rgb,
                 status_topic: str = "/g3t/status", publish_clock: bool = True, max_lag: int = 15,
                 max_queue: int = 8, received_keys: dict[str, str] | None = None):
        from rosbags.highlevel import AnyReader
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String

        from g3t_ros.io.bags import _describe, _read_errors
        from g3t_ros.ros.runtime import input_qos, publisher_events, reliable_qos, subscription_events

        self.node, self.path, self.rate = node, pathlib.Path(bag), float(rate)
        if self.rate < 0:
            raise ValueError(f"rate must be >= 0 (0 = as fast as the pipeline keeps up), got {rate}")
        self.image_topic, self.max_lag, self.max_queue = image_topic, max_lag, max_queue
        if not self.path.exists():
            raise SourceNotFoundError(f"bag not found: {self.path}")
        self._errors, self._describe = _read_errors(), _describe
        self._fmt = ROS1 if self.path.suffix == ".bag" else ROS2
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore(self._fmt))
            self._reader.open()
        except self._errors as err:
            raise BagReadError(f"{self.path}: not a readable ROS 1 or ROS 2 bag ({_describe(err)})") from None
        self._ros2_store = typestore(ROS2)
        # RELIABLE + KEEP_ALL: a keep-last writer would overwrite samples a slow subscriber has not
        # acknowledged yet; this one waits instead (see _publish).
        lossless = input_qos("lossless", 1)
        self.stats = PlayStats()
        self.current_ns = int(self._reader.start_time)  # bag time of the latest published message
        self._publishers = {}
        events = publisher_events()  # none: the subscribers report a QoS mismatch
        for conn in self._reader.connections:
            if conn.topic in self._publishers or conn.topic in self.stats.skipped_topics:
                continue
            cls = message_class(conn.msgtype)
            if cls is None or conn.msgtype not in self._ros2_store.fielddefs:
                self.stats.skipped_topics[conn.topic] = f"type {conn.msgtype} has no ROS 2 Python message installed"
                continue
            self._publishers[conn.topic] = node.create_publisher(cls, conn.topic, lossless, event_callbacks=events)
        self._clock_pub = (node.create_publisher(Clock, "/clock", reliable_qos(10), event_callbacks=events)
                           if publish_clock else None)
        self._status: dict = {}
        self._status_time = 0.0
        # paced topics -> the /g3t/status counter of messages the inference node received on them
        self.received_keys = {t: k for t, k in (received_keys or {image_topic: "images_received"}).items()
                              if t in self._publishers}
        self._sent_at_image: deque[dict] = deque(maxlen=max(1, max_lag))
        self._status_changed = threading.Condition()
        if self.rate == 0:
            node.create_subscription(String, status_topic, self._on_status, reliable_qos(10),
                                     event_callbacks=subscription_events())

    @property
    def duration_s(self) -> float:
        return (self._reader.end_time - self._reader.start_time) * 1e-9

    def message_count(self, topic: str) -> int:
        """Messages the bag holds on ``topic`` (0 when it is not played)."""
        if topic not in self._publishers:
            return 0
        return sum(c.msgcount for c in self._reader.connections if c.topic == topic)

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
                self.stats.publish_retries += 1
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{publisher.topic_name}: subscribers took no message for {timeout_s:.0f} s")
                time.sleep(0.01)

    def play(self, progress=None, stop: threading.Event | None = None) -> PlayStats:
        """Publish every message in bag order; ``progress(stats, bag_ns)`` is called about once a second."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock

        conns = [c for c in self._reader.connections if c.topic in self._publishers]
        start_wall = time.monotonic()
        first_ns, last_clock, last_progress = None, None, start_wall
        try:
            for conn, bag_ns, raw in self._reader.messages(connections=conns):
                if stop is not None and stop.is_set():
                    break
                first_ns = bag_ns if first_ns is None else first_ns
                if self.rate > 0:
                    delay = start_wall + (bag_ns - first_ns) * 1e-9 / self.rate - time.monotonic()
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
                self.stats.bag_seconds = (bag_ns - first_ns) * 1e-9
                self.stats.wall_seconds = time.monotonic() - start_wall
                if progress is not None and time.monotonic() - last_progress >= 1.0:
                    last_progress = time.monotonic()
                    progress(self.stats, bag_ns)
        except self._errors as err:
            raise BagReadError(f"{self.path}: bag unreadable after {self.stats.messages} messages "
                               f"({self._describe(err)})") from None
        finally:
            self._reader.close()
        self.stats.wall_seconds = time.monotonic() - start_wall
        return self.stats


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=pathlib.Path, help="ROS 1 .bag file or ROS 2 bag folder / .mcap / .db3")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="multiple of real time (default 1); 0 = as fast as the inference node keeps up")
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")


def main(argv=None) -> int:
    """``python -m g3t_ros.ros.player BAG [--rate R]``: play a bag (a minimal ``ros2 bag play``)."""
    import rclpy

    from g3t_ros.allocator import keep_freed_memory
    from g3t_ros.ros.runtime import BackgroundSpinner

    parser = argparse.ArgumentParser(prog="g3t_ros player", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args, ros_args = parser.parse_known_args(argv)
    keep_freed_memory()
    rclpy.init(args=ros_args)
    node = rclpy.create_node("g3t_player")
    spinner = BackgroundSpinner(node)
    try:
        player = BagPlayer(node, args.bag, rate=args.rate, publish_clock=not args.no_clock)
        for topic, reason in player.stats.skipped_topics.items():
            print(f"skipping {topic}: {reason}", file=sys.stderr)
        stats = player.play(progress=lambda s, _: print(f"{s.messages} messages, {s.bag_seconds:.1f} s of bag",
                                                        file=sys.stderr))
        print(f"played {stats.messages} messages ({stats.bag_seconds:.1f} s) in {stats.wall_seconds:.1f} s")
        return 0
    except (BagReadError, SourceNotFoundError, ValueError, TimeoutError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        spinner.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
