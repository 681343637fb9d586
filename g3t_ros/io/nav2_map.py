"""Nav2 ``map_server`` occupancy grids: ``map.yaml`` + its image (``map.pgm``), read as
``nav_msgs/OccupancyGrid`` holds them (``read_nav2_map``) and written (``write_nav2_map``).

``map.yaml`` keys: ``image`` (path, relative to the YAML's folder), ``resolution`` (m per cell),
``origin`` ([x, y, yaw]: the pose in the map frame of the lower-left corner of the image's
bottom-left cell; metres, radians), ``negate`` (0 / 1), ``occupied_thresh`` (0.65),
``free_thresh`` (0.25), ``mode`` (``trinary`` or ``scale``; default trinary) and, as
g3t_ros adds, the optional ``floor_z`` (the height of the grid in the map frame, metres).

The image's first row is the *top* of the map (largest y).  Each pixel's occupancy probability
is p = (255 - v) / 255 (v / 255 with ``negate: 1``), v the mean of its colour channels; with
``negate: 0`` a ``map.pgm`` has 0 = occupied, 254 = free, 205 = unknown.  As map_server:
``trinary``: p > occupied_thresh -> 100, p < free_thresh -> 0, else -1 (unknown);
``scale``: in between, 99 x (p - free_thresh) / (occupied_thresh - free_thresh) rounded.

Written files are trinary with ``free_thresh: 0.196`` (ROS 1 map_saver's value), not map_server's
0.25: an unknown pixel, 205, has p = 50 / 255 = 0.19608, which a free_thresh of 0.25 would read
as *free*.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass

import numpy as np

from g3t_ros.io.atomic import write_atomic
from g3t_ros.io.errors import InputError

UNKNOWN, FREE, OCCUPIED = -1, 0, 100
MODES = ("trinary", "scale")
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205  # map_saver's trinary pixels (negate 0)
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196  # what write_nav2_map writes (see the module docstring)


class Nav2MapError(InputError, ValueError):
    """A map.yaml (or its image) that is not a readable map_server occupancy grid."""


@dataclass
class OccupancyGrid:
    """cells (rows, cols) int8, row-major from the origin cell as nav_msgs/OccupancyGrid: row 0
    is the lowest y, values -1 unknown, 0 free, 100 occupied (0..100 in ``scale`` mode);
    resolution in m per cell; origin_xy_yaw the pose of cell (0, 0)'s outer corner in the map
    frame (m, m, rad); floor_z the grid's height in the map frame (m), None when the file does
    not say."""

    cells: np.ndarray
    resolution: float
    origin_xy_yaw: tuple[float, float, float]
    floor_z: float | None = None

    @property
    def size_m(self) -> tuple[float, float]:
        """(width along the grid's x, height along its y), metres."""
        return self.cells.shape[1] * self.resolution, self.cells.shape[0] * self.resolution

    def T_map_grid(self, z: float) -> np.ndarray:
        """(4, 4) pose of the grid's origin corner in the map frame at height ``z`` (the grid's x
        along its columns, y along its rows, z up)."""
        x, y, yaw = self.origin_xy_yaw
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:3, 3] = (x, y, z)
        return T


def _load_yaml(path: pathlib.Path) -> dict:
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise Nav2MapError(f"{path}: cannot read ({exc})") from None
    if not isinstance(doc, dict):
        raise Nav2MapError(f"{path}: expected a YAML mapping of map_server keys")
    return doc


