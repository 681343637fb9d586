"""``mapper_node`` with ``robots`` or ``prior_map``: one map from several robots and sessions.

``mapper_node``'s ``main`` starts this node instead of the single-robot one when either parameter
is set (``wants_fleet``).  The robots are ``g3t_ros.mapping.fleet.Fleet``'s: one mapper each and
the merge layer (place matching, merge gate, robot graph) over them.

Inputs, relative to the node's namespace, for each robot namespace ``r`` of ``robots``:
``r/g3t/chunk/points``, ``r/g3t/chunk/poses``, ``r/g3t/chunk/info`` (paired per robot, as the
single mapper pairs them) and ``r/g3t/places``.  With ``prior_map`` and no ``robots``, the robot is
this namespace's own pipeline (``g3t/chunk/*``, ``g3t/places``), named ``session``.  A prior map
is the robot ``prior``, loaded once and kept (``~/reset`` keeps it); the first robot (the prior
when there is one) is the reference, whose map frame is the merged frame.

Outputs: ``g3t/map`` (the merged map, frame ``<frame_prefix>map``, latched; every merged robot's
points, one per voxel), per robot ``g3t/robots/<robot>/path`` and ``g3t/robots/<robot>/transform``
(g3t_ros.ros.fleet_outputs), ``g3t/mapper/status`` and ``/diagnostics`` (the counters, ``merge``:
place matches accepted and rejected by reason, ``robots``: per robot ``merged``,
``merged_at_keyframe``, ...).  ``g3t/path`` and ``g3t/pose`` are not published: each robot has its
path; nor ``g3t/grid`` (the occupancy grid is not merged yet; its parameters are read-only here).
How a subscriber learns of a merge, which moves a robot's poses at once: its transform topic
gets its first message, its path's frame id turns from ``<robot>/map`` to ``map`` and its status
entry says ``merged: true`` with the keyframe; a later re-solve sends a new transform.

Services: ``~/reset`` (every live robot's map and the matches), ``~/save_map`` (final batch
optimisation, then ``g3t_ros.mapping.fleet_export``: with ``robots``, ``map.ply``, ``merge.json``
and ``robots/<robot>/{trajectory.txt,state/}``; with ``prior_map`` alone, the session as
``g3t map --prior-map`` writes it).  ``state_dir`` (the crash-safe journal) is not supported here
yet: a clear error at start.
"""
from __future__ import annotations

import dataclasses
import pathlib
import threading

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from g3t_ros.counting import CountingWarner
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.fleet import Fleet
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.mapping.fleet_export import export_fleet, export_session
from g3t_ros.mapping.sessions import PRIOR, SESSION, load_prior
from g3t_ros.ros.chunk_parts import ChunkParts
from g3t_ros.ros.convert import CHUNK_PART_TYPES, chunk_from_messages
from g3t_ros.ros.counters import Counts, MapperCounter, NodeCounter
from g3t_ros.ros.fleet_outputs import RobotOutputs
from g3t_ros.ros.outputs import MapOutput
from g3t_ros.ros.params import MAPPER_PARAMS, ParameterError, apply_live, config_of, declare
from g3t_ros.ros.place_inbox import PlaceInbox
from g3t_ros.ros.places_msg import place_from_msg
from g3t_ros.ros.runtime import ServiceOffload, reliable_qos, steady_clock, subscription_events
from g3t_ros.ros.status import StatusReporter
from g3t_ros.ros.topics import CHUNK_TOPICS, MAPPER_STATUS, PLACES, in_namespace
from g3t_ros.ros.worker import DRAIN_TIMEOUT_S, Worker

FLEET_PARAMS = ("robots", "prior_map")
# no occupancy grid here (not merged yet): its live parameters are read-only in this node
FLEET_NODE_PARAMS = tuple(dataclasses.replace(s, live=False) if s.name.startswith("grid_") else s
                          for s in MAPPER_PARAMS)
PLACES_READY = "places ready"  # worker item: take the places waiting in the inbox


def wants_fleet() -> bool:
    """Whether this process's ``mapper_node`` has ``robots`` or ``prior_map`` set: read on a probe
    node of the same name (so the same parameter files and overrides apply), destroyed at once.
    Raises ParameterError for invalid values."""
    probe = rclpy.create_node("mapper_node", start_parameter_services=False, enable_rosout=False)
    try:
        values = declare(probe, tuple(s for s in MAPPER_PARAMS if s.name in FLEET_PARAMS))
    finally:
        probe.destroy_node()
    return bool(values["robots"] or values["prior_map"])


