"""ROS 2 mapper_node: pointmap chunks in, a gravity-aligned (z-up) map, path and pose out.

Subscribes to ``/g3t/chunk/points``, ``/g3t/chunk/poses`` and ``/g3t/chunk/info`` (reliable) and
pairs the three parts of a chunk by chunk id and first stamp (their shared header).  Complete
chunks go into a bounded queue; a worker thread runs ``g3t_ros.mapping.mapper.Mapper``
(alignment to every chunk sharing frames, pose graph, map assembly) and publishes

* ``/g3t/map``  PointCloud2 x, y, z, rgb in ``map_frame_id`` (z-up), RELIABLE + TRANSIENT_LOCAL;
* ``/g3t/path`` nav_msgs/Path of every keyframe's optimised camera pose, latched;
* ``/g3t/pose`` PoseStamped, the newest keyframe's camera pose;
* ``/g3t/mapper/status`` std_msgs/String JSON counters, and ``/diagnostics``.

Services (std_srvs/Trigger): ``~/reset`` (empty map), ``~/save_map`` (waits until queued chunks
are mapped, runs a final batch optimisation, then writes map.ply, trajectory.txt (TUM format,
T_map_cam), chunks.json and the mapper state (``state/``, ``Mapper.load``) to ``save_dir``).  Stamps are source image stamps, so a replay with ``use_sim_time`` is
consistent.

Restarts: with ``state_dir`` set, every complete chunk is journaled there on arrival (before it
is queued) and the mapper is snapshotted every ``snapshot_every`` chunks
(``g3t_ros.mapping.durable``; atomic writes).  A node started on the same directory restores the
newest snapshot, maps the journaled chunks after it again in arrival order, and ignores (counts
``chunks_redelivered``) the chunks it already holds when the inference node's chunk history
sends them again; the chunks published while it was down come from that history.
"""
from __future__ import annotations

import json
import pathlib
import sys
import threading
import time
from collections import deque

from rclpy.node import Node

from g3t_ros.counting import CountingWarner
from g3t_ros.ros.runtime import next_work_item, steady_clock

STATUS_TOPIC = "/g3t/mapper/status"


def mapper_config(p: dict):
    """MapperConfig from the node parameters."""
    from g3t_ros.mapping.mapper import MapperConfig
    from g3t_ros.ros.params import mapper_config_values

    return MapperConfig.from_dict(mapper_config_values(p))


