"""ROS 2 mapper_node: pointmap chunks in, a gravity-aligned (z-up) map, path and pose out.

Topic names are relative (``g3t_ros.ros.topics``): ``/g3t/...`` at the root namespace, moved by
``-r __ns:=/robot1``.  Subscribes to ``g3t/chunk/points``, ``g3t/chunk/poses`` and ``g3t/chunk/info`` (reliable) and
pairs the three parts of a chunk by chunk id and first stamp (their shared header;
g3t_ros.ros.chunk_parts).  Complete chunks go into a bounded queue (when full the oldest is
dropped, ``chunks_dropped``); a worker thread (g3t_ros.ros.worker) runs
``g3t_ros.mapping.mapper.Mapper`` (alignment to every chunk sharing frames, pose graph, map
assembly) and publishes (g3t_ros.ros.outputs)

* ``g3t/map``  PointCloud2 x, y, z, rgb in ``frame_prefix`` + ``map_frame_id`` (z-up), RELIABLE + TRANSIENT_LOCAL;
* ``g3t/grid`` nav_msgs/OccupancyGrid at floor height (``g3t_ros.mapping.grid``), latched, with
  every map (its ``grid_*`` parameters are live: a set builds it afresh and publishes it again);
* ``g3t/path`` nav_msgs/Path of every keyframe's optimised camera pose, latched;
* ``g3t/pose`` PoseStamped, the newest keyframe's camera pose;
* ``g3t/mapper/status`` std_msgs/String JSON counters, and ``/diagnostics`` (g3t_ros.ros.status).

It also keeps the keyframes' places (``g3t/places``) with the map and saves them in its state
(``state/places.npz``), so that a later session can relocalise against it (``prior_map``).  With
the parameter ``robots`` (or ``prior_map``) set, ``main`` starts the multi-robot mapper instead
(g3t_ros.ros.fleet_node).

Services (std_srvs/Trigger): ``~/reset`` (empty map), ``~/save_map`` (waits until queued chunks
are mapped, runs a final batch optimisation, then writes map.ply, trajectory.txt (TUM format,
T_map_cam), chunks.json and the mapper state (``state/``, ``Mapper.load``) to ``save_dir``).
Stamps are source image stamps, so a replay with ``use_sim_time`` is consistent.

Restarts: with ``state_dir`` set, every complete chunk is journaled there on arrival (before it
is queued) and the mapper is snapshotted every ``snapshot_every`` chunks
(g3t_ros.ros.map_state).  A node started on the same directory restores the newest snapshot,
maps the journaled chunks after it again in arrival order, and ignores (counts
``chunks_redelivered``) the chunks it already holds when the inference node's chunk history
sends them again; the chunks published while it was down come from that history.
"""
from __future__ import annotations

import pathlib
import sys
import threading

from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.counting import CountingWarner
from g3t_ros.mapping.mapper import Mapper, MapperConfig
from g3t_ros.ros.chunk_parts import ChunkParts
from g3t_ros.ros.convert import CHUNK_PART_TYPES, chunk_from_messages
from g3t_ros.ros.counters import Counts, MapperCounter, NodeCounter
from g3t_ros.ros.map_state import MapState
from g3t_ros.ros.outputs import MapOutput
from g3t_ros.ros.params import MAPPER_PARAMS, apply_live, config_of, config_problems, declare
from g3t_ros.ros.place_inbox import PlaceInbox
from g3t_ros.ros.places_msg import place_from_msg
from g3t_ros.ros.runtime import ServiceOffload, reliable_qos, spin_node, steady_clock, subscription_events
from g3t_ros.ros.status import StatusReporter
from g3t_ros.ros.tf import MapTf
from g3t_ros.ros.topics import CHUNK_TOPICS, MAPPER_STATUS, PLACES
from g3t_ros.ros.worker import DRAIN_TIMEOUT_S, Worker


def mapper_config(p: dict) -> MapperConfig:
    """MapperConfig from the node parameters."""
    return config_of(MapperConfig, p)


