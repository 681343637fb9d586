"""Free space of an occupancy grid: the cameras' rays inside the height band, in 2-D.

A ray runs from a camera centre (its *viewpoint*) to a point the camera saw.  Its part inside the
height band ``lo <= z <= hi`` (map frame, z up, metres) is free: nothing blocked the camera's view
there.  A ray that ends on the floor (within ``lo - floor_z`` of it) frees everything up to its end,
the floor cell it saw included; a ray that ends inside the band (on an obstacle) stops one cell
short of its end, so that it never frees the cell of what it saw.

``cast_free_rays`` clips every ray to the band and keeps, per viewpoint and azimuth bin
(``angle_step``), only the segment reaching farthest: rays of one viewpoint along one azimuth are
collinear in 2-D, so for a viewpoint inside the band (all its segments start at it) that segment
covers the others.  ``draw_free_rays`` draws them with OpenCV's C++ line drawing: the segments of
a viewpoint inside the band as one zig-zag polyline through it (viewpoint, end 1, viewpoint, end 2,
...; one polyline per viewpoint costs about what one two-point polyline costs, 0.3-0.9 us, far
more than its pixels), the others as two-point polylines.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from g3t_ros.mapping.map_assembly import finite_rows

SHIFT = 4  # fractional bits of the coordinates handed to cv2.polylines (1/16 cell)
_MAX_CELL = float(1 << 26)  # cell coordinates are clipped to +-this before the fixed-point cast


@dataclass
class FreeRays:
    """Free segments in the map frame's x, y (metres).

    origins (V, 2) float32: the viewpoints; fan (V,) bool: the viewpoint lies inside the band, so
    each of its segments starts at it; starts, ends (K, 2) float32: each segment's ends (a start
    equals its viewpoint when fan); origin_of (K,) int64, ascending: the viewpoint of each segment.
    """

    origins: np.ndarray
    fan: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    origin_of: np.ndarray

    def __len__(self) -> int:
        return int(self.ends.shape[0])

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.origins, self.fan, self.starts, self.ends, self.origin_of))

    def moved(self, A: np.ndarray) -> "FreeRays":
        """The same segments through the 2-D affine map ``A`` (2, 3): xy' = A[:, :2] xy + A[:, 2]."""
        A = np.asarray(A, dtype=np.float64)

        def move(xy):
            return (xy @ A[:, :2].T + A[:, 2]).astype(np.float32)

        return FreeRays(move(self.origins), self.fan, move(self.starts), move(self.ends), self.origin_of)


def cast_free_rays(origins: np.ndarray, endpoints: np.ndarray, origin_of: np.ndarray, band: tuple[float, float],
                   floor_z: float, resolution: float, angle_step: float) -> FreeRays:
    """The free segments of rays from ``origins`` (V, 3) to ``endpoints`` (N, 3) (map frame,
    metres; ``origin_of`` (N,): each endpoint's viewpoint), clipped to ``band`` = (lo, hi), one
    per viewpoint and azimuth bin of ``angle_step`` radians (see the module docstring).  Rays
    with a non-finite end are ignored."""
    origins = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
    endpoints = np.asarray(endpoints, dtype=np.float32).reshape(-1, 3)
    origin_of = np.asarray(origin_of, dtype=np.int64).reshape(-1)
    lo, hi = float(band[0]), float(band[1])
    fan = (origins[:, 2] >= lo) & (origins[:, 2] <= hi)
    ok = finite_rows(endpoints) & finite_rows(origins)[origin_of]
    if not ok.all():
        endpoints, origin_of = endpoints[ok], origin_of[ok]
    o = origins[origin_of]
    d = endpoints - o
    length_xy = np.hypot(d[:, 0], d[:, 1])
    z0, z1 = o[:, 2], endpoints[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):  # a level ray: +-inf inside / outside, NaN on the edge
        inverse_dz = np.float32(1.0) / d[:, 2]
        t_lo, t_hi = (lo - z0) * inverse_dz, (hi - z0) * inverse_dz
    dist0 = np.maximum(np.minimum(t_lo, t_hi), 0.0) * length_xy  # where the ray enters the band, 2-D
    dist1 = np.minimum(np.maximum(t_lo, t_hi), 1.0) * length_xy  # ... and where it leaves it
    in_band = (z1 >= lo) & (z1 <= hi)
    np.copyto(dist1, np.minimum(dist1, length_xy - resolution), where=in_band)  # one cell short of an obstacle
    np.copyto(dist1, length_xy, where=np.abs(z1 - floor_z) < lo - floor_z)  # to its end on the floor
    keep = dist1 > dist0
    idx = np.flatnonzero(keep)
    dx, dy, dist0, dist1 = d[idx, 0], d[idx, 1], dist0[idx], dist1[idx]
    bins = max(int(np.ceil(2 * np.pi / angle_step)), 1)
    azimuth_bin = np.minimum(((np.arctan2(dy, dx) + np.pi) * (bins / (2 * np.pi))).astype(np.int64), bins - 1)
    key = origin_of[idx] * bins + azimuth_bin
    farthest = np.full(len(origins) * bins, -np.inf, np.float32)
    np.maximum.at(farthest, key, dist1)
    nearest = np.full(len(origins) * bins, np.inf, np.float32)
    np.minimum.at(nearest, key, dist0)
    winners = np.flatnonzero(dist1 == farthest[key])
    keys, first = np.unique(key[winners], return_index=True)  # one ray per key, keys ascending
    rep = winners[first]
    unit = np.stack([dx[rep], dy[rep]], axis=1) / length_xy[idx[rep], None]
    o_xy = origins[keys // bins, :2]
    starts = o_xy + unit * nearest[keys, None]
    ends = o_xy + unit * farthest[keys, None]
    return FreeRays(origins[:, :2].copy(), fan, starts.astype(np.float32), ends.astype(np.float32), keys // bins)


def draw_free_rays(image: np.ndarray, rays: FreeRays, to_cells: np.ndarray) -> None:
    """Set to 1 every cell of ``image`` (rows = y, uint8) that a segment of ``rays`` crosses;
    ``to_cells`` (2, 3) maps map x, y (metres) to continuous cell coordinates (column, row: cell
    (0, 0) spans [0, 1) x [0, 1))."""
    if not len(rays):
        return
    A = np.asarray(to_cells, dtype=np.float64)

    def fixed(xy):  # OpenCV puts pixel j's centre at coordinate j: shift by half a cell
        cells = np.asarray(xy, np.float64) @ A[:, :2].T + (A[:, 2] - 0.5)
        return np.rint(np.clip(cells, -_MAX_CELL, _MAX_CELL) * (1 << SHIFT)).astype(np.int32)

    fan_segment = rays.fan[rays.origin_of]
    if fan_segment.any():
        of = rays.origin_of[fan_segment]
        zigzag = np.empty((2 * len(of), 2), np.int32)
        zigzag[0::2] = fixed(rays.origins[of])
        zigzag[1::2] = fixed(rays.ends[fan_segment])
        cuts = (2 * (np.flatnonzero(np.diff(of)) + 1)).tolist()
        polylines = [zigzag[a:b] for a, b in zip([0, *cuts], [*cuts, len(zigzag)])]  # np.split: 5x slower
        cv2.polylines(image, polylines, False, 1, 1, cv2.LINE_8, SHIFT)
    if not fan_segment.all():
        segments = np.stack([fixed(rays.starts[~fan_segment]), fixed(rays.ends[~fan_segment])], axis=1)
        cv2.polylines(image, segments, False, 1, 1, cv2.LINE_8, SHIFT)
