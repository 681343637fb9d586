"""One map from several robots (or sessions): a mapper per robot plus a merge layer over them.

Each robot keeps its own ``Mapper`` (its chunks, alignments, loops and pose graph exactly as a
single robot's), in its own z-up map frame; everything is keyed by robot, so that two robots may
both have a chunk 0 and share stamps.  The merge layer holds

* the place database (``g3t_ros.places.PlaceDatabase``) of every robot's places, indexed once their
  chunk is mapped (a place that arrives before its chunk waits for it; the places of mappers given
  at start, such as a prior map's, are indexed at once, not matched among themselves);
* for every new place: retrieval of the ``place_top_k`` most similar places of *other* robots, each
  verified by the gravity-aware RANSAC (``g3t_ros.places.verify_places``; 4 DoF between metric
  robots, 5 otherwise), which gives ``T_ca_cb`` between the two chunk frames;
* the merge gate: a verified match between robots not connected yet waits until
  ``merge_min_matches`` matches of that pair, from distinct keyframes on both sides, agree on the
  robots' relative transform (``merge_tolerance_*``); then they are accepted together and the
  robots are connected.  A match between connected robots is accepted only when it agrees with
  the transform the graph gives them, else rejected (``inconsistent``);
* the robot graph (``robot_graph.solve_frames``): every accepted match an edge ``T_mapa_mapb``
  measured through both robots' current chunk poses, with a Cauchy kernel; re-solved when a
  match is accepted and whenever a connected robot's own graph moved (after each of its chunks).

The merged frame is the map frame of the first robot of the list (the reference: the prior map
of a later session).  A robot connected to it is *merged*: its poses and points appear in the
merged frame (``T_merged_robot``); any other robot keeps mapping in its own frame
(``trajectory`` in its own map frame, left out of ``map_cloud``).  Counters: ``stats``, per robot
``robot_status``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.geometry import yaw_of
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.mapping.frames import rigid_from_similarity
from g3t_ros.mapping.map_assembly import one_per_voxel, transform_points
from g3t_ros.mapping.mapper import ChunkReport, Mapper
from g3t_ros.mapping.robot_graph import EdgeNoise, RobotEdge, solve_frames, to_gravity_axes
from g3t_ros.places.database import PlaceDatabase
from g3t_ros.places.place import Place
from g3t_ros.places.verify import PlaceRejected, verify_places

log = logging.getLogger(__name__)

MAX_WAITING_PLACES = 500  # per robot: places whose chunk is not mapped (yet); the oldest chunk's go first
REJECT_REASONS = ("few_matches", "few_inliers", "low_inlier_fraction", "degenerate", "inconsistent",
                  "pending_dropped")
_STAMP_MASK = (1 << 63) - 1


class UnknownRobotError(ValueError):
    """A robot name that the fleet was not built with."""


@dataclass(frozen=True)
class PlaceLink:
    """A verified match of place ``stamp_a`` of ``robot_a`` (in chunk ``chunk_a``) with place
    ``stamp_b`` of ``robot_b``: ``T_ca_cb`` (4, 4) from chunk b's frame into chunk a's; ``centre_cb``
    the centroid of place b's points (chunk b frame), where two matches are compared."""

    robot_a: str
    stamp_a: int
    chunk_a: int
    robot_b: str
    stamp_b: int
    chunk_b: int
    T_ca_cb: np.ndarray
    centre_cb: np.ndarray
    inliers: int