class MapperNode(Node):
    def __init__(self, **kwargs):
        super().__init__("mapper_node", **kwargs)
        p = self.p = declare(self, MAPPER_PARAMS)
        self._lock = threading.Lock()  # counters and parts
        self.counters = Counts(MapperCounter, NodeCounter)
        self._skip = CountingWarner(self.get_logger(), self.counters)
        self._map = MapState(mapper_config(p), p["state_dir"], p["resume"], p["snapshot_every"],
                             self._on_state_write_error)
        self._parts = ChunkParts(self._skip, p["pairing_timeout_s"])
        self._places = PlaceInbox()
        self._output = MapOutput(self, p["frame_prefix"] + p["map_frame_id"])
        self._tf = MapTf(self, p["frame_prefix"] + p["map_frame_id"], p["odom_frame"])
        self._camera_frame = ""  # the images' frame id, as the newest chunk's info names it
        self._status = StatusReporter(self, MAPPER_STATUS, "g3t_ros: mapper_node", self.status,
                                      lambda s: f"{s[MapperCounter.CHUNKS_MAPPED]} chunks mapped",
                                      warn_when=(MapperCounter.CHUNKS_DROPPED, MapperCounter.CHUNKS_INVALID,
                                                 NodeCounter.WORKER_ERRORS))
        self._worker = Worker("g3t_mapper_worker", self._process, p["queue_size"], self._on_worker_error,
                              on_done=self._status.publish)

        # Also receive the chunks published before this node (re)started: as many as can be queued.
        qos = reliable_qos(p["queue_size"], latched=True)
        for part, topic in CHUNK_TOPICS.items():
            events = subscription_events(lambda policy, topic=topic: self._on_incompatible(topic, policy))
            self.create_subscription(CHUNK_PART_TYPES[part], topic, lambda msg, part=part: self._on_part(part, msg),
                                     qos, event_callbacks=events)
        self.create_subscription(PointCloud2, PLACES, self._on_places, reliable_qos(1000, latched=True),
                                 event_callbacks=subscription_events(lambda policy: self._on_incompatible(PLACES,
                                                                                                         policy)))
        self._offload = ServiceOffload(self)  # reset and save_map wait for the worker
        self._offload.create_service(Trigger, "~/reset", self._on_reset)
        self._offload.create_service(Trigger, "~/save_map", self._on_save)
        self.create_timer(1.0, self._on_timer, clock=steady_clock())
        apply_live(self, MAPPER_PARAMS, self._on_live_parameter, config_problems(MapperConfig))
        self.get_logger().info(f"mode {p['mode']}, voxel {p['voxel_size']}, map frame {p['map_frame_id']}, "
                               f"saving to {pathlib.Path(p['save_dir']).resolve()}")
        self._log_recovery()

    @property
    def mapper(self) -> Mapper:
        return self._map.mapper

    def _log_recovery(self) -> None:
        durable = self._map.durable
        if durable is None:
            return
        st, where = durable.stats, pathlib.Path(self.p["state_dir"]).resolve()
        if not st["recovered_chunks"]:
            self.get_logger().info(f"keeping the state in {where}")
            return
        self.get_logger().info(f"resumed from {where}: {len(self.mapper.store)} chunks mapped (snapshot "
                               f"{st['snapshot_seq']}, {st['journal_replayed']} journaled chunks mapped "
                               "again)")
        self._publish_map()
        self._publish_path()

    # ------------------------------------------------------------------ executor thread
    def _on_part(self, part: str, msg) -> None:
        with self._lock:
            complete = self._parts.add(part, msg)
            if complete is None:
                return
            (chunk_id, _), parts = complete
            if self._map.redelivered(chunk_id):
                # sent again by the inference node's chunk history after a restart
                self.counters.add(MapperCounter.CHUNKS_REDELIVERED)
                return
            self.counters.add(MapperCounter.CHUNKS_RECEIVED)
        try:
            pred = chunk_from_messages(parts["points"], parts["poses"], parts["info"])
        except ValueError as exc:  # MessageError, or any malformation its checks miss
            with self._lock:
                self._skip(MapperCounter.CHUNKS_INVALID, f"chunk {chunk_id} discarded: {exc}")
            return
        seq = self._map.journal(pred)
        with self._lock:
            dropped = self._worker.put((pred, seq))
            if dropped is not None:
                self._map.discard(*dropped)
                self._skip(MapperCounter.CHUNKS_DROPPED,
                           f"chunk queue full ({self._worker.capacity}): dropped chunk {dropped[0].chunk_id}")
        self._status.publish()  # chunks_received: a replay saves the map once every chunk is here

    def _on_places(self, msg) -> None:
        try:
            place = place_from_msg(msg)
        except ValueError as exc:  # MessageError
            with self._lock:
                self._skip(MapperCounter.PLACES_INVALID, f"places message discarded: {exc}")
            return
        with self._lock:
            self.counters.add(MapperCounter.PLACES_RECEIVED)
            if self._places.add("", place) is not None:
                self._skip(MapperCounter.PLACES_DROPPED, "place inbox full: dropped the oldest place")

    def _keep_places(self) -> None:
        """Worker or service thread: the received places go to the map (kept and saved with it)."""
        with self._lock:
            places = self._places.take().get("", [])
        self._map.add_places(places)

    def _on_timer(self) -> None:
        with self._lock:
            self._parts.expire()
        self._status.publish(diagnostics=True)

    def _on_incompatible(self, topic: str, policy: str) -> None:
        with self._lock:
            self._skip(NodeCounter.QOS_INCOMPATIBLE, f"a publisher on {topic} offers QoS incompatible with "
                       f"this node's (reliable, transient local; {policy}): it sends this node nothing")

    def _on_live_parameter(self, name: str) -> None:
        """A grid parameter set while running: the grid is built afresh and published again, in
        turn on the worker thread (a first build of a large map takes a while)."""
        if name.startswith("grid_"):
            self._map.set_grid_config(mapper_config(self.p).grid)
            self._worker.run_in_turn(self._publish_grid, 0.0)  # queued, not awaited

    def _on_state_write_error(self, text: str) -> None:
        with self._lock:
            self._skip(NodeCounter.STATE_WRITE_ERRORS, text)

    # ------------------------------------------------------------------ worker thread
    def _process(self, item: tuple[ChunkPrediction, int]) -> None:
        pred, seq = item
        self._keep_places()
        report = self._map.add(pred, seq)
        with self._lock:
            self.counters.add(MapperCounter.CHUNKS_MAPPED if report.accepted
                              else MapperCounter.CHUNKS_REJECTED)
            mapped = self.counters[MapperCounter.CHUNKS_MAPPED]
        if not report.accepted:
            self.get_logger().warning(f"chunk {pred.chunk_id} not mapped: {report}")
            return
        self._camera_frame = str(pred.info.get("camera_frame_id", self._camera_frame))
        self._publish_path()
        if mapped % self.p["map_every"] == 0 or pred.kind == "loop":
            self._publish_map()

    def _on_worker_error(self, item: tuple[ChunkPrediction, int], exc: Exception) -> None:
        self.get_logger().error(f"mapper failed on chunk {item[0].chunk_id}: {type(exc).__name__}: {exc}")
        with self._lock:
            self.counters.add(NodeCounter.WORKER_ERRORS)

    def _publish_path(self) -> None:
        trajectory = self._map.trajectory()
        self._output.publish_path(trajectory, self._map.newest_stamp)
        if len(trajectory):
            self._tf.publish(trajectory.T_world_cam[-1], int(trajectory.stamps_ns[-1]), self._camera_frame)

    def _publish_map(self) -> None:
        """The map and its occupancy grid (both follow every optimisation)."""
        self._output.publish_map(*self._map.map_cloud(), self._map.newest_stamp)
        with self._lock:
            self.counters.add(MapperCounter.MAPS_PUBLISHED)
        self._publish_grid()

    def _publish_grid(self) -> None:
        self._output.publish_grid(self._map.grid(), self._map.newest_stamp)

    # ------------------------------------------------------------------ ServiceOffload thread
    def _drain(self, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
        """Wait until every received chunk is mapped."""
        return self._worker.drain(timeout_s)

    def _on_save(self, request, response):
        drained = self._drain()
        self._keep_places()
        out = pathlib.Path(self.p["save_dir"])
        try:
            poses = self._map.save(out)
        except (OSError, RuntimeError, ValueError) as exc:
            response.success, response.message = False, f"cannot save to {out}: {exc}"
            self.get_logger().error(response.message)
            return response
        self._publish_map()
        self._publish_path()
        response.success = True
        late = "" if drained else " (timed out waiting for queued chunks)"
        response.message = (f"saved {self._map.stats['map_points']} map points and {poses} poses to "
                            f"{out.resolve()}{late}")
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request, response):
        queued = self._worker.clear()
        with self._lock:
            self.counters.add(MapperCounter.CHUNKS_RESET, queued)
            self.counters.add(MapperCounter.PARTS_DISCARDED, self._parts.clear())
            self._places.clear()
        self._drain()
        self._map.reset()
        self._publish_map()
        self._publish_path()
        response.success, response.message = True, "map reset"
        self.get_logger().info("map reset")
        return response

    # ------------------------------------------------------------------ status and shutdown
    def status(self) -> dict:
        with self._lock:
            out = dict(self.counters)
            out.update(self._worker.stats())
            out["parts_waiting"] = len(self._parts)
        out.update(self._map.chunk_seconds)
        out.update({f"mapper_{k}": v for k, v in self._map.stats.items()
                    if isinstance(v, (int, float, str, bool))})
        if self._map.durable is not None:
            out.update({f"state_{k}": v for k, v in self._map.durable.stats.items()})
        return out

    def close(self) -> None:
        self._worker.close()
        self._offload.close()


def mapper_node_for_parameters() -> Node:
    """A MapperNode, or the multi-robot FleetMapperNode when ``robots`` or ``prior_map`` is set
    (read by a short-lived probe node of the same name, so the same overrides apply)."""
    from g3t_ros.ros.fleet_node import FleetMapperNode, wants_fleet

    return FleetMapperNode() if wants_fleet() else MapperNode()


def main(argv=None) -> int:
    return spin_node(mapper_node_for_parameters, argv)


if __name__ == "__main__":
    sys.exit(main())
