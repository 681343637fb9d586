"""The occupancy grid of the z-up map, as Nav2 reads it (``nav_msgs/OccupancyGrid``).

A cell is

* occupied (100): at least ``min_points`` map points lie in it within the height band
  floor_z + min_height <= z <= floor_z + max_height (what a ground robot of that height hits);
* free (0): not occupied, and a camera ray crossed it inside the band, or ended on the floor in it
  (``grid_rays``);
* unknown (-1): everything else.

Conventions (those of ``g3t_ros.io.nav2_map.OccupancyGrid``): cells (rows, cols) int8, row-major
from the origin cell, row 0 = the lowest y, column 0 = the lowest x (map frame, REP-103 z up,
metres); ``origin_xy_yaw`` the map-frame pose of cell (0, 0)'s outer corner, yaw 0 (the grid's
axes are the map's), on a multiple of the resolution, so that cells stay put as the map grows;
``floor_z`` the floor's height in the map frame.  The grid covers the map points and the cameras
with a margin of ``MARGIN_CELLS`` cells, at most ``max_size_m`` on a side (around the cameras).

The floor is given (``floor_z``, metres as a string) or estimated: the lowest dense horizontal
layer of map points below the cameras (``estimate_floor_z``).

Chunk frames are gravity-aligned, so an optimisation moves a chunk's points and rays in the map
only by yaw, translation and scale about the vertical.  ``MapGrid`` (the mapper's) therefore casts
each chunk's rays once, from the chunk store's pointmaps and camera poses, and keeps their 2-D
segments and the cells they cross; a refresh pastes those cells where the chunk's pose moved
them by less than a quarter of a cell, draws the moved segments again where it moved them more,
and casts the chunk again only when its vertical placement (height, tilt, scale) against the
band changed by more than half a cell at any of its points.  The map points are binned afresh at
each refresh.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from g3t_ros.io.nav2_map import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from g3t_ros.mapping.chunk_store import ChunkStore, StoredChunk
from g3t_ros.mapping.grid_rays import FreeRays, cast_free_rays, draw_free_rays
from g3t_ros.mapping.map_assembly import MapAssembly, confident, finite_rows, transform_points
from g3t_ros.settings import at_least, positive, setting, validate

MARGIN_CELLS = 5
FLOOR_BIN_M = 0.02        # histogram bin of the floor estimate
FLOOR_PEAK_FRACTION = 0.3  # the floor: the lowest bin holding this fraction of the fullest bin's points
FLOOR_SEARCH_M = 10.0     # ... among the points at most this far below the lowest camera
FLOOR_MAX_POINTS = 250_000  # ... of at most this many points, evenly spaced in the cloud


def _floor_setting(value: str) -> str | None:
    if value == "auto":
        return None
    try:
        height = float(value)
    except ValueError:
        return "must be auto or a height in metres as a string, e.g. '-1.2'"
    return None if math.isfinite(height) else "must be finite"


@dataclass
class GridConfig:
    """Occupancy-grid parameters (the mapper's ``grid_*`` parameters; see the module docstring).  All
    are live: a running mapper node builds its grid afresh with new values."""

    resolution: float = setting(0.05, "Occupancy grid: cell edge (map metres).", positive, live=True)
    floor_z: str = setting("auto", "Occupancy grid: floor height in the map frame, auto (estimated: the lowest "
                           "dense horizontal layer of map points below the cameras) or metres as a string, e.g. "
                           "'-1.2' (on the command line -p grid_floor_z:=\"'-1.2'\").", _floor_setting, live=True)
    min_height: float = setting(0.1, "Occupancy grid: map points from this height above the floor (m) up to "
                                "max_height are obstacles; lower ones are floor a ground robot drives over.",
                                positive, live=True)
    max_height: float = setting(2.0, "Occupancy grid: map points above this height over the floor (m) are not "
                                "obstacles (what the robot passes under: Nav2's obstacle layer default, 2 m).",
                                positive, live=True)
    min_points: int = setting(3, "Occupancy grid: map points in the height band that make a cell occupied.",
                              at_least(1), live=True)
    ray_stride: int = setting(2, "Occupancy grid: cast every n-th pixel row and column of the stored chunk "
                              "pointmaps as a ray (they hold every 4th image pixel at the default strides).",
                              at_least(1), live=True)
    ray_angle_deg: float = setting(1.0, "Occupancy grid: azimuth bin of the rays (degrees; ray_stride 2 casts rays "
                                   "about 0.9 deg apart); per camera and bin only the ray reaching farthest inside "
                                   "the height band is drawn.", positive, live=True)
    max_size_m: float = setting(200.0, "Occupancy grid: largest side (m); a wider map is cut to this around the "
                                "cameras.", positive, live=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.min_height >= self.max_height:
            raise ValueError(f"grid min_height ({self.min_height}) must be below max_height ({self.max_height})")

    @property
    def given_floor_z(self) -> float | None:
        """``floor_z`` in metres, None for auto."""
        return None if self.floor_z == "auto" else float(self.floor_z)

    def band(self, floor_z: float) -> tuple[float, float]:
        """(lo, hi) map z of the obstacle band above a floor at ``floor_z``."""
        return floor_z + self.min_height, floor_z + self.max_height


def estimate_floor_z(z_map: np.ndarray, camera_z: np.ndarray) -> float | None:
    """The floor's height (map z, metres): among (at most FLOOR_MAX_POINTS evenly spaced of) the
    points below the lowest camera (at most FLOOR_SEARCH_M below it; without cameras, or no point
    below them, the lowest FLOOR_SEARCH_M of all points), in a histogram of FLOOR_BIN_M bins
    smoothed over three, the lowest bin holding FLOOR_PEAK_FRACTION of the fullest one's points,
    climbed to its peak: the mean of the points within a bin of that peak.  None without finite
    points."""
    z = np.asarray(z_map, dtype=np.float32).reshape(-1)
    z = z[::-(-len(z) // FLOOR_MAX_POINTS) or 1]
    if not np.isfinite(z).all():
        z = z[np.isfinite(z)]
    camera_z = np.asarray(camera_z, dtype=np.float64).reshape(-1)
    camera_z = camera_z[np.isfinite(camera_z)]
    if z.size == 0:
        return None
    below = z[:0]
    if camera_z.size:
        top = float(camera_z.min())
        below = z[(z < top) & (z >= top - FLOOR_SEARCH_M)]
    if below.size == 0:
        below = z[z <= z.min() + FLOOR_SEARCH_M]
    lowest = float(below.min())
    bins = ((below - lowest) * (1.0 / FLOOR_BIN_M)).astype(np.int64)
    counts = np.bincount(bins)
    sums = np.bincount(bins, weights=below)
    smooth = np.convolve(counts, [0.25, 0.5, 0.25], mode="same")
    peak = int(np.flatnonzero(smooth >= FLOOR_PEAK_FRACTION * smooth.max())[0])
    while peak + 1 < len(smooth) and smooth[peak + 1] > smooth[peak]:
        peak += 1
    near = slice(max(peak - 1, 0), peak + 2)
    return float(sums[near].sum() / counts[near].sum())


@dataclass(frozen=True)
class GridLayout:
    """Where the cells are: cell (0, 0)'s outer corner at ``origin_xy`` (map x, y, metres), ``rows``
    along y and ``cols`` along x of ``resolution`` metres; ``cut``: narrower than the points it
    was made to cover (``max_size_m``)."""

    origin_xy: tuple[float, float]
    rows: int
    cols: int
    resolution: float
    cut: bool = True

    @classmethod
    def covering(cls, xy_parts: list[np.ndarray], centre_xy: np.ndarray | None, resolution: float,
                 max_size_m: float, margin_cells: int = MARGIN_CELLS) -> "GridLayout":
        """The cells covering columns x, y of the arrays ``xy_parts`` ((P, >= 2), finite) with
        ``margin_cells`` to spare, at most ``max_size_m`` on a side around ``centre_xy`` (default:
        the middle)."""
        parts = [xy for xy in xy_parts if len(xy)]
        low = np.array([min(float(xy[:, k].min()) for xy in parts) for k in (0, 1)]) if parts else np.zeros(2)
        high = np.array([max(float(xy[:, k].max()) for xy in parts) for k in (0, 1)]) if parts else np.zeros(2)
        low, high = low - margin_cells * resolution, high + margin_cells * resolution
        centre = (low + high) / 2 if centre_xy is None else np.asarray(centre_xy, np.float64)
        too_wide = high - low > max_size_m
        low = np.where(too_wide, centre - max_size_m / 2, low)
        high = np.where(too_wide, centre + max_size_m / 2, high)
        origin = np.round(np.floor(low / resolution) * resolution, 9)  # no 2.4000000000000004 in map.yaml
        cols, rows = np.maximum(np.ceil((high - origin) / resolution - 1e-9), 1).astype(int)
        return cls((float(origin[0]), float(origin[1])), int(rows), int(cols), float(resolution), bool(too_wide.any()))

    def to_cells(self) -> np.ndarray:
        """(2, 3) affine map from map x, y (metres) to continuous (column, row) cell coordinates."""
        r = self.resolution
        return np.array([[1 / r, 0.0, -self.origin_xy[0] / r], [0.0, 1 / r, -self.origin_xy[1] / r]])

    def band_counts(self, xyz_map: np.ndarray, band: tuple[float, float]) -> np.ndarray:
        """(rows, cols) int64: how many of the points (M, 3) with band[0] <= z <= band[1] lie in each
        cell (points off the grid are left out; an uncut layout covers the points it was made for).
        Columns are gathered one by one (2.5x faster here than gathering rows)."""
        z = xyz_map[:, 2]
        inside = z >= band[0]
        inside &= z <= band[1]
        scale = np.float32(1.0 / self.resolution)
        col = (xyz_map[inside, 0] - np.float32(self.origin_xy[0])) * scale
        row = (xyz_map[inside, 1] - np.float32(self.origin_xy[1])) * scale
        if self.cut:
            on_grid = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
            col, row = col[on_grid], row[on_grid]
        flat = row.astype(np.int32) * np.int32(self.cols) + col.astype(np.int32)  # truncation = floor here
        return np.bincount(flat, minlength=self.rows * self.cols).reshape(self.rows, self.cols)

    def grid(self, counts: np.ndarray | None, free: np.ndarray | None, min_points: int,
             floor_z: float | None) -> OccupancyGrid:
        """The OccupancyGrid of these cells: occupied where ``counts`` >= ``min_points``; free where
        ``free`` is set and ``counts`` is 0 (a cell holding fewer band points is unknown, never
        free); else unknown (all unknown when both are None)."""
        cells = np.full((self.rows, self.cols), UNKNOWN, np.int8)
        if free is not None:
            cells[(free > 0) & (True if counts is None else counts == 0)] = FREE
        if counts is not None:
            cells[counts >= min_points] = OCCUPIED
        return OccupancyGrid(cells, self.resolution, (*self.origin_xy, 0.0), floor_z)


def grid_from_rays(xyz_map: np.ndarray, origins: np.ndarray, endpoints: np.ndarray, origin_of: np.ndarray,
                   config: GridConfig) -> OccupancyGrid:
    """The grid of a cloud and rays given as arrays in the map frame: points ``xyz_map`` (M, 3),
    rays from ``origins`` (V, 3) to ``endpoints`` (N, 3) (``origin_of`` (N,): each ray's origin).
    What ``MapGrid.refresh`` computes from a mapper, for clouds of any other source (a ground
    truth from exact depth)."""
    xyz_map = _finite_points(np.asarray(xyz_map, np.float32).reshape(-1, 3))
    origins = np.asarray(origins, np.float32).reshape(-1, 3)
    cameras = _finite_points(origins)
    floor_z = config.given_floor_z
    if floor_z is None:
        floor_z = estimate_floor_z(xyz_map[:, 2], cameras[:, 2])
    layout = GridLayout.covering([xyz_map, cameras], _centre(cameras), config.resolution, config.max_size_m)
    if floor_z is None:
        return layout.grid(None, None, config.min_points, None)
    band = config.band(floor_z)
    rays = cast_free_rays(origins, endpoints, origin_of, band, floor_z, config.resolution,
                          math.radians(config.ray_angle_deg))
    free = np.zeros((layout.rows, layout.cols), np.uint8)
    draw_free_rays(free, rays, layout.to_cells())
    return layout.grid(layout.band_counts(xyz_map, band), free, config.min_points, floor_z)


def _squared_norms(xyz: np.ndarray) -> np.ndarray:
    return xyz[:, 0] ** 2 + xyz[:, 1] ** 2 + xyz[:, 2] ** 2


def _finite_points(xyz: np.ndarray) -> np.ndarray:
    """The rows of (M, 3) points with finite coordinates (the array itself when all are)."""
    return xyz if np.isfinite(xyz).all() else xyz[finite_rows(xyz)]


def _centre(xyz: np.ndarray) -> np.ndarray | None:
    """The middle of the x, y bounds of finite points (N, 3), None for none."""
    return (xyz[:, :2].min(axis=0) + xyz[:, :2].max(axis=0)) / 2 if len(xyz) else None


@dataclass
class _CastChunk:
    """A chunk's free space: its rays cast at pose ``T_cast`` with the band's bottom at ``band_lo``
    (map z); ``radius``: the largest distance of their points from the chunk origin (chunk units);
    ``rays`` their 2-D segments and ``free`` (cells of ``layout``, map-aligned) the cells they
    cross, both placed by the chunk's pose ``T_drawn``."""

    T_cast: np.ndarray
    band_lo: float
    radius: float
    T_drawn: np.ndarray
    rays: FreeRays
    layout: GridLayout
    free: np.ndarray


class MapGrid:
    """The occupancy grid of a mapper's map, refreshed from its chunk store (rays: every kept
    frame's camera centre to its confident stored points, sequential chunks only, as the map),
    its map assembly (obstacles) and the chunk poses.  ``conf_rel`` / ``conf_min``: the map's
    confidence rule (``confident``).

    Between refreshes it keeps each chunk's free rays (2-D segments) and the cells they cross (a
    small raster of cells aligned with the map's).  At a refresh a chunk whose pose moved its
    cells by less than a quarter of a cell pastes its raster (nearest cell), one that moved more
    draws its segments again at the new pose, and one whose vertical placement against the band
    changed by more than half a cell at any of its points is cast again from the store."""

    def __init__(self, config: GridConfig, conf_rel: float, conf_min: float):
        self.config, self.conf_rel, self.conf_min = config, conf_rel, conf_min
        self._cast: dict[int, _CastChunk] = {}
        self.last_refresh: dict = {}

    @property
    def nbytes(self) -> int:
        """Bytes of what it keeps between refreshes (segments and rasters)."""
        return sum(c.free.nbytes + c.rays.nbytes for c in self._cast.values())

    def refresh(self, store: ChunkStore, assembly: MapAssembly, T_map_chunk: dict[int, np.ndarray]) -> OccupancyGrid:
        """The grid of the map placed by ``T_map_chunk`` (chunk id -> (4, 4) T_map_chunk).  Records
        in ``last_refresh`` its size, the chunks it cast and drew again and its timings (ms):
        placing the map and cameras, the floor estimate, layout + obstacle binning, casting,
        drawing moved chunks, pasting the free cells."""
        cfg = self.config
        clock = [time.perf_counter()]
        timings: dict[str, float] = {}

        def lap(name: str) -> None:
            clock.append(time.perf_counter())
            timings[name] = (clock[-1] - clock[-2]) * 1e3

        poses = {cid: np.asarray(T, np.float64) for cid, T in T_map_chunk.items() if np.isfinite(T).all()}
        chunks = {cid: c for cid, c in sorted(store.chunks.items()) if cid in poses and c.kind == "sequential"}
        self._cast = {cid: cast for cid, cast in self._cast.items() if cid in chunks}
        xyz_map = _finite_points(assembly.xyz(poses))
        cameras = _finite_points(np.concatenate(
            [transform_points(poses[cid], c.T_chunk_cam[:, :3, 3].astype(np.float32)) for cid, c in chunks.items()])
            if chunks else np.zeros((0, 3), np.float32))
        lap("place_ms")
        floor_z = cfg.given_floor_z
        if floor_z is None:
            floor_z = estimate_floor_z(xyz_map[:, 2], cameras[:, 2])
        lap("floor_ms")
        layout = GridLayout.covering([xyz_map, cameras], _centre(cameras), cfg.resolution, cfg.max_size_m)
        self.last_refresh = {"chunks_cast": 0, "chunks_drawn": 0, "rows": layout.rows, "cols": layout.cols,
                             "points": len(xyz_map)}
        if floor_z is None:
            grid = layout.grid(None, None, cfg.min_points, None)
        else:
            band = cfg.band(floor_z)
            counts = layout.band_counts(xyz_map, band)
            lap("obstacles_ms")
            stale = [cid for cid in chunks
                     if cid not in self._cast or not self._level_as_cast(self._cast[cid], poses[cid], band)]
            for cid in stale:
                self._cast[cid] = self._cast_chunk(chunks[cid], poses[cid], band, floor_z)
            lap("cast_ms")
            moved = [cid for cid in chunks if _shift_cells(self._cast[cid], poses[cid]) > 0.25]
            for cid in moved:
                self._draw(self._cast[cid], poses[cid])
            lap("draw_ms")
            free = np.zeros((layout.rows, layout.cols), np.uint8)
            for cid in chunks:
                _paste(free, layout, self._cast[cid], poses[cid] @ np.linalg.inv(self._cast[cid].T_drawn))
            lap("paste_ms")
            grid = layout.grid(counts, free, cfg.min_points, floor_z)
            self.last_refresh.update(chunks_cast=len(stale), chunks_drawn=len(moved),
                                     segments=sum(len(c.rays) for c in self._cast.values()))
        timings["total_ms"] = (time.perf_counter() - clock[0]) * 1e3
        self.last_refresh["timings"] = timings
        return grid

    def _level_as_cast(self, cast: _CastChunk, T: np.ndarray, band: tuple[float, float]) -> bool:
        """Whether, at pose T, no point of the chunk moved by more than half a cell vertically
        against the band since the cast (a bound: height and band change + tilt and scale change x radius)."""
        vertical = (abs((T[2, 3] - cast.T_cast[2, 3]) - (band[0] - cast.band_lo))
                    + float(np.linalg.norm(T[2, :3] - cast.T_cast[2, :3])) * cast.radius)
        return vertical <= self.config.resolution / 2

    def _cast_chunk(self, chunk: StoredChunk, T: np.ndarray, band: tuple[float, float], floor_z: float) -> _CastChunk:
        """Cast the chunk's rays placed by T and draw them."""
        cfg = self.config
        pointmaps = chunk.points[:, ::cfg.ray_stride, ::cfg.ray_stride]
        points = pointmaps.reshape(-1, 3)
        keep = confident(points, chunk.conf[:, ::cfg.ray_stride, ::cfg.ray_stride].reshape(-1), self.conf_rel,
                         self.conf_min)
        origin_of = np.repeat(np.arange(len(chunk.kept)), pointmaps.shape[1] * pointmaps.shape[2])[keep]
        centres = chunk.T_chunk_cam[chunk.kept, :3, 3].astype(np.float32)
        endpoints = points[keep]
        rays = cast_free_rays(transform_points(T, centres), transform_points(T, endpoints), origin_of, band, floor_z,
                              cfg.resolution, math.radians(cfg.ray_angle_deg))
        radius = float(np.sqrt(max(_squared_norms(endpoints).max(initial=0.0),
                                   _squared_norms(centres).max(initial=0.0))))
        return _CastChunk(T.copy(), band[0], radius, T.copy(), rays, *self._raster(rays))

    def _draw(self, cast: _CastChunk, T: np.ndarray) -> None:
        """Move the chunk's segments to pose T and draw its cells there."""
        cast.rays = cast.rays.moved((T @ np.linalg.inv(cast.T_drawn))[:2, [0, 1, 3]])
        cast.layout, cast.free = self._raster(cast.rays)
        cast.T_drawn = T.copy()

    def _raster(self, rays: FreeRays) -> tuple[GridLayout, np.ndarray]:
        """(layout, uint8 cells) of map-aligned cells covering ``rays``, 1 where a segment crosses."""
        layout = GridLayout.covering([rays.origins, rays.ends], None, self.config.resolution, np.inf, margin_cells=1)
        free = np.zeros((layout.rows, layout.cols), np.uint8)
        draw_free_rays(free, rays, layout.to_cells())
        return layout, free


def _corners_moved(layout: GridLayout, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(corners, corners moved) (4, 2): map x, y of the layout's outer corners, and the same
    through the 2-D affine map A (2, 3)."""
    corners = np.array([[0.0, 0.0], [layout.cols, 0.0], [0.0, layout.rows], [layout.cols, layout.rows]])
    corners = corners * layout.resolution + layout.origin_xy
    return corners, corners @ A[:, :2].T + A[:, 2]


def _shift_cells(cast: _CastChunk, T: np.ndarray) -> float:
    """How far (cells) pose T moves the chunk's drawn cells in x, y from where they were drawn
    (the farthest-moved corner of their raster)."""
    corners, moved = _corners_moved(cast.layout, (T @ np.linalg.inv(cast.T_drawn))[:2, [0, 1, 3]])
    return float(np.abs(moved - corners).max() / cast.layout.resolution)


def _paste(free: np.ndarray, layout: GridLayout, cast: _CastChunk, move: np.ndarray) -> None:
    """OR a chunk's drawn free cells, moved in x, y by ``move`` (4, 4: its pose now times the
    inverse of its pose when drawn), into ``free`` (cells of ``layout``), nearest cell."""
    A = move[:2, [0, 1, 3]]  # map xy when drawn -> map xy now
    src = cast.layout
    cells = (_corners_moved(src, A)[1] - layout.origin_xy) / layout.resolution
    c0, r0 = np.maximum(np.floor(cells.min(axis=0)).astype(int), 0)
    c1, r1 = np.minimum(np.ceil(cells.max(axis=0)).astype(int), [layout.cols, layout.rows])
    if c1 <= c0 or r1 <= r0:
        return
    # destination pixel (x, y) of the ROI -> map xy now -> map xy when drawn -> source pixel
    res_dst, res_src = layout.resolution, src.resolution
    dst_to_now = np.array([[res_dst, 0.0, layout.origin_xy[0] + (c0 + 0.5) * res_dst],
                           [0.0, res_dst, layout.origin_xy[1] + (r0 + 0.5) * res_dst], [0.0, 0.0, 1.0]])
    now_to_drawn = np.linalg.inv(np.vstack([A, [0.0, 0.0, 1.0]]))
    drawn_to_src = np.array([[1 / res_src, 0.0, -src.origin_xy[0] / res_src - 0.5],
                             [0.0, 1 / res_src, -src.origin_xy[1] / res_src - 0.5], [0.0, 0.0, 1.0]])
    M = (drawn_to_src @ now_to_drawn @ dst_to_now)[:2]
    moved = cv2.warpAffine(cast.free, M, (int(c1 - c0), int(r1 - r0)), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    np.bitwise_or(free[r0:r1, c0:c1], moved, out=free[r0:r1, c0:c1])