class Fleet:
    """Several robots' mappers and the merge layer over them; see the module docstring.

    robots: names (the first is the reference, whose map frame is the merged frame); mappers:
    ready mappers for some of them (their places are indexed at once); keep: robots whose mapper
    ``reset`` keeps (a loaded earlier session)."""

    def __init__(self, robots: list[str], mapper_config: MapperConfig | None = None,
                 merge_config: MergeConfig | None = None, mappers: dict[str, Mapper] | None = None,
                 keep: tuple[str, ...] = ()):
        robots = list(robots)
        if not robots or len(set(robots)) != len(robots):
            raise ValueError(f"a fleet needs distinct robot names, got {robots}")
        given = dict(mappers or {})
        if set(given) - set(robots):
            raise UnknownRobotError(f"mappers given for robots not in the fleet: {sorted(set(given) - set(robots))}")
        self.robots, self.reference = robots, robots[0]
        self.mapper_config = mapper_config or MapperConfig()
        self.config = merge_config or MergeConfig()
        c = self.config
        self._noise = EdgeNoise(c.merge_sigma_m, c.merge_sigma_deg, c.merge_sigma_scale, c.merge_kernel_param)
        self._kept = set(keep)
        self.mappers = {r: given.get(r) or Mapper(self.mapper_config) for r in robots}
        self._reset_merge()

    # ------------------------------------------------------------------ state
    def _reset_merge(self) -> None:
        self.database = PlaceDatabase()
        self._waiting: dict[str, dict[int, list[Place]]] = {r: {} for r in self.robots}
        self._links: list[PlaceLink] = []
        self._pending: dict[tuple[str, str], list[PlaceLink]] = {}
        self._frames = {r: np.eye(4) for r in self.robots}  # T_root_robot, map frames
        self._roots = {r: r for r in self.robots}
        self._merged_at: dict[str, dict] = {self.reference: {"keyframe": 0, "stamp_ns": 0}}
        self._poses: dict[str, dict[int, np.ndarray]] = {}  # chunk poses cache, dropped when a robot changes
        self.version = 0  # goes up whenever the robots' frames are solved again
        self.counts = {"places_indexed": 0, "places_orphaned": 0, "places_too_small": 0, "place_queries": 0,
                       "candidates_verified": 0, "matches_accepted": 0, "robot_graph_solves": 0,
                       "robot_graph_failures": 0}
        self.rejected = {reason: 0 for reason in REJECT_REASONS}
        for robot, mapper in self.mappers.items():  # given mappers' places are indexed, not matched
            for place in mapper.places.values():
                if place.chunk_id in mapper.store and place.count >= self.config.place.min_inliers:
                    self.counts["places_indexed"] += self.database.add(robot, int(place.stamp_ns), place.words)

    def reset(self) -> None:
        """Forget every robot's map (but those of ``keep``) and every match."""
        for robot, mapper in self.mappers.items():
            if robot not in self._kept:
                mapper.reset()
        self._reset_merge()

    def _mapper(self, robot: str) -> Mapper:
        if robot not in self.mappers:
            raise UnknownRobotError(f"unknown robot {robot!r} (the fleet has {', '.join(map(repr, self.robots))})")
        return self.mappers[robot]

    def _chunk_poses(self, robot: str) -> dict[int, np.ndarray]:
        if robot not in self._poses:
            self._poses[robot] = self.mappers[robot].chunk_poses()
        return self._poses[robot]

    def _metric(self, robot: str) -> bool:
        graph = self.mappers[robot].graph
        return bool(graph is not None and graph.fix_scale)

    # ------------------------------------------------------------------ input
    def add_chunk(self, robot: str, pred: ChunkPrediction) -> ChunkReport:
        """Map one chunk of ``robot`` (``Mapper.add_chunk``), then match the places that waited for it
        and solve the robots' frames again when this robot is connected."""
        mapper = self._mapper(robot)
        report = mapper.add_chunk(pred)
        self._poses.pop(robot, None)
        waiting = self._waiting[robot].pop(int(report.chunk_id), [])
        if not report.accepted:
            self.counts["places_orphaned"] += len(waiting)
            return report
        self._match(robot, waiting)
        if any(robot in (link.robot_a, link.robot_b) for link in self._links):
            self._solve()
        return report

    def add_places(self, robot: str, places: list[Place]) -> None:
        """Take places of ``robot`` (kept with its map, ``Mapper.add_places``): those whose chunk is
        mapped are matched now, the others when it is (at most ``MAX_WAITING_PLACES`` wait)."""
        mapper = self._mapper(robot)
        fresh = [p for p in places if int(p.stamp_ns) not in mapper.places]
        mapper.add_places(fresh)
        waiting = self._waiting[robot]
        for place in fresh:
            if place.chunk_id not in mapper.store:
                waiting.setdefault(int(place.chunk_id), []).append(place)
        while sum(len(v) for v in waiting.values()) > MAX_WAITING_PLACES:
            self.counts["places_orphaned"] += len(waiting.pop(min(waiting)))
        self._match(robot, [p for p in fresh if p.chunk_id in mapper.store])

    def optimize(self) -> None:
        """Batch-optimise every live robot's graph, then the robots' frames."""
        for robot, mapper in self.mappers.items():
            if robot not in self._kept:
                mapper.optimize()
        self._poses.clear()
        if self._links:
            self._solve()

    # ------------------------------------------------------------------ matching
    def _match(self, robot: str, places: list[Place]) -> None:
        cfg = self.config.place
        for place in places:
            if place.count < cfg.min_inliers:
                self.counts["places_too_small"] += 1
                continue
            hits = self.database.query(place.words, cfg.top_k, exclude_group=robot, min_score=cfg.min_score)
            self.counts["place_queries"] += 1
            self.database.add(robot, int(place.stamp_ns), place.words)
            self.counts["places_indexed"] += 1
            for hit in hits:
                self._verify(robot, place, hit.group, self.mappers[hit.group].places[hit.key])

    def _verify(self, robot: str, place: Place, other: str, candidate: Place) -> None:
        self.counts["candidates_verified"] += 1
        with_scale = not (self._metric(robot) and self._metric(other))
        rng = np.random.default_rng([int(place.stamp_ns) & _STAMP_MASK, int(candidate.stamp_ns) & _STAMP_MASK])
        try:
            match = verify_places(place, candidate, self.config.place, with_scale, rng)
        except PlaceRejected as err:
            self.rejected[err.reason] += 1
            return
        link = PlaceLink(robot, int(place.stamp_ns), int(place.chunk_id), other, int(candidate.stamp_ns),
                         int(candidate.chunk_id), match.T_a_b, candidate.xyz_chunk.mean(axis=0, dtype=np.float64),
                         match.inliers)
        log.info("place match %s %d ~ %s %d: %d inliers of %d", robot, place.stamp_ns, other, candidate.stamp_ns,
                 match.inliers, match.matches)
        self.offer(link)

    def measure(self, link: PlaceLink) -> tuple[np.ndarray, np.ndarray]:
        """(T_mapa_mapb, the place centre in map b) of a link through both robots' current chunk poses."""
        P_a, P_b = self._chunk_poses(link.robot_a)[link.chunk_a], self._chunk_poses(link.robot_b)[link.chunk_b]
        return P_a @ link.T_ca_cb @ np.linalg.inv(P_b), P_b[:3, :3] @ link.centre_cb + P_b[:3, 3]

    def _agrees(self, T_a_b: np.ndarray, link: PlaceLink) -> bool:
        """Whether ``T_a_b`` (between ``link``'s robots, in its orientation) puts the link's place
        where the link does, within the tolerances."""
        c = self.config
        T_link, centre = self.measure(link)
        moved = T_a_b[:3, :3] @ centre + T_a_b[:3, 3] - (T_link[:3, :3] @ centre + T_link[:3, 3])
        yaw = yaw_of(to_gravity_axes(T_a_b)[:3, :3]) - yaw_of(to_gravity_axes(T_link)[:3, :3])
        yaw_err = abs((yaw + np.pi) % (2 * np.pi) - np.pi)
        scale = np.cbrt(np.linalg.det(T_a_b[:3, :3]) / np.linalg.det(T_link[:3, :3]))
        return bool(np.linalg.norm(moved) <= c.merge_tolerance_m and np.degrees(yaw_err) <= c.merge_tolerance_deg
                    and abs(scale - 1.0) <= c.merge_tolerance_scale)

    def _oriented(self, link: PlaceLink, a: str) -> np.ndarray:
        """The link's measurement as T_mapa_mapx with robot ``a`` first."""
        T, _ = self.measure(link)
        return T if link.robot_a == a else np.linalg.inv(T)

    def offer(self, link: PlaceLink) -> str:
        """Put a verified link through the merge gate: "accepted", "pending" or "inconsistent"."""
        a, b = link.robot_a, link.robot_b
        if self._roots[a] == self._roots[b]:
            T_pred = np.linalg.inv(self._frames[a]) @ self._frames[b]
            if not self._agrees(T_pred, link):
                self.rejected["inconsistent"] += 1
                log.info("place match %s %d ~ %s %d rejected: inconsistent with the robots' transform", a,
                         link.stamp_a, b, link.stamp_b)
                return "inconsistent"
            self._accept([link])
            return "accepted"
        pair = tuple(sorted((a, b)))
        pending = self._pending.setdefault(pair, [])
        pending.append(link)
        if len(pending) > self.config.merge_max_pending:
            pending.pop(0)
            self.rejected["pending_dropped"] += 1
        agreeing = [m for m in pending if self._agrees(self._oriented(m, a), link)
                    and self._agrees(self._oriented(link, m.robot_a), m)]
        stamps = {a: set(), b: set()}
        for m in agreeing:
            stamps[m.robot_a].add(m.stamp_a)
            stamps[m.robot_b].add(m.stamp_b)
        if min(len(s) for s in stamps.values()) < self.config.merge_min_matches:
            return "pending"
        for m in agreeing:
            pending.remove(m)
        self._accept(agreeing)
        self._reoffer()
        return "accepted"

    def _accept(self, links: list[PlaceLink]) -> None:
        self._links += links
        self.counts["matches_accepted"] += len(links)
        self._solve()

    def _reoffer(self) -> None:
        """Pending links between robots that are connected now go through the gate again."""
        for pair in [p for p in self._pending if self._roots[p[0]] == self._roots[p[1]]]:
            for link in self._pending.pop(pair):
                self.offer(link)

    def _solve(self) -> None:
        edges = []
        for link in self._links:
            T, _ = self.measure(link)
            edges.append(RobotEdge(link.robot_a, link.robot_b, T))
        fix_scale = all(self._metric(r) for e in edges for r in (e.a, e.b))
        try:
            self._frames, self._roots = solve_frames(self.robots, edges, fix_scale, self._noise)
        except (RuntimeError, ValueError) as err:  # GTSAM / numpy trouble: keep the last solution
            self.counts["robot_graph_failures"] += 1
            log.error("robot graph not solved: %s", err)
            return
        self.counts["robot_graph_solves"] += 1
        self.version += 1
        for robot in self.robots:
            if robot not in self._merged_at and self._roots[robot] == self._roots[self.reference]:
                stamps = self.mappers[robot].store.stamps()
                self._merged_at[robot] = {"keyframe": int(stamps.size),
                                          "stamp_ns": int(stamps.max()) if stamps.size else 0}
                log.info("robot %r merged into %r's map at its keyframe %d", robot, self.reference, stamps.size)

    # ------------------------------------------------------------------ results
    def merged(self, robot: str) -> bool:
        self._mapper(robot)
        return robot in self._merged_at

    def T_merged_robot(self, robot: str) -> np.ndarray | None:
        """(4, 4) similarity from ``robot``'s map frame into the merged frame, None until merged."""
        return self._frames[robot].copy() if self.merged(robot) else None

    def trajectory(self, robot: str) -> Trajectory:
        """T_map_cam of ``robot``'s keyframes: in the merged frame once merged, else in its own."""
        traj = self._mapper(robot).trajectory()
        T = self.T_merged_robot(robot)
        if T is None or not len(traj):
            return traj
        return Trajectory(traj.stamps_ns, rigid_from_similarity(T @ traj.T_world_cam))

    def map_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The merged map: every merged robot's map in the merged frame, one point per voxel."""
        xyz, rgb = [], []
        for robot in self.robots:
            T = self.T_merged_robot(robot)
            if T is None:
                continue
            points, colors = self.mappers[robot].map_cloud()
            xyz.append(transform_points(T, points))
            rgb.append(colors)
        if not xyz:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        xyz, rgb = np.concatenate(xyz), np.concatenate(rgb)
        keep = one_per_voxel(xyz, self.mapper_config.voxel_size)
        return xyz[keep], rgb[keep]

    def robot_status(self, robot: str) -> dict:
        """merged, merged_at_keyframe / merged_at_stamp_ns (its keyframes mapped when it merged),
        keyframes, chunks, places, matches (accepted, with this robot), T_merged_robot as x, y, z
        (merged map, map units), yaw_deg (about z) and scale, or None."""
        mapper = self._mapper(robot)
        merged = self._merged_at.get(robot)
        T = self.T_merged_robot(robot)
        pose = None
        if T is not None:
            scale = float(np.cbrt(np.linalg.det(T[:3, :3])))
            yaw = float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))
            pose = {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3]), "yaw_deg": yaw, "scale": scale}
        return {"merged": merged is not None, "merged_at_keyframe": None if merged is None else merged["keyframe"],
                "merged_at_stamp_ns": None if merged is None else merged["stamp_ns"],
                "keyframes": int(mapper.store.stamps().size), "chunks": len(mapper.store), "places": len(mapper.places),
                "matches": sum(robot in (m.robot_a, m.robot_b) for m in self._links), "T_merged_robot": pose}

    @property
    def stats(self) -> dict:
        """The merge layer's counters; ``matches_rejected`` by reason, ``matches_pending`` now."""
        out = dict(self.counts)
        out["matches_pending"] = sum(len(v) for v in self._pending.values())
        out["places_waiting"] = sum(len(p) for w in self._waiting.values() for p in w.values())
        out["matches_rejected"] = dict(self.rejected)
        out["merged_robots"] = sum(self.merged(r) for r in self.robots)
        return out


class FleetRobot:
    """One robot of a fleet seen as a single mapper's input (what ``g3t_ros.offline.map_sequence``
    feeds): ``add_chunk``, ``add_places`` and ``optimize`` act on the fleet for this robot."""

    def __init__(self, fleet: Fleet, robot: str):
        if robot not in fleet.mappers:
            raise UnknownRobotError(f"unknown robot {robot!r}")
        self.fleet, self.robot = fleet, robot

    @property
    def mapper(self) -> Mapper:
        return self.fleet.mappers[self.robot]

    def add_chunk(self, pred: ChunkPrediction) -> ChunkReport:
        return self.fleet.add_chunk(self.robot, pred)

    def add_places(self, places: list[Place]) -> None:
        self.fleet.add_places(self.robot, places)

    def optimize(self) -> None:
        self.fleet.optimize()
