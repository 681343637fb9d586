"""The occupancy grid of a synthetic sequence mapped by the real pipeline, against the scene's
known geometry and a grid from exact depth.

The sequence: g3t_synth's room (12 boxes: cabinets, shelves, a table with legs), 320x240, 300
frames (one lap of the path, back to its start: the pipeline closes the loop), every 3rd frame
a keyframe, the rgbd backend with the g3t_synth camera, the mapper's defaults.  The map frame is
put into the world by yaw + translation fitted to the keyframe positions (both frames are z up;
the rgbd map is metric).

Definitions (cells of 5 cm; "within k cells": Chebyshev distance of the cell centres):

* true structure: cells overlapping a room wall or the footprint of a box that reaches into the
  height band (``structure``);
* observed obstacle cells: the cells that a grid built by ``grid_from_rays`` from the keyframes'
  *exact* depth (every 4th pixel) and *ground-truth* poses, with the floor at z = 0 and the band
  at robot height (0.2-1.0 m), marks occupied: obstacles at robot height the cameras saw;
* occupied precision: occupied cells of the mapped grid within 2 cells of true structure;
* obstacle recall / marked free: observed obstacle cells that the mapped grid marks occupied / free;
* cameras on free cells: keyframes (ground-truth positions) standing on free cells of the mapped grid;
* free cells inside furniture or outside the room: free cells of the mapped grid whose centre lies
  more than a cell inside a box reaching into the band or outside the room.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from g3t_ros.io.nav2_map import FREE, OCCUPIED, UNKNOWN

RES = 0.05
ROBOT_BAND = (0.2, 1.0)


@pytest.fixture(scope="module")
def mapped():
    from g3t_ros.backends import make_backend
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.io.cameras import CAMERAS
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.offline import map_sequence
    from g3t_ros.synth import SynthConfig, render_sequence

    seq = render_sequence(SynthConfig(frames=300, width=320, height=240))
    pipeline = InferencePipeline(make_backend("rgbd", camera=CAMERAS["g3t_synth"]), PipelineConfig(keyframe_every=3))
    mapper = map_sequence(seq, pipeline, Mapper()).mapper
    assert mapper.stats["loops_accepted"] >= 1
    return seq, mapper


def world_from_map(seq, mapper) -> np.ndarray:
    """(4, 4) rigid T_world_map: yaw + translation fitted to the keyframe positions."""
    from g3t_ros.eval.align import align_trajectories

    traj = mapper.trajectory()
    index = np.searchsorted(seq.stamps_ns, traj.stamps_ns)
    p_map, p_world = traj.T_world_cam[:, :3, 3], seq.T_world_cam[index, :3, 3]
    S = align_trajectories(p_map, p_world, "simy3")
    T = np.eye(4)
    T[:3, :3] = S[:3, :3] / np.linalg.norm(S[:3, 0])  # the scale (1 +- 0.5 % here) is the fit's, not the map's
    T[:3, 3] = p_world.mean(axis=0) - T[:3, :3] @ p_map.mean(axis=0)
    return T


class WorldCells:
    """A raster of RES cells over the room (world frame) and lookups into it."""

    def __init__(self, scene):
        self.scene = scene
        self.low = scene.room.lo[:2] - 0.5
        self.shape = tuple(int(v) for v in np.ceil((scene.room.hi[:2] + 0.5 - self.low) / RES)[::-1])

    def index(self, xy):
        col_row = np.floor((np.asarray(xy) - self.low) / RES).astype(int)
        ok = (col_row >= 0).all(axis=1) & (col_row[:, 0] < self.shape[1]) & (col_row[:, 1] < self.shape[0])
        return col_row, ok

    def structure(self, band: tuple[float, float]) -> np.ndarray:
        """(rows, cols) uint8: 1 on cells overlapping a wall or a box reaching into ``band`` (z, m)."""
        out = np.zeros(self.shape, np.uint8)
        room = self.scene.room
        rects = [(room.lo[:2], [room.lo[0], room.hi[1]]), ([room.hi[0], room.lo[1]], room.hi[:2]),
                 (room.lo[:2], [room.hi[0], room.lo[1]]), ([room.lo[0], room.hi[1]], room.hi[:2])]
        rects += [(b.lo[:2], b.hi[:2]) for b in self.scene.boxes if b.hi[2] >= band[0] and b.lo[2] <= band[1]]
        for lo, hi in rects:
            (c0, r0), (c1, r1) = self.index(np.array([lo, hi]))[0]
            out[r0:r1 + 1, c0:c1 + 1] = 1
        return out

    def solid(self, band: tuple[float, float]) -> np.ndarray:
        """(rows, cols) bool: cells whose centre lies more than a cell inside a box reaching into
        ``band`` or more than a cell outside the room (no camera ray can cross them)."""
        rows, cols = np.indices(self.shape)
        x, y = self.low[0] + (cols + 0.5) * RES, self.low[1] + (rows + 0.5) * RES
        room = self.scene.room
        out = (x < room.lo[0] - RES) | (x > room.hi[0] + RES) | (y < room.lo[1] - RES) | (y > room.hi[1] + RES)
        for b in self.scene.boxes:
            if b.hi[2] >= band[0] and b.lo[2] <= band[1]:
                out |= (x > b.lo[0] + RES) & (x < b.hi[0] - RES) & (y > b.lo[1] + RES) & (y < b.hi[1] - RES)
        return out

    def distance(self, band) -> np.ndarray:
        """Chebyshev distance (cells) of every cell to true structure."""
        return cv2.distanceTransform(1 - self.structure(band), cv2.DIST_C, 3)

    def at(self, image: np.ndarray, xy, off=np.inf) -> np.ndarray:
        (col_row, ok), out = self.index(xy), np.full(len(xy), off)
        out[ok] = image[col_row[ok, 1], col_row[ok, 0]]
        return out


def centres(grid, value: int) -> np.ndarray:
    rows, cols = np.nonzero(grid.cells == value)
    return np.stack([grid.origin_xy_yaw[0] + (cols + 0.5) * grid.resolution,
                     grid.origin_xy_yaw[1] + (rows + 0.5) * grid.resolution], axis=1)


def values_at(grid, xy_map) -> np.ndarray:
    col_row = np.floor((xy_map - grid.origin_xy_yaw[:2]) / grid.resolution).astype(int)
    rows, cols = grid.cells.shape
    ok = (col_row >= 0).all(axis=1) & (col_row[:, 0] < cols) & (col_row[:, 1] < rows)
    out = np.full(len(xy_map), UNKNOWN)
    out[ok] = grid.cells[col_row[ok, 1], col_row[ok, 0]]
    return out


def move_xy(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ T[:2, :2].T + T[:2, 3]


def exact_depth_grid(seq, stamps_ns, band):
    """The grid of the keyframes' exact depth (every 4th pixel) and ground-truth poses, world frame."""
    from g3t_ros.eval.pointcloud import unproject_depth
    from g3t_ros.mapping.grid import GridConfig, grid_from_rays

    K = seq.K.copy()
    K[:2] /= 4
    points, origins, origin_of = [], [], []
    for k, i in enumerate(np.searchsorted(seq.stamps_ns, stamps_ns)):
        xyz, _ = unproject_depth(seq.render(i)[1][::4, ::4], K, seq.T_world_cam[i])
        points.append(xyz)
        origins.append(seq.T_world_cam[i, :3, 3])
        origin_of.append(np.full(len(xyz), k))
    points = np.concatenate(points)
    config = GridConfig(floor_z="0.0", min_height=band[0], max_height=band[1])
    return grid_from_rays(points, np.array(origins), points, np.concatenate(origin_of), config)


