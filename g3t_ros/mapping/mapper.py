"""The streaming mapper: ChunkPredictions in; chunk poses, trajectory and fused map out.

Every new chunk is aligned to every stored chunk it shares frames with (matched by source
stamp): GA-Procrustes IRLS in the Sim_y(3) graph (gravity chunks), Procrustes IRLS in the
Sim(3) graph (camera chunks).  Each accepted alignment becomes an edge of the pose graph; edges
touching a loop chunk get a robust kernel.  The graph is solved by iSAM2 after each chunk and by a
full batch Levenberg-Marquardt after a loop (``batch_after_loop``) or on ``optimize()``.

Defined behaviour for bad input (never an exception out of ``add_chunk``):

* invalid prediction (``ChunkPrediction.validate`` fails): not accepted, reason reported;
* duplicate chunk id: not accepted, ``duplicate=True``;
* chunk frame differing from the map's (gravity vs camera): not accepted;
* sequential chunk with no accepted alignment: accepted as a new, disconnected segment
  (``new_segment=True``), anchored by a weak prior that puts its first camera at the newest
  chunk's last camera (yaw only in the Sim_y(3) graph); when a later chunk
  connects it to an older segment, that prior is dropped (one anchor per connected segment);
* loop chunk with fewer than two accepted alignments (e.g. its chunks are gone after a
  ``reset()``): not accepted, counted in ``stats["loops_rejected"]``;
* out-of-order chunks: handled like any other (ids are only keys);
* a pose-graph solve that fails (GTSAM or the batch solver raising): not accepted, the reason
  reported and counted (``stats["solve_failures"]``); the mapper is left exactly as before the
  chunk (the graph is rebuilt without it from the last successful estimate; the store, map and
  segments never took it).
"""
from __future__ import annotations

import logging
import pathlib
from dataclasses import dataclass, field

import numpy as np

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.io.nav2_map import OccupancyGrid
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.alignment import AlignmentRejected, align_shared_frames, edge_sigmas
from g3t_ros.mapping.chunk_store import ChunkStore, StoredChunk
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.frames import T_map_world, rigid_from_similarity
from g3t_ros.mapping.grid import GridConfig, MapGrid
from g3t_ros.mapping.map_assembly import MapAssembly, chunk_cloud
from g3t_ros.mapping.persistence import MapperState, export_outputs, load_state, save_state
from g3t_ros.mapping.pose_graph import TIGHT_PRIOR_SIGMA, PoseGraph
from g3t_ros.places.place import Place

log = logging.getLogger(__name__)


class MappingError(RuntimeError):
    """The pose graph could not be solved (should not happen with valid edges)."""


@dataclass
class ChunkReport:
    """What ``add_chunk`` did with one chunk.

    edges: accepted alignments as (other chunk id, "sequential" | "loop");
    rejected: (other chunk id, reason), other id -1 for reasons about the chunk itself;
    new_segment: accepted with no alignment to the stored chunks (never set for the first chunk);
    optimized: "isam2", "batch" or "" (chunk not accepted).
    """

    chunk_id: int
    accepted: bool
    edges: list[tuple[int, str]] = field(default_factory=list)
    rejected: list[tuple[int, str]] = field(default_factory=list)
    new_segment: bool = False
    duplicate: bool = False
    optimized: str = ""