class MapperNode(Node):
    def __init__(self, **kwargs):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from g3t_ros.mapping.mapper import Mapper
        from g3t_ros.ros.params import MAPPER_PARAMS, declare
        from g3t_ros.ros.runtime import ServiceOffload, publisher_events, reliable_qos, subscription_events

        super().__init__("mapper_node", **kwargs)
        p = self.p = declare(self, MAPPER_PARAMS)
        self._durable = None
        if p["state_dir"]:
            from g3t_ros.mapping.durable import DurableState

            self._durable = DurableState(p["state_dir"], p["snapshot_every"])
            if not p["resume"]:
                self._durable.clear()
            self.mapper = self._durable.recover(mapper_config(p))
        else:
            self.mapper = Mapper(mapper_config(p))
        self.counters = {"chunks_received": 0, "chunks_mapped": 0, "chunks_rejected": 0, "chunks_invalid": 0,
                         "chunks_dropped": 0, "parts_discarded": 0, "parts_timed_out": 0, "maps_published": 0,
                         "worker_errors": 0, "chunks_redelivered": 0, "state_write_errors": 0, "qos_incompatible": 0}
        self._lock = threading.Lock()  # counters, parts, queue
        self._mapper_lock = threading.Lock()  # the mapper (worker thread and services)
        self._wakeup = threading.Condition(self._lock)
        self._parts: dict[tuple[int, int], dict] = {}
        self._queue: deque = deque()
        self._busy = False
        self._running = True
        stamps = self.mapper.store.stamps()
        self._newest_stamp = int(stamps.max()) if stamps.size else 0
        self._mapper_stats: dict = dict(self.mapper.stats)
        self._chunk_seconds = {"chunk_seconds_last": 0.0, "chunk_seconds_max": 0.0}  # add_chunk wall time
        self._skip = CountingWarner(self.get_logger(), self.counters)

        # Also receive the chunks published before this node (re)started: as many as can be queued.
        qos = reliable_qos(p["queue_size"], latched=True)
        for part, msg_type in (("points", PointCloud2), ("poses", Path), ("info", String)):
            topic = f"/g3t/chunk/{part}"
            self.create_subscription(msg_type, topic, lambda m, part=part: self._on_part(part, m), qos,
                                     event_callbacks=subscription_events(
                                         lambda policy, topic=topic: self._incompatible(topic, policy)))
        events = publisher_events()
        self._pub_map = self.create_publisher(PointCloud2, "/g3t/map", reliable_qos(1, latched=True), event_callbacks=events)
        self._pub_path = self.create_publisher(Path, "/g3t/path", reliable_qos(1, latched=True), event_callbacks=events)
        self._pub_pose = self.create_publisher(PoseStamped, "/g3t/pose", reliable_qos(10), event_callbacks=events)
        self._pub_status = self.create_publisher(String, STATUS_TOPIC, reliable_qos(10), event_callbacks=events)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10), event_callbacks=events)
        self._offload = ServiceOffload(self)  # reset and save_map wait for the worker
        self._offload.create_service(Trigger, "~/reset", self._on_reset)
        self._offload.create_service(Trigger, "~/save_map", self._on_save)
        self.create_timer(1.0, self._on_timer, clock=steady_clock())
        self._worker = threading.Thread(target=self._work, name="g3t_mapper_worker", daemon=True)
        self._worker.start()
        self.get_logger().info(f"mode {p['mode']}, voxel {p['voxel_size']}, map frame {p['map_frame_id']}, "
                               f"saving to {pathlib.Path(p['save_dir']).resolve()}")
        if self._durable is not None:
            st, where = self._durable.stats, pathlib.Path(p["state_dir"]).resolve()
            if st["recovered_chunks"]:
                self.get_logger().info(f"resumed from {where}: {len(self.mapper.store)} chunks mapped (snapshot "
                                       f"{st['snapshot_seq']}, {st['journal_replayed']} journaled chunks mapped again)")
                self._publish_map()
                self._publish_path()
            else:
                self.get_logger().info(f"keeping the state in {where}")

    def _incompatible(self, topic: str, policy: str) -> None:
        with self._lock:
            self._skip("qos_incompatible", f"a publisher on {topic} offers QoS incompatible with this node's "
                                           f"(reliable, transient local; {policy}): it sends this node nothing")

    # ------------------------------------------------------------------ pairing the parts
    def _on_part(self, part: str, msg) -> None:
        from g3t_ros.ros.convert import MessageError, chunk_from_messages, chunk_id_of, stamp_to_ns

        try:
            if part == "info":
                info = json.loads(msg.data)
                key = (int(info["chunk_id"]), int(info["stamps"][0]))
            else:
                key = (chunk_id_of(msg.header.frame_id), stamp_to_ns(msg.header.stamp))
        except (MessageError, ValueError, KeyError, IndexError, TypeError) as exc:
            with self._lock:
                self._skip("parts_discarded", f"chunk {part} message discarded: {exc}")
            return
        with self._lock:
            entry = self._parts.setdefault(key, {"arrived": time.monotonic()})
            entry[part] = msg
            if not all(k in entry for k in ("points", "poses", "info")):
                return
            del self._parts[key]
            if self._durable is not None and self._durable.seen(key[0]):
                self.counters["chunks_redelivered"] += 1  # sent again by the publisher's history after a restart
                return
            self.counters["chunks_received"] += 1
        try:
            pred = chunk_from_messages(entry["points"], entry["poses"], entry["info"])
        except ValueError as exc:  # MessageError, or any malformation its checks miss
            with self._lock:
                self._skip("chunks_invalid", f"chunk {key[0]} discarded: {exc}")
            return
        seq = self._journal(pred)
        with self._lock:
            if len(self._queue) >= self.p["queue_size"]:
                old, old_seq = self._queue.popleft()
                if old_seq:
                    self._durable.discard(old_seq, old.chunk_id)
                self._skip("chunks_dropped", f"chunk queue full ({self.p['queue_size']}): dropped chunk {old.chunk_id}")
            self._queue.append((pred, seq))
            self._wakeup.notify()
        self._publish_status()  # chunks_received: a replay saves the map once every chunk is here

    def _journal(self, pred) -> int:
        """Journal a received chunk in state_dir; its journal number (0: no state_dir or the write failed)."""
        if self._durable is None:
            return 0
        try:
            return self._durable.record(pred)
        except OSError as exc:
            with self._lock:
                self._skip("state_write_errors", f"chunk {pred.chunk_id} not journaled: {exc}")
            return 0

    def _snapshot(self, seq: int) -> None:
        """Called with the mapper lock held after journal entry ``seq`` was mapped."""
        try:
            self._durable.handled(self.mapper, seq)
        except OSError as exc:
            with self._lock:
                self._skip("state_write_errors", f"mapper snapshot not written: {exc}")

    def _on_timer(self) -> None:
        now = time.monotonic()
        with self._lock:
            stale = [k for k, e in self._parts.items() if now - e["arrived"] > self.p["pairing_timeout_s"]]
            for key in stale:
                parts = sorted(set(self._parts.pop(key)) - {"arrived"})
                self._skip("parts_timed_out", f"chunk {key[0]}: only {', '.join(parts)} arrived within "
                                              f"{self.p['pairing_timeout_s']} s; discarded")
        self._publish_status(diagnostics=True)

    # ------------------------------------------------------------------ worker thread
    def _work(self) -> None:
        while True:
            with self._lock:
                item = next_work_item(self._wakeup, self._queue, lambda: self._running)
                if item is None:
                    return
                pred, seq = item
                self._busy = True
            try:
                started = time.perf_counter()
                with self._mapper_lock:
                    report = self.mapper.add_chunk(pred)
                    accepted = bool(getattr(report, "accepted", True))
                    if accepted:
                        self._newest_stamp = max(self._newest_stamp, int(pred.stamps.max()))
                    stats = dict(self.mapper.stats)
                    seconds = round(time.perf_counter() - started, 4)
                    if seq:
                        self._snapshot(seq)
                with self._lock:
                    self._mapper_stats = stats
                    self._chunk_seconds["chunk_seconds_last"] = seconds
                    self._chunk_seconds["chunk_seconds_max"] = max(seconds, self._chunk_seconds["chunk_seconds_max"])
                    self.counters["chunks_mapped" if accepted else "chunks_rejected"] += 1
                    mapped = self.counters["chunks_mapped"]
                if not accepted:
                    self.get_logger().warning(f"chunk {pred.chunk_id} not mapped: {report}")
                else:
                    self._publish_path()
                    if mapped % self.p["map_every"] == 0 or pred.kind == "loop":
                        self._publish_map()
            except Exception as exc:  # noqa: BLE001 - a mapping bug must not kill the node silently
                self.get_logger().error(f"mapper failed on chunk {pred.chunk_id}: {type(exc).__name__}: {exc}")
                with self._lock:
                    self.counters["worker_errors"] += 1
            finally:
                with self._lock:
                    self._busy = False
                    self._wakeup.notify_all()
            self._publish_status()

    def _publish_path(self) -> None:
        from g3t_ros.ros import convert

        with self._mapper_lock:
            traj = self.mapper.trajectory()
        frame = self.p["map_frame_id"]
        self._pub_path.publish(convert.path_msg(traj.stamps_ns, traj.T_world_cam, frame, self._newest_stamp))
        if len(traj.stamps_ns):
            self._pub_pose.publish(convert.pose_stamped(traj.T_world_cam[-1], int(traj.stamps_ns[-1]), frame))

    def _publish_map(self) -> None:
        from g3t_ros.ros import convert

        with self._mapper_lock:
            xyz, rgb = self.mapper.map_cloud()
        self._pub_map.publish(convert.map_cloud_msg(xyz, rgb, self._newest_stamp, self.p["map_frame_id"]))
        with self._lock:
            self.counters["maps_published"] += 1

    # ------------------------------------------------------------------ services
    def _drain(self, timeout_s: float = 120.0) -> bool:
        """Wait until every received chunk is mapped."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while (self._queue or self._busy) and self._running:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._wakeup.wait(timeout=remaining)
        return True

    def _on_save(self, request, response):
        drained = self._drain()
        out = pathlib.Path(self.p["save_dir"])
        try:
            with self._mapper_lock:
                self.mapper.optimize()
                self.mapper.export(out)
                self.mapper.save(out / "state")
                stats = dict(self.mapper.stats)
            with self._lock:
                self._mapper_stats = stats
        except (OSError, RuntimeError, ValueError) as exc:
            response.success, response.message = False, f"cannot save to {out}: {exc}"
            self.get_logger().error(response.message)
            return response
        self._publish_map()
        self._publish_path()
        response.success = True
        response.message = (f"saved {stats['map_points']} map points and {len(self.mapper.store.stamps())} poses to "
                            f"{out.resolve()}" + ("" if drained else " (timed out waiting for queued chunks)"))
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request, response):
        with self._lock:
            self._queue.clear()
            self._parts.clear()
        self._drain()
        with self._mapper_lock:
            self.mapper.reset()
            if self._durable is not None:
                self._durable.clear()
            self._newest_stamp = 0
            stats = dict(self.mapper.stats)
        with self._lock:
            self._mapper_stats = stats
        self._publish_map()
        self._publish_path()
        response.success, response.message = True, "map reset"
        self.get_logger().info("map reset")
        return response

    # ------------------------------------------------------------------ status and shutdown
    def status(self) -> dict:
        with self._lock:
            out = dict(self.counters)
            out["queue_length"] = len(self._queue)
            out["queue_size"] = self.p["queue_size"]
            out.update(self._chunk_seconds)
            out["parts_waiting"] = len(self._parts)
            out["busy"] = self._busy
            stats = self._mapper_stats
        out.update({f"mapper_{k}": v for k, v in stats.items() if isinstance(v, (int, float, str, bool))})
        if self._durable is not None:
            out.update({f"state_{k}": v for k, v in self._durable.stats.items()})
        return out

    def _publish_status(self, diagnostics: bool = False) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from std_msgs.msg import Header, String

        status = self.status()
        self._pub_status.publish(String(data=json.dumps(status)))
        if diagnostics:
            bad = status["chunks_dropped"] + status["chunks_invalid"] + status["worker_errors"]
            diag = DiagnosticStatus(level=DiagnosticStatus.WARN if bad else DiagnosticStatus.OK,
                                    name="g3t_ros: mapper_node", hardware_id="g3t_ros",
                                    message=f"{status['chunks_mapped']} chunks mapped",
                                    values=[KeyValue(key=k, value=str(v)) for k, v in status.items()])
            self._pub_diag.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[diag]))

    def close(self) -> None:
        with self._lock:
            self._running = False
            self._wakeup.notify_all()
        self._worker.join(timeout=5.0)
        self._offload.close()


def main(argv=None) -> int:
    from g3t_ros.ros.runtime import spin_node

    return spin_node(MapperNode, argv)


if __name__ == "__main__":
    sys.exit(main())
