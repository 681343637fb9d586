"""The map as the browser gets it: decimated to a point cap, cut into fixed cubic tiles, and sent
again only tile by tile where it changed.

Decimation keeps every k-th point of the map in its own order, k the least power of two with
M / k <= ``max_points``, so at most ``max_points`` (and more than half as many) reach the
browser, and a map that only grew at its end (what the mapper publishes between optimisations:
the points already there unchanged, new ones appended) keeps the same points until it doubles.

Tiles are the cells of a fixed grid of ``tile_m`` cubes in the map frame; a tile is sent again
only when its points changed: a different count or colour, or any point more than
``tolerance_m`` from where it was sent.  Each tile goes out relative to its own corner, so
float16 positions (viser's default, 6 bytes a point) stay within 0.5 mm for tiles up to 2 m.

Units: metres in the map frame; colours (M, 3) uint8 RGB.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TileKey = tuple[int, int, int]
MAX_POINTS, TILE_M, TOLERANCE_M = 500_000, 2.0, 0.002  # the defaults of g3t view
BYTES_PER_POINT = 3 * 2 + 3  # float16 x, y, z + uint8 r, g, b


@dataclass
class Tile:
    """One tile as sent: origin (3,) float64, its corner in the map frame; xyz (n, 3) float32
    relative to the origin; rgb (n, 3) uint8."""

    origin: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray


@dataclass
class TileUpdate:
    """What one map update sends: the tiles to (re)draw and the keys of those to remove;
    points_in (the map's points), points_shown (after decimation) and bytes (the point payload
    of the changed tiles, BYTES_PER_POINT each)."""

    changed: dict[TileKey, Tile] = field(default_factory=dict)
    removed: list[TileKey] = field(default_factory=list)
    points_in: int = 0
    points_shown: int = 0

    @property
    def bytes(self) -> int:
        return BYTES_PER_POINT * sum(len(t.xyz) for t in self.changed.values())


def decimation_step(points: int, max_points: int) -> int:
    """k of the decimation (a power of two): every k-th point is kept, at most ``max_points``."""
    step = 1
    while -(-points // step) > max_points:
        step *= 2
    return step


def split_into_tiles(xyz: np.ndarray, rgb: np.ndarray, tile_m: float) -> dict[TileKey, Tile]:
    """Points (M, 3) and colours (M, 3) by tile, each tile's points in their input order."""
    if len(xyz) == 0:
        return {}
    keys = np.floor(xyz / np.float32(tile_m)).astype(np.int64)
    low = keys.min(axis=0)
    span = keys.max(axis=0) - low + 1
    flat = ((keys[:, 0] - low[0]) * span[1] + (keys[:, 1] - low[1])) * span[2] + (keys[:, 2] - low[2])
    order = np.argsort(flat, kind="stable")
    xyz, rgb, flat = xyz[order], rgb[order], flat[order]
    starts = np.flatnonzero(np.r_[True, flat[1:] != flat[:-1]])
    tiles = {}
    for first, last in zip(starts, np.r_[starts[1:], len(order)]):
        key = tuple(int(v) for v in keys[order[first]])
        origin = np.array(key, dtype=np.float64) * tile_m
        tiles[key] = Tile(origin, xyz[first:last] - origin.astype(np.float32), rgb[first:last])
    return tiles


def same_tile(a: Tile, b: Tile, tolerance_m: float) -> bool:
    """Same point count and colours, and no point further than ``tolerance_m`` (per axis) apart."""
    return (a.xyz.shape == b.xyz.shape and np.array_equal(a.rgb, b.rgb)
            and (a.xyz.size == 0 or float(np.max(np.abs(a.xyz - b.xyz))) <= tolerance_m))


class TiledCloud:
    """The tiles last sent, and the update that brings them to a new map (see the module
    docstring).  ``keep`` (optional, (M,) bool) leaves points out after the decimation (the
    viewer's height cut) without changing which points the decimation picks."""

    def __init__(self, max_points: int = MAX_POINTS, tile_m: float = TILE_M, tolerance_m: float = TOLERANCE_M):
        if max_points < 1 or tile_m <= 0 or tolerance_m < 0:
            raise ValueError(f"need max_points >= 1, tile_m > 0, tolerance_m >= 0; got {max_points}, {tile_m}, "
                             f"{tolerance_m}")
        self.max_points, self.tile_m, self.tolerance_m = max_points, tile_m, tolerance_m
        self.sent: dict[TileKey, Tile] = {}

    def update(self, xyz: np.ndarray, rgb: np.ndarray, keep: np.ndarray | None = None) -> TileUpdate:
        """The tiles to send for the map (M, 3) / (M, 3) uint8; remembers them as sent."""
        step = decimation_step(len(xyz), self.max_points)
        picked = np.arange(0, len(xyz), step)
        if keep is not None:
            picked = picked[keep[picked]]
        tiles = split_into_tiles(xyz[picked], rgb[picked], self.tile_m)
        update = TileUpdate(points_in=len(xyz), points_shown=len(picked))
        update.removed = [key for key in self.sent if key not in tiles]
        for key in update.removed:
            del self.sent[key]
        for key, tile in tiles.items():
            if key not in self.sent or not same_tile(self.sent[key], tile, self.tolerance_m):
                update.changed[key] = self.sent[key] = tile
        return update
