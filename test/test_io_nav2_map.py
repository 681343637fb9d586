"""Nav2 map_server files (map.yaml + map.pgm), built byte by byte here, read as OccupancyGrid."""
from __future__ import annotations

import math

import numpy as np
import pytest

from g3t_ros.io.nav2_map import FREE, OCCUPIED, UNKNOWN, Nav2MapError, read_nav2_map

# 4 columns x 3 rows as map_server writes them: first row = top of the map (largest y)
PGM_ROWS = [[0, 254, 205, 0],
            [254, 254, 254, 205],
            [0, 0, 254, 254]]


def write_map(folder, rows=PGM_ROWS, **yaml_keys):
    """map.pgm (binary P5, 8-bit) and map.yaml with map_server's usual keys, overridden by yaml_keys."""
    pixels = np.asarray(rows, np.uint8)
    (folder / "map.pgm").write_bytes(f"P5\n# CREATOR: test\n{pixels.shape[1]} {pixels.shape[0]}\n255\n".encode()
                                     + pixels.tobytes())
    keys = {"image": "map.pgm", "resolution": 0.05, "origin": "[1.0, -2.0, 0.0]", "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary", **yaml_keys}
    (folder / "map.yaml").write_text("".join(f"{k}: {v}\n" for k, v in keys.items()))
    return folder / "map.yaml"


def test_trinary_cells_are_bottom_row_first_as_occupancy_grid(tmp_path):
    grid = read_nav2_map(write_map(tmp_path, floor_z=0.25))
    # the image's last row is the grid's row 0 (lowest y)
    assert grid.cells.tolist() == [[OCCUPIED, OCCUPIED, FREE, FREE],
                                   [FREE, FREE, FREE, UNKNOWN],
                                   [OCCUPIED, FREE, UNKNOWN, OCCUPIED]]
    assert grid.cells.dtype == np.int8
    assert grid.resolution == 0.05 and grid.origin_xy_yaw == (1.0, -2.0, 0.0) and grid.floor_z == 0.25
    assert grid.size_m == pytest.approx((0.2, 0.15))


def test_unknown_205_reads_as_free_under_free_thresh_0_25_as_in_map_server(tmp_path):
    """205 is unknown only while free_thresh <= 1 - 205/255 = 0.196 (ROS 1 map_saver's value):
    map_server's p = 0.196 < 0.25 makes it free."""
    grid = read_nav2_map(write_map(tmp_path, free_thresh=0.25))
    assert UNKNOWN not in grid.cells and grid.cells[2, 2] == FREE


def test_floor_z_is_optional_and_origin_yaw_turns_the_grid(tmp_path):
    grid = read_nav2_map(write_map(tmp_path, origin=f"[1.0, -2.0, {math.pi / 2}]"))
    assert grid.floor_z is None
    T = grid.T_map_grid(0.3)
    # the grid's x axis (its columns) points along the map's y; its corner sits at (1, -2, 0.3)
    np.testing.assert_allclose(T @ [0.2, 0.0, 0.0, 1.0], [1.0, -1.8, 0.3, 1.0], atol=1e-12)


def test_negate_and_scale_modes(tmp_path):
    negated = read_nav2_map(write_map(tmp_path, negate=1))
    # with negate, p = v / 255: 0 is free, 254 and 205 (p = 0.80) occupied
    assert negated.cells[2].tolist() == [FREE, OCCUPIED, OCCUPIED, FREE]
    scaled = read_nav2_map(write_map(tmp_path, rows=[[0, 128, 254]], mode="scale"))
    p = (255 - 128) / 255  # between the thresholds: 99 (p - free) / (occupied - free)
    assert scaled.cells.tolist() == [[OCCUPIED, round(99 * (p - 0.196) / (0.65 - 0.196)), FREE]]


@pytest.mark.parametrize("keys, message", [
    ({"resolution": "-1"}, "resolution"),
    ({"origin": "[1.0, 2.0]"}, "origin"),
    ({"mode": "raw"}, "mode"),
    ({"free_thresh": 0.9}, "free_thresh"),
    ({"image": "missing.pgm"}, "cannot read the map image"),
])
def test_bad_files_are_one_line_errors(tmp_path, keys, message):
    with pytest.raises(Nav2MapError, match=message):
        read_nav2_map(write_map(tmp_path, **keys))


def test_missing_and_unreadable_yaml(tmp_path):
    with pytest.raises(Nav2MapError, match="not found"):
        read_nav2_map(tmp_path / "map.yaml")
    (tmp_path / "map.yaml").write_text("image: map.pgm\n")
    with pytest.raises(Nav2MapError, match="lacks resolution, origin"):
        read_nav2_map(tmp_path / "map.yaml")
    (tmp_path / "map.yaml").write_text("[1, 2")
    with pytest.raises(Nav2MapError, match="cannot read"):
        read_nav2_map(tmp_path / "map.yaml")


def test_written_maps_read_back_as_the_same_grid(tmp_path):
    from g3t_ros.io.nav2_map import OccupancyGrid, write_nav2_map

    cells = np.random.default_rng(0).choice(np.array([UNKNOWN, FREE, OCCUPIED], np.int8), size=(7, 11))
    grid = OccupancyGrid(cells, 0.05, (-1.25, 2.5, 0.0), floor_z=-1.375)
    path = write_nav2_map(tmp_path / "map.yaml", grid)
    back = read_nav2_map(path)
    assert np.array_equal(back.cells, cells) and back.resolution == 0.05
    assert back.origin_xy_yaw == (-1.25, 2.5, 0.0) and back.floor_z == -1.375
    import yaml

    doc = yaml.safe_load(path.read_text())
    assert doc == {"image": "map.pgm", "mode": "trinary", "resolution": 0.05, "origin": [-1.25, 2.5, 0.0],
                   "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "floor_z": -1.375}
    # the PGM: binary P5, first row = the top of the map (the grid's last row), 0 / 254 / 205
    data = (tmp_path / "map.pgm").read_bytes()
    assert data.startswith(b"P5\n") and b"\n11 7\n255\n" in data
    pixels = np.frombuffer(data[-77:], np.uint8).reshape(7, 11)
    assert np.array_equal(pixels, np.select([cells[::-1] == OCCUPIED, cells[::-1] == FREE], [0, 254], 205))


def test_a_grid_without_floor_writes_no_floor_z_and_an_empty_grid_is_refused(tmp_path):
    from g3t_ros.io.nav2_map import OccupancyGrid, write_nav2_map

    write_nav2_map(tmp_path / "map.yaml", OccupancyGrid(np.full((1, 1), UNKNOWN, np.int8), 0.1, (0.0, 0.0, 0.0)))
    assert "floor_z" not in (tmp_path / "map.yaml").read_text()
    assert read_nav2_map(tmp_path / "map.yaml").floor_z is None
    with pytest.raises(ValueError, match="at least one cell"):
        write_nav2_map(tmp_path / "empty.yaml", OccupancyGrid(np.zeros((0, 3), np.int8), 0.1, (0.0, 0.0, 0.0)))