def test_the_grid_of_a_mapped_sequence_meets_the_targets(mapped):
    seq, mapper = mapped
    grid = mapper.grid()
    cfg = mapper.config.grid
    T_world_map = world_from_map(seq, mapper)
    T_map_world = np.linalg.inv(T_world_map)
    world = WorldCells(seq.scene)
    floor_error = grid.floor_z + T_world_map[2, 3]  # the world floor is z = 0
    assert abs(floor_error) <= 0.02

    occupied_world = move_xy(T_world_map, centres(grid, OCCUPIED))
    precision = np.mean(world.at(world.distance((cfg.min_height, cfg.max_height)), occupied_world) <= 2)

    exact = exact_depth_grid(seq, mapper.trajectory().stamps_ns, ROBOT_BAND)
    observed = centres(exact, OCCUPIED)
    exact_on_structure = np.mean(world.at(world.distance(ROBOT_BAND), observed) <= 1)
    mapped_there = values_at(grid, move_xy(T_map_world, observed))
    recall, marked_free = np.mean(mapped_there == OCCUPIED), np.mean(mapped_there == FREE)

    cameras = values_at(grid, move_xy(T_map_world, seq.T_world_cam[np.searchsorted(
        seq.stamps_ns, mapper.trajectory().stamps_ns), :2, 3]))
    on_free = np.mean(cameras == FREE)
    free_world = move_xy(T_world_map, centres(grid, FREE))
    free_in_solid = np.mean(world.at(world.solid((cfg.min_height, cfg.max_height)), free_world, off=1) > 0)
    print(f"\noccupancy grid {grid.cells.shape}, floor {grid.floor_z:.3f} m (error {floor_error * 1e3:.1f} mm): "
          f"{len(occupied_world)} occupied, {len(free_world)} free cells\n"
          f"occupied precision {precision:.3f} (within 2 cells of true structure)\n"
          f"obstacle recall {recall:.3f}, marked free {marked_free:.3f} (of {len(observed)} observed obstacle cells "
          f"at 0.2-1.0 m; exact-depth grid on structure {exact_on_structure:.3f})\n"
          f"cameras on free cells {on_free:.3f} ({len(cameras)} keyframes); free cells inside furniture or "
          f"outside the room {free_in_solid:.3f}\n{mapper.grid_builder.last_refresh}")
    assert exact_on_structure >= 0.99  # the reference itself
    assert len(observed) >= 300 and len(occupied_world) >= 300
    assert precision >= 0.9   # 1.000 measured
    assert recall >= 0.7      # 0.922 measured
    assert marked_free <= 0.05  # 0.033 measured
    assert on_free >= 0.9     # 1.000 measured
    assert free_in_solid <= 0.01  # 0.003 measured