def _number(doc: dict, key: str, path: pathlib.Path, default=None) -> float:
    value = doc.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise Nav2MapError(f"{path}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def _pixels(image_path: pathlib.Path) -> np.ndarray:
    """(rows, cols) float64 mean of the colour channels, 0..255, first row = top."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image_path) as img:
            rgb = np.asarray(img.convert("RGB"), dtype=np.float64)
    except (OSError, UnidentifiedImageError) as exc:
        raise Nav2MapError(f"{image_path}: cannot read the map image ({exc})") from None
    return rgb.mean(axis=2)


def occupancy_from_pixels(values: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float,
                          mode: str = "trinary") -> np.ndarray:
    """map_server's conversion of pixel values (first row = top) to OccupancyGrid cells (row 0 =
    bottom), int8; see the module docstring."""
    values = np.asarray(values, dtype=np.float64)
    p = values / 255.0 if negate else (255.0 - values) / 255.0
    cells = np.full(values.shape, UNKNOWN, np.int16)
    cells[p > occupied_thresh] = OCCUPIED
    cells[p < free_thresh] = FREE
    if mode == "scale":
        between = (p >= free_thresh) & (p <= occupied_thresh)
        cells[between] = np.round(99.0 * (p[between] - free_thresh) / (occupied_thresh - free_thresh))
    return cells[::-1].astype(np.int8)


def read_nav2_map(yaml_path: str | pathlib.Path) -> OccupancyGrid:
    """Read ``map.yaml`` and the image it names; Nav2MapError (one line) for anything unusable."""
    path = pathlib.Path(yaml_path)
    if not path.is_file():
        raise Nav2MapError(f"map file not found: {path}")
    doc = _load_yaml(path)
    missing = [k for k in ("image", "resolution", "origin") if k not in doc]
    if missing:
        raise Nav2MapError(f"{path}: lacks {', '.join(missing)}")
    resolution = _number(doc, "resolution", path)
    if resolution <= 0:
        raise Nav2MapError(f"{path}: 'resolution' must be > 0, got {resolution}")
    origin = doc["origin"]
    if (not isinstance(origin, (list, tuple)) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)):
        raise Nav2MapError(f"{path}: 'origin' must be [x, y, yaw], got {origin!r}")
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise Nav2MapError(f"{path}: 'mode' must be one of {', '.join(MODES)}, got {mode!r}")
    occupied = _number(doc, "occupied_thresh", path, 0.65)
    free = _number(doc, "free_thresh", path, 0.25)
    if not 0.0 <= free < occupied <= 1.0:
        raise Nav2MapError(f"{path}: need 0 <= free_thresh < occupied_thresh <= 1, got {free}, {occupied}")
    negate = doc.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise Nav2MapError(f"{path}: 'negate' must be 0 or 1, got {negate!r}")
    floor_z = _number(doc, "floor_z", path) if doc.get("floor_z") is not None else None
    image_path = path.parent / str(doc["image"])
    cells = occupancy_from_pixels(_pixels(image_path), bool(negate), occupied, free, mode)
    return OccupancyGrid(cells, resolution, tuple(float(v) for v in origin), floor_z)


def pixels_from_occupancy(cells: np.ndarray, occupied_thresh: float = OCCUPIED_THRESH,
                          free_thresh: float = FREE_THRESH) -> np.ndarray:
    """map_saver's trinary image (negate 0, first row = top) of OccupancyGrid cells (row 0 =
    bottom), uint8: 0 where the cell's occupancy (value / 100) > occupied_thresh, 254 where
    0 <= it < free_thresh, 205 else (unknown, -1, and values between the thresholds)."""
    cells = np.asarray(cells)
    p = cells.astype(np.float64) / 100.0
    pixels = np.full(cells.shape, PGM_UNKNOWN, np.uint8)
    pixels[(cells >= 0) & (p < free_thresh)] = PGM_FREE
    pixels[p > occupied_thresh] = PGM_OCCUPIED
    return pixels[::-1]


def write_nav2_map(yaml_path: str | pathlib.Path, grid: OccupancyGrid, image: str = "map.pgm") -> pathlib.Path:
    """Write ``grid`` as map_server reads it: ``image`` (binary 8-bit PGM beside the YAML, written
    first) and ``yaml_path`` (image, mode trinary, resolution, origin, negate 0, occupied_thresh
    0.65, free_thresh 0.196, and floor_z when known), each atomically.  Returns the YAML's path."""
    path = pathlib.Path(yaml_path)
    pixels = pixels_from_occupancy(grid.cells)
    if pixels.size == 0:
        raise ValueError("an occupancy grid needs at least one cell")
    header = f"P5\n# CREATOR: g3t_ros {grid.resolution:.3f} m/pix\n{pixels.shape[1]} {pixels.shape[0]}\n255\n"
    write_atomic(path.parent / image, lambda f: f.write(header.encode() + pixels.tobytes()))
    x, y, yaw = (float(v) for v in grid.origin_xy_yaw)
    lines = [f"image: {image}", "mode: trinary", f"resolution: {float(grid.resolution)!r}",
             f"origin: [{x!r}, {y!r}, {yaw!r}]", "negate: 0", f"occupied_thresh: {OCCUPIED_THRESH}",
             "# 0.196, not 0.25: an unknown pixel (205) has occupancy 50/255 = 0.19608, which 0.25 would read as free",
             f"free_thresh: {FREE_THRESH}"]
    if grid.floor_z is not None:
        lines.append(f"floor_z: {float(grid.floor_z)!r}  # g3t_ros: the grid's height in the map frame (m)")
    text = "\n".join(lines) + "\n"
    write_atomic(path, lambda f: f.write(text.encode()))
    return path