class Mapper:
    """Streaming chunk mapper; see the module docstring."""

    def __init__(self, config: MapperConfig | None = None):
        self.config = config or MapperConfig()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every chunk, edge and point (the configuration stays)."""
        cfg = self.config
        self.store = ChunkStore(round(cfg.align_store_max_mb * 2**20), min_frame_points=cfg.align_min_points)
        self.assembly = MapAssembly(self.config.voxel_size)
        self.grid_builder = MapGrid(cfg.grid, cfg.map_conf_rel, cfg.map_conf_min)
        self.graph: PoseGraph | None = None
        self.chunk_frame: str | None = None
        self._T_map_world = np.eye(4)
        self._parent: dict[int, int] = {}
        self.places: dict[int, Place] = {}  # keyframe stamp -> its place (kept and saved, for later sessions)
        self._places_bytes = 0
        self._counts = {"chunks_seen": 0, "duplicates": 0, "invalid": 0, "loops_accepted": 0,
                        "loops_rejected": 0, "alignments_rejected": 0, "frame_mismatch": 0,
                        "isam2_updates": 0, "batch_solves": 0, "solve_failures": 0}

    @property
    def group(self) -> str | None:
        return self.graph.group if self.graph else None

    @property
    def stats(self) -> dict:
        """Counters: chunks (accepted), edges, loop edges, loops accepted/rejected, alignments
        rejected, segments, map points, and the other counters kept in ``_counts``."""
        edges = self.graph.edges if self.graph else []
        out = dict(self._counts)
        out.update(chunks=len(self.store), edges=len(edges), loop_edges=sum(e.kind == "loop" for e in edges),
                   segments=len({self._root(c) for c in self._parent}), map_points=self.assembly.num_points(),
                   group=self.group, fix_scale=self.graph.fix_scale if self.graph else None,
                   align_store_bytes=self.store.nbytes, align_store_level=self.store.level,
                   align_frames_dropped=self.store.counts["frames_dropped"],
                   align_frames_coarsened=self.store.counts["frames_coarsened"], places=len(self.places),
                   places_bytes=self._places_bytes)
        return out

    def _root(self, c: int) -> int:
        while self._parent[c] != c:
            self._parent[c] = self._parent[self._parent[c]]
            c = self._parent[c]
        return c

    def _union(self, a: int, b: int) -> None:
        self._parent[self._root(a)] = self._root(b)

    # ------------------------------------------------------------------ input
    def _start_graph(self, pred: ChunkPrediction) -> None:
        cfg = self.config
        if cfg.mode == "auto":
            group = "simy3" if pred.frame == "gravity" else "sim3"
        else:
            group = "simy3" if cfg.mode == "ga" else "sim3"
        fix_scale = bool(pred.metric) if cfg.fixed_scale is None else cfg.fixed_scale
        self.graph = PoseGraph(group, fix_scale=fix_scale, **self._graph_params())
        self.chunk_frame = pred.frame
        R_grav_world = np.eye(3) if pred.frame == "gravity" else np.asarray(pred.R_grav_cam[0], dtype=np.float64)
        self._T_map_world = T_map_world(R_grav_world, np.asarray(pred.T_chunk_cam[0])[:3, 3])

    def _graph_params(self) -> dict:
        return {"relinearize_threshold": self.config.relinearize_threshold,
                "batch_max_iterations": self.config.batch_max_iterations}

    def add_chunk(self, pred: ChunkPrediction) -> ChunkReport:
        """Align, insert and solve one chunk; see the module docstring for every outcome."""
        self._counts["chunks_seen"] += 1
        chunk_id = int(getattr(pred, "chunk_id", -1))
        report = ChunkReport(chunk_id, accepted=False)
        try:
            pred.validate()
        except ValueError as err:
            self._counts["invalid"] += 1
            report.rejected.append((-1, f"invalid chunk: {err}"))
            log.warning("chunk %d rejected: %s", chunk_id, err)
            return report
        if chunk_id in self.store:
            self._counts["duplicates"] += 1
            report.duplicate = True
            report.rejected.append((-1, "duplicate chunk id"))
            log.warning("chunk %d ignored: duplicate chunk id", chunk_id)
            return report
        if self.graph is not None and pred.frame != self.chunk_frame:
            self._counts["frame_mismatch"] += 1
            report.rejected.append((-1, f"chunk frame {pred.frame!r} differs from the map's {self.chunk_frame!r}"))
            log.warning("chunk %d rejected: %s", chunk_id, report.rejected[-1][1])
            return report
        is_loop = pred.kind == "loop"
        if self.graph is None and is_loop:
            self._counts["loops_rejected"] += 1
            report.rejected.append((-1, "loop chunk shares frames with no stored chunk"))
            return report
        first = self.graph is None
        if first:
            self._start_graph(pred)
        chunk = StoredChunk.from_prediction(pred, self.config.align_stride)
        accepted = self._align_to_store(chunk, report)
        if is_loop and len(accepted) < 2:
            self._counts["loops_rejected"] += 1
            report.rejected.append((-1, f"loop chunk needs two accepted alignments, got {len(accepted)}"))
            log.info("loop chunk %d rejected: %d accepted alignment(s)", chunk_id, len(accepted))
            return report
        try:
            self._insert(chunk, accepted, report)
        except MappingError as err:  # the graph and segments are as before the chunk (the store never had it)
            self._counts["solve_failures"] += 1
            if first:
                self.graph, self.chunk_frame = None, None
            report.edges, report.new_segment, report.optimized = [], False, ""
            report.rejected.append((-1, str(err)))
            log.error("chunk %d not mapped: %s", chunk_id, err)
            return report
        self.store.add(chunk)
        self._add_cloud(pred)
        report.accepted = True
        if is_loop:
            self._counts["loops_accepted"] += 1
        return report

    def add_places(self, places: list[Place]) -> None:
        """Keep keyframes' places (the first one of each stamp) with the map, so that a later session
        can relocalise against it (``g3t_ros.mapping.fleet``); the mapping itself does not use them."""
        for place in places:
            if int(place.stamp_ns) not in self.places:
                self.places[int(place.stamp_ns)] = place
                self._places_bytes += place.nbytes

    def _align_to_store(self, chunk: StoredChunk, report: ChunkReport) -> list:
        mode = self.graph.group
        accepted = []
        for old_id, new_points, new_conf, old_points, old_conf in self.store.shared(chunk):
            old = self.store.chunks[old_id]
            centres = {}
            if self.config.align_translation == "cameras":
                _, idx_new, idx_old = np.intersect1d(chunk.stamps, old.stamps, return_indices=True)
                centres = dict(new_centres=chunk.T_chunk_cam[idx_new, :3, 3],
                               old_centres=old.T_chunk_cam[idx_old, :3, 3])
            try:
                alignment = align_shared_frames(new_points, new_conf, old_points, old_conf, mode, self.config.limits(),
                                                **centres)
            except AlignmentRejected as err:
                self._counts["alignments_rejected"] += 1
                report.rejected.append((old_id, err.reason))
                log.info("chunk %d -> %d alignment rejected: %s", chunk.chunk_id, old_id, err.reason)
                continue
            kind = "loop" if chunk.kind == "loop" or old.kind == "loop" else "sequential"
            accepted.append((old_id, alignment, kind))
        return accepted

    def _insert(self, chunk: StoredChunk, accepted: list, report: ChunkReport) -> None:
        """Add the chunk's node and edges and solve; on a failed solve (MappingError) the graph
        and the segments are restored as they were before the chunk (see ``_roll_back``)."""
        graph = self.graph
        before = (dict(graph.anchors), len(graph.edges), dict(self._parent))
        try:
            self._insert_into_graph(chunk, accepted, report)
        except MappingError:
            self._roll_back(chunk.chunk_id, *before)
            raise

    def _roll_back(self, chunk_id: int, anchors: dict, n_edges: int, parent: dict) -> None:
        """The graph without ``chunk_id``'s node and edges and with the anchors it removed, at the
        estimate of the last successful solve (a failed solve leaves that estimate untouched)."""
        old = self.graph
        poses = {cid: old.raw_pose(cid) for cid in old.nodes if cid != chunk_id}
        self.graph = PoseGraph.from_parts(old.group, old.fix_scale, poses, anchors, old.edges[:n_edges],
                                          **self._graph_params())
        if poses:
            self.graph.update()
        self._parent = parent

    def _insert_into_graph(self, chunk: StoredChunk, accepted: list, report: ChunkReport) -> None:
        graph, cfg = self.graph, self.config
        cid = chunk.chunk_id
        self._parent[cid] = cid
        if not graph.nodes:
            graph.add_node(cid, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
        elif not accepted:  # guess: its first camera where the newest chunk's last camera is
            newest = self.store.chunks[max(self.store.chunks)]
            guess = graph.raw_pose(newest.chunk_id) @ newest.T_chunk_cam[-1] @ np.linalg.inv(chunk.T_chunk_cam[0])
            graph.add_node(cid, guess, anchor_sigma=cfg.segment_anchor_sigma)
            report.new_segment = True
            log.warning("chunk %d shares no accepted alignment: new segment", cid)
        else:
            best = min(accepted, key=lambda a: a[1].residual_rms / a[1].spread)
            graph.add_node(cid, graph.raw_pose(best[0]) @ best[1].T_old_new)
        any_loop = False
        for old_id, alignment, kind in accepted:
            sigmas = edge_sigmas(alignment, graph.group, graph.fix_scale, cfg.sigma_floor, cfg.sigma_reference_points)
            graph.add_edge(old_id, cid, alignment.T_old_new, sigmas, robust=(kind == "loop"), kind=kind,
                           kernel=cfg.loop_kernel, kernel_param=cfg.loop_kernel_param)
            self._union(old_id, cid)
            report.edges.append((old_id, kind))
            any_loop |= kind == "loop"
        self._drop_redundant_anchors()
        if any_loop and cfg.batch_after_loop:
            self._solve_batch()
            report.optimized = "batch"
        else:
            try:
                graph.update()
                self._counts["isam2_updates"] += 1
                report.optimized = "isam2"
            except RuntimeError as err:  # iSAM2 numerical trouble: fall back to a batch solve
                log.warning("iSAM2 update failed (%s); batch solve instead", err)
                self._solve_batch()
                report.optimized = "batch"

    def _drop_redundant_anchors(self) -> None:
        """Keep one anchor per connected segment (the first one set); when segments join, the
        later segments' weak anchors would only bias the map."""
        kept: dict[int, int] = {}
        for node in list(self.graph.anchors):  # insertion order: the first chunk's anchor first
            root = self._root(node)
            if root in kept:
                self.graph.remove_anchor(node)
                log.info("segment of chunk %d joined the segment of chunk %d", node, kept[root])
            else:
                kept[root] = node

    def _solve_batch(self) -> None:
        """Batch LM, then a full voxel merge of the re-placed map: the solve moves chunks, and
        without the merge their points would pile up in voxels already taken (the map would grow
        with every loop instead of staying bounded by the voxel grid)."""
        try:
            self.graph.optimize()
        except (RuntimeError, ValueError) as err:  # GTSAM's indeterminant systems, numpy's LinAlgError
            raise MappingError(f"batch pose-graph solve failed: {err}") from err
        self._counts["batch_solves"] += 1
        self.assembly.merge(self.chunk_poses())

    def _add_cloud(self, pred: ChunkPrediction) -> None:
        if pred.kind == "loop":
            return  # loop chunks constrain the graph; their frames are already in the map
        cfg = self.config
        poses = self.chunk_poses()
        scale = float(np.linalg.norm(poses[pred.chunk_id][:3, 0]))  # chunk units per map metre
        xyz, rgb = chunk_cloud(pred.points, pred.conf, pred.colors, cfg.voxel_size / scale,
                               cfg.map_conf_rel, cfg.map_conf_min)
        self.assembly.insert(pred.chunk_id, xyz, rgb, poses)

    # ------------------------------------------------------------------ solving and output
    def optimize(self) -> None:
        """Full batch Levenberg-Marquardt over the whole graph, then a full voxel merge of the
        re-placed map (no-op when empty)."""
        if self.graph is not None and self.graph.nodes:
            self._solve_batch()

    def chunk_poses(self) -> dict[int, np.ndarray]:
        """T_map_chunk (4, 4 similarity) of every accepted chunk."""
        if self.graph is None:
            return {}
        return {cid: self._T_map_world @ T for cid, T in self.graph.poses().items()}

    def _holder(self, stamp: int) -> tuple[int, int]:
        cid = self.store.preferred_holder(stamp)
        return cid, int(np.flatnonzero(self.store.chunks[cid].stamps == stamp)[0])

    def trajectory(self, poses: dict[int, np.ndarray] | None = None) -> Trajectory:
        """T_map_cam of every keyframe, one pose per unique source stamp, sorted by stamp.

        A frame held by several chunks takes its pose from the newest (highest id) sequential
        chunk holding it; from a loop chunk only when no sequential chunk holds it.  Poses are
        rigid (scale removed; translations in map units).  ``poses``: chunk poses to place the
        keyframes by instead of the optimised ``chunk_poses()`` (keyframes of chunks it lacks are
        left out).
        """
        stamps = self.store.stamps()
        if stamps.size == 0:
            return Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)))
        poses = self.chunk_poses() if poses is None else poses
        kept, T = [], []
        for stamp in stamps.tolist():
            cid, idx = self._holder(stamp)
            if cid in poses:
                kept.append(stamp)
                T.append(poses[cid] @ self.store.chunks[cid].T_chunk_cam[idx])
        return Trajectory(np.array(kept, dtype=np.int64), rigid_from_similarity(np.array(T).reshape(-1, 4, 4)))

    def map_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The fused map in the map frame: (xyz float32 (M, 3), rgb uint8 (M, 3)), every chunk
        cloud placed by the current chunk poses."""
        xyz, rgb, _ = self.assembly.place(self.chunk_poses())
        return xyz, rgb

    def grid(self) -> OccupancyGrid:
        """The occupancy grid of the map placed by the current chunk poses (``g3t_ros.mapping.grid``:
        -1 unknown, 0 free, 100 occupied, row 0 = lowest y, z-up map frame, with its floor_z).  Call
        it after each optimisation: each chunk's rays are cast once and then follow its pose (see
        ``MapGrid``); the map points are binned afresh at every call."""
        return self.grid_builder.refresh(self.store, self.assembly, self.chunk_poses())

    def set_grid_config(self, grid: GridConfig) -> None:
        """New grid parameters; the grid's cached parts are dropped (the next ``grid()`` builds
        it afresh from the store)."""
        self.config.grid = grid
        self.grid_builder = MapGrid(grid, self.config.map_conf_rel, self.config.map_conf_min)

    def map_packed(self) -> np.ndarray:
        """The fused map as the (M,) x, y, z, rgb float32 record array of a PointCloud2 (rgb holds
        the bytes of r<<16 | g<<8 | b), placed by the current chunk poses."""
        return self.assembly.packed(self.chunk_poses())

    # ------------------------------------------------------------------ persistence
    def state(self) -> MapperState:
        """The state to save (arrays shared with this mapper, not copied)."""
        return MapperState(self.config.to_dict(), dict(self._counts), self.chunk_frame, self._T_map_world.copy(),
                           dict(self._parent), self.store.level, dict(self.store.counts),
                           [chunk for _, chunk in sorted(self.store.chunks.items())], dict(self.assembly.clouds),
                           self.graph, [place for _, place in sorted(self.places.items())])

    @classmethod
    def restore(cls, state: MapperState) -> "Mapper":
        """A mapper continuing from ``state``: it reports the saved poses until the next chunk."""
        mapper = cls(MapperConfig.from_dict(state.config))
        mapper._counts.update(state.counts)
        mapper.chunk_frame = state.chunk_frame
        mapper._T_map_world = np.array(state.T_map_world)
        mapper._parent = dict(state.segment_parent)
        mapper.store.level = state.store_level
        mapper.store.counts.update(state.store_counts)
        for chunk in state.chunks:
            mapper.store.add(chunk, thin=False)
        for cid, (xyz, rgb_packed) in state.clouds.items():
            mapper.assembly.add_packed(cid, xyz, rgb_packed)
        mapper.graph = state.graph
        mapper.add_places(state.places)
        return mapper

    def save(self, directory: str | pathlib.Path) -> None:
        """Write the whole state atomically to ``directory`` (see ``persistence``)."""
        save_state(self.state(), directory)

    @classmethod
    def load(cls, directory: str | pathlib.Path) -> "Mapper":
        """A mapper restored from ``save``: same poses, continues where it stopped."""
        return cls.restore(load_state(directory))

    def export(self, directory: str | pathlib.Path) -> dict[str, pathlib.Path]:
        """Write map.ply, map.yaml + map.pgm (the occupancy grid, Nav2 map_server files),
        trajectory.txt (TUM, T_map_cam) and chunks.json into ``directory``."""
        return export_outputs(self, directory)