class FleetMapperNode(Node):
    def __init__(self, **kwargs):
        super().__init__("mapper_node", **kwargs)
        p = self.p = declare(self, FLEET_NODE_PARAMS)
        if p["state_dir"]:
            raise ParameterError("state_dir is not supported with robots or prior_map yet: leave state_dir empty")
        prior = load_prior(p["prior_map"]) if p["prior_map"] else None  # ValueError: one line, exit 2
        self._sources = {r: r for r in p["robots"]} or {SESSION: ""}  # live robot -> its namespace
        robots = ([PRIOR] if prior else []) + list(self._sources)
        self.fleet = Fleet(robots, config_of(MapperConfig, p), config_of(MergeConfig, p),
                           mappers={PRIOR: prior} if prior else None, keep=(PRIOR,) if prior else ())
        self._fleet_lock = threading.Lock()  # the fleet: worker thread and services
        self._lock = threading.Lock()  # counters, parts, inbox
        self.counters = Counts(MapperCounter, NodeCounter)
        self._skip = CountingWarner(self.get_logger(), self.counters)
        self._parts = {r: ChunkParts(self._skip, p["pairing_timeout_s"]) for r in self._sources}
        self._places, self._nudged = PlaceInbox(), False
        map_frame = p["frame_prefix"] + p["map_frame_id"]
        self._output = MapOutput(self, map_frame)
        self._robots = RobotOutputs(self, robots, map_frame, lambda r: f"{p['frame_prefix']}{r}/{p['map_frame_id']}")
        self._snapshot = self._fleet_status()
        self._status = StatusReporter(self, MAPPER_STATUS, "g3t_ros: mapper_node", self.status,
                                      lambda s: f"{s[MapperCounter.CHUNKS_MAPPED]} chunks mapped, "
                                                f"{s['merge']['merged_robots']} of {len(robots)} robots merged",
                                      warn_when=(MapperCounter.CHUNKS_DROPPED, MapperCounter.CHUNKS_INVALID,
                                                 NodeCounter.WORKER_ERRORS))
        self._worker = Worker("g3t_mapper_worker", self._process, p["queue_size"], self._on_worker_error,
                              on_done=self._status.publish)
        qos = reliable_qos(p["queue_size"], latched=True)
        for robot, namespace in self._sources.items():
            for part, topic in CHUNK_TOPICS.items():
                self._subscribe(CHUNK_PART_TYPES[part], in_namespace(namespace, topic), qos,
                                lambda msg, robot=robot, part=part: self._on_part(robot, part, msg))
            self._subscribe(PointCloud2, in_namespace(namespace, PLACES), reliable_qos(1000, latched=True),
                            lambda msg, robot=robot: self._on_places(robot, msg))
        self._offload = ServiceOffload(self)
        self._offload.create_service(Trigger, "~/reset", self._on_reset)
        self._offload.create_service(Trigger, "~/save_map", self._on_save)
        self.create_timer(1.0, self._on_timer, clock=steady_clock())
        apply_live(self, FLEET_NODE_PARAMS)
        self.get_logger().info(f"merging {', '.join(robots)} into {robots[0]}'s map ({map_frame}); saving to "
                               f"{pathlib.Path(p['save_dir']).resolve()}")
        if prior is not None:
            self._publish_robots()
            self._publish_map()

    def _subscribe(self, msg_type, topic: str, qos, callback) -> None:
        events = subscription_events(lambda policy: self._on_incompatible(topic, policy))
        self.create_subscription(msg_type, topic, callback, qos, event_callbacks=events)

    # ------------------------------------------------------------------ executor thread
    def _on_part(self, robot: str, part: str, msg) -> None:
        with self._lock:
            complete = self._parts[robot].add(part, msg)
            if complete is None:
                return
            (chunk_id, _), parts = complete
            self.counters.add(MapperCounter.CHUNKS_RECEIVED)
        try:
            pred = chunk_from_messages(parts["points"], parts["poses"], parts["info"])
        except ValueError as exc:  # MessageError, or any malformation its checks miss
            with self._lock:
                self._skip(MapperCounter.CHUNKS_INVALID, f"{robot}: chunk {chunk_id} discarded: {exc}")
            return
        with self._lock:
            self._queue((robot, pred))
        self._status.publish()

    def _on_places(self, robot: str, msg) -> None:
        try:
            place = place_from_msg(msg)
        except ValueError as exc:  # MessageError
            with self._lock:
                self._skip(MapperCounter.PLACES_INVALID, f"{robot}: places message discarded: {exc}")
            return
        with self._lock:
            self.counters.add(MapperCounter.PLACES_RECEIVED)
            if self._places.add(robot, place) is not None:
                self._skip(MapperCounter.PLACES_DROPPED, "place inbox full: dropped the oldest place")
            if not self._nudged:
                self._nudged = True
                self._queue(PLACES_READY)

    def _queue(self, item) -> None:
        """Called with the lock held: queue a chunk (robot, pred) or the places marker."""
        dropped = self._worker.put(item)
        if dropped == PLACES_READY:
            self._nudged = False  # the places wait for the next chunk, which takes them too
        elif dropped is not None:
            self._skip(MapperCounter.CHUNKS_DROPPED, f"chunk queue full ({self._worker.capacity}): dropped "
                                                     f"{dropped[0]}'s chunk {dropped[1].chunk_id}")

    def _on_timer(self) -> None:
        with self._lock:
            for parts in self._parts.values():
                parts.expire()
        self._status.publish(diagnostics=True)

    def _on_incompatible(self, topic: str, policy: str) -> None:
        with self._lock:
            self._skip(NodeCounter.QOS_INCOMPATIBLE, f"a publisher on {topic} offers QoS incompatible with "
                       f"this node's (reliable, transient local; {policy}): it sends this node nothing")

    # ------------------------------------------------------------------ worker thread
    def _process(self, item) -> None:
        version = self.fleet.version
        self._take_places()
        if item == PLACES_READY:
            if self.fleet.version != version:
                self._publish_robots()
                self._publish_map()
            return
        robot, pred = item
        with self._fleet_lock:
            report = self.fleet.add_chunk(robot, pred)
            self._snapshot = self._fleet_status()
        with self._lock:
            self.counters.add(MapperCounter.CHUNKS_MAPPED if report.accepted else MapperCounter.CHUNKS_REJECTED)
            mapped = self.counters[MapperCounter.CHUNKS_MAPPED]
        if not report.accepted:
            self.get_logger().warning(f"{robot}: chunk {pred.chunk_id} not mapped: {report}")
            return
        self._publish_robots(None if self.fleet.version != version else [robot])
        if mapped % self.p["map_every"] == 0 or pred.kind == "loop" or self.fleet.version != version:
            self._publish_map()

    def _take_places(self) -> None:
        """The places waiting in the inbox go to the fleet (matched there once their chunk is mapped)."""
        with self._lock:
            places, self._nudged = self._places.take(), False
        if places:
            with self._fleet_lock:
                for robot, ps in places.items():
                    self.fleet.add_places(robot, ps)
                self._snapshot = self._fleet_status()

    def _on_worker_error(self, item, exc: Exception) -> None:
        self.get_logger().error(f"mapper failed on {item if item == PLACES_READY else 'a chunk'}: "
                                f"{type(exc).__name__}: {exc}")
        with self._lock:
            self.counters.add(NodeCounter.WORKER_ERRORS)

    def _publish_robots(self, robots: list[str] | None = None) -> None:
        """Paths (and transforms, when they changed) of ``robots`` (default: all)."""
        with self._fleet_lock:
            outputs = [(r, self.fleet.trajectory(r), self.fleet.T_merged_robot(r),
                        int(self.fleet.mappers[r].store.stamps().max(initial=0))) for r in robots or self.fleet.robots]
        for robot, trajectory, T, stamp in outputs:
            if self._robots.publish(robot, trajectory, T, stamp):
                self.get_logger().info(f"{robot}: transform into the merged map sent")

    def _publish_map(self) -> None:
        with self._fleet_lock:
            xyz, rgb = self.fleet.map_cloud()
            stamp = max(int(m.store.stamps().max(initial=0)) for m in self.fleet.mappers.values())
        self._output.publish_map(xyz, rgb, stamp)
        with self._lock:
            self.counters.add(MapperCounter.MAPS_PUBLISHED)

    # ------------------------------------------------------------------ ServiceOffload thread
    def _on_save(self, request, response):
        drained = self._worker.drain(DRAIN_TIMEOUT_S)
        self._take_places()
        out = pathlib.Path(self.p["save_dir"])
        try:
            with self._fleet_lock:
                self.fleet.optimize()
                if list(self._sources) == [SESSION]:
                    export_session(self.fleet, SESSION, out)
                else:
                    export_fleet(self.fleet, out, list(self._sources))
                self._snapshot = self._fleet_status()
        except (OSError, RuntimeError, ValueError) as exc:
            response.success, response.message = False, f"cannot save to {out}: {exc}"
            self.get_logger().error(response.message)
            return response
        self._publish_robots()
        self._publish_map()
        merged = [r for r in self.fleet.robots if self.fleet.merged(r)]
        response.success = True
        response.message = (f"saved the map of {', '.join(merged)} (merged) to {out.resolve()}"
                            f"{'' if drained else ' (timed out waiting for queued chunks)'}")
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request, response):
        queued = self._worker.clear()
        with self._lock:
            self.counters.add(MapperCounter.CHUNKS_RESET, queued)
            self.counters.add(MapperCounter.PARTS_DISCARDED, sum(parts.clear() for parts in self._parts.values()))
            self._places.clear()
            self._nudged = False
        self._worker.drain(DRAIN_TIMEOUT_S)
        with self._fleet_lock:
            self.fleet.reset()
            self._snapshot = self._fleet_status()
        self._publish_robots()
        self._publish_map()
        response.success, response.message = True, "map reset"
        self.get_logger().info("map reset")
        return response

    # ------------------------------------------------------------------ status and shutdown
    def _fleet_status(self) -> dict:
        """Called with the fleet lock held (or before the worker runs)."""
        return {"merge": self.fleet.stats, "robots": {r: self.fleet.robot_status(r) for r in self.fleet.robots}}

    def status(self) -> dict:
        with self._lock:
            out = dict(self.counters)
            out.update(self._worker.stats())
            out["parts_waiting"] = sum(len(parts) for parts in self._parts.values())
            out["places_waiting"] = len(self._places)
        out.update(self._snapshot)
        return out

    def close(self) -> None:
        self._worker.close()
        self._offload.close()
