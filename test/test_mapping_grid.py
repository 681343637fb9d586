"""The occupancy grid (g3t_ros.mapping.grid, grid_rays): closed-form answers on hand-built clouds
and rays, the floor, bad input, the mapper's grid following its chunk poses, persistence and the
Nav2 files of export().  Accuracy on a mapped synthetic sequence: test_mapping_grid_accuracy.py."""
from __future__ import annotations

import numpy as np
import pytest
from test_mapping_scenes import Scene  # noqa: E402  (test helper module)

from g3t_ros.io.nav2_map import FREE, OCCUPIED, UNKNOWN, read_nav2_map
from g3t_ros.mapping.grid import GridConfig, estimate_floor_z, grid_from_rays
from g3t_ros.mapping.map_assembly import transform_points
from g3t_ros.mapping.mapper import Mapper, MapperConfig
from g3t_ros.settings import settings_of

RES = 0.05


def cell_value(grid, x: float, y: float) -> int:
    """The grid's value at map point (x, y) (unknown off the grid)."""
    col = int(np.floor((x - grid.origin_xy_yaw[0]) / grid.resolution))
    row = int(np.floor((y - grid.origin_xy_yaw[1]) / grid.resolution))
    inside = 0 <= row < grid.cells.shape[0] and 0 <= col < grid.cells.shape[1]
    return int(grid.cells[row, col]) if inside else UNKNOWN


def cells_where(grid, value: int) -> set[tuple[int, int]]:
    """{(i, j)}: map cells (x in [i, i+1) x RES, y in [j, j+1) x RES) holding ``value``."""
    rows, cols = np.nonzero(grid.cells == value)
    i0, j0 = (round(v / grid.resolution) for v in grid.origin_xy_yaw[:2])
    return set(zip((cols + i0).tolist(), (rows + j0).tolist()))


def rays_to(points: np.ndarray, camera) -> tuple:
    """grid_from_rays' ray arguments: every point seen from one camera."""
    return np.asarray([camera], np.float32), points, np.zeros(len(points), np.int64)


def wall_at_x1(camera=(0.0, 0.0, 1.0)):
    """A wall at x = 1 m (|y| <= 0.5 m, 0 <= z <= 2 m, 1 cm spacing) seen by a camera at ``camera``."""
    y, z = np.meshgrid(np.arange(-50, 51) * 0.01, np.arange(0, 201) * 0.01)
    wall = np.stack([np.ones(y.size), y.ravel(), z.ravel()], axis=1).astype(np.float32)
    return wall, rays_to(wall, camera)


def test_a_wall_at_one_metre_is_occupied_and_the_cells_before_it_free():
    wall, rays = wall_at_x1()
    grid = grid_from_rays(wall, *rays, GridConfig(floor_z="0.0"))
    assert grid.floor_z == 0.0 and grid.cells.dtype == np.int8 and grid.origin_xy_yaw[2] == 0.0
    assert np.allclose(np.array(grid.origin_xy_yaw[:2]) / RES, np.round(np.array(grid.origin_xy_yaw[:2]) / RES))
    # occupied: exactly the column x in [1.00, 1.05) over the wall's y extent (y = 0.5 lies in cell 10)
    assert cells_where(grid, OCCUPIED) == {(20, j) for j in range(-10, 11)}
    # free: the cone between camera and wall, up to one cell short of it; nothing behind the wall
    free = cells_where(grid, FREE)
    inside_cone = {(i, j) for i in range(0, 19) for j in range(-10, 10)
                   if abs((j + 0.5) * RES) < 0.5 * (i + 0.5) * RES - RES}
    assert inside_cone <= free
    assert all(i <= 19 for i, _ in free)
    assert all(abs((j + 0.5) * RES) <= 0.5 * (i + 1) * RES + RES for i, j in free)  # within a cell of the cone
    assert cell_value(grid, -0.1, 0.0) == UNKNOWN and cell_value(grid, 1.15, 0.0) == UNKNOWN
    assert cell_value(grid, 0.5, 0.45) == UNKNOWN  # outside the cone
    # row 0 is the lowest y: the wall's lowest cell (y in [-0.5, -0.45)) is row 10 - origin
    j0 = round(grid.origin_xy_yaw[1] / RES)
    assert grid.cells[-10 - j0, 20 - round(grid.origin_xy_yaw[0] / RES)] == OCCUPIED


@pytest.mark.parametrize("case", ["camera above the band", "ceiling above the band"])
def test_rays_are_free_only_inside_the_height_band(case):
    x = np.arange(100, 301) * 0.01
    if case == "camera above the band":
        # camera at 3 m over floor points at x in [1, 3]: each ray enters the band (top 2 m) at a third of its
        # way, ends on the floor (which frees its cell): free from x = 1/3 to 3, unknown below the camera
        camera, z = (0.0, 0.0, 3.0), 0.0
        free_from, free_to = 1 / 3, 3.0
    else:
        # camera at 1 m under ceiling points at z = 3 m, x in [1, 3]: rays leave the band (2 m) half-way
        camera, z = (0.0, 0.0, 1.0), 3.0
        free_from, free_to = 0.0, 1.5
    points = np.stack([x, np.zeros_like(x), np.full_like(x, z)], axis=1).astype(np.float32)
    grid = grid_from_rays(points, *rays_to(points, camera), GridConfig(floor_z="0.0"))
    assert not (grid.cells == OCCUPIED).any()  # floor and ceiling are outside the band
    centres = np.arange(-10, 70) * RES + RES / 2
    values = np.array([cell_value(grid, c, 0.01) for c in centres])
    inside = (centres > free_from + RES) & (centres < free_to - RES)
    outside = (centres < free_from - RES) | (centres > free_to + RES)
    assert (values[inside] == FREE).all() and (values[outside] == UNKNOWN).all()


def test_floor_is_the_lowest_dense_layer_below_the_cameras():
    rng = np.random.default_rng(0)

    def layer(n, z, spread=0.003):
        return np.c_[rng.uniform(-3, 3, (n, 2)), rng.normal(z, spread, n)]

    walls = np.c_[rng.uniform(-3, 3, (3000, 2)), rng.uniform(-1.2, 1.4, 3000)]
    cloud = np.concatenate([layer(2000, -1.2), layer(800, -0.45), walls, layer(5000, 1.4),  # ceiling: the densest
                            layer(30, -1.9)])  # a few points below the floor (reflections)
    assert estimate_floor_z(cloud[:, 2], np.array([0.0, 0.1])) == pytest.approx(-1.2, abs=0.003)
    assert estimate_floor_z(cloud[:, 2], np.zeros(0)) == pytest.approx(-1.2, abs=0.003)  # no cameras: all points
    noisy = np.concatenate([layer(4000, -1.2, spread=0.02), walls])  # a depth sensor's floor, 2 cm noise
    assert estimate_floor_z(noisy[:, 2], np.zeros(1)) == pytest.approx(-1.2, abs=0.005)
    assert estimate_floor_z(np.zeros(0), np.zeros(1)) is None
    assert estimate_floor_z(np.array([np.nan, np.inf]), np.zeros(1)) is None


def test_a_given_floor_moves_the_band():
    rng = np.random.default_rng(1)
    low_box = np.c_[rng.uniform(0.5, 0.7, (500, 2)), rng.uniform(0.0, 0.05, 500)].astype(np.float32)
    floor = np.c_[rng.uniform(-1, 1, (4000, 2)), np.zeros(4000)].astype(np.float32)
    cloud = np.concatenate([floor, low_box])
    rays = rays_to(cloud, (0.0, 0.0, 1.0))
    estimated = grid_from_rays(cloud, *rays, GridConfig())
    assert estimated.floor_z == pytest.approx(0.0, abs=0.01)
    assert not (estimated.cells == OCCUPIED).any()  # 5 cm boxes are floor clutter under the 0.1 m band
    given = grid_from_rays(cloud, *rays, GridConfig(floor_z="-0.5"))
    assert given.floor_z == -0.5
    occupied = cells_where(given, OCCUPIED)  # 0.5 m above that floor both the floor and the box are obstacles
    assert (12, 12) in occupied and (0, 10) in occupied


def test_grid_config_checks_and_flattens_into_the_mapper_parameters():
    names = {s.name for s in settings_of(MapperConfig)}
    assert {"grid_resolution", "grid_floor_z", "grid_min_height", "grid_max_height", "grid_min_points",
            "grid_ray_stride", "grid_ray_angle_deg", "grid_max_size_m"} <= names
    cfg = MapperConfig.from_dict({"grid_floor_z": "-1.25", "grid_resolution": 0.1, "voxel_size": 0.03})
    assert cfg.grid.given_floor_z == -1.25 and cfg.grid.resolution == 0.1 and cfg.voxel_size == 0.03
    assert MapperConfig.from_dict(cfg.to_dict()) == cfg and cfg.to_dict()["grid_floor_z"] == "-1.25"
    assert GridConfig().given_floor_z is None and GridConfig().band(-1.0) == (-0.9, 1.0)
    for bad in ({"floor_z": "low"}, {"floor_z": "nan"}, {"resolution": 0.0}, {"min_height": 1.0, "max_height": 0.5}):
        with pytest.raises(ValueError):
            GridConfig(**bad)
    with pytest.raises(ValueError, match="floor_z"):
        MapperConfig.from_dict({"grid_floor_z": 1.0})  # a number must come as a string


def test_empty_and_non_finite_input_never_crash():
    for cfg in (GridConfig(), GridConfig(floor_z="0.0")):
        empty = grid_from_rays(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), cfg)
        assert empty.cells.size >= 1 and (empty.cells == UNKNOWN).all()
    assert empty.floor_z == 0.0
    grid = Mapper().grid()
    assert grid.cells.size >= 1 and (grid.cells == UNKNOWN).all() and grid.floor_z is None
    # NaN and infinite points, a NaN camera: the same grid as without them
    wall, (origins, endpoints, origin_of) = wall_at_x1()
    clean = grid_from_rays(wall, origins, endpoints, origin_of, GridConfig())
    bad = np.array([[np.nan, 0, 1], [np.inf, 0, 1], [0.5, -np.inf, 1]], np.float32)
    dirty = grid_from_rays(np.concatenate([wall, bad]), np.concatenate([origins, [[np.nan, 0, 1]]]),
                           np.concatenate([endpoints, bad, wall[:5]]),
                           np.concatenate([origin_of, [0, 0, 0], [1] * 5]), GridConfig())
    assert dirty.origin_xy_yaw == clean.origin_xy_yaw and np.array_equal(dirty.cells, clean.cells)
    # a far outlier does not blow the grid up
    far = grid_from_rays(np.concatenate([wall, [[1e9, 0, 1]]]), origins, endpoints, origin_of,
                         GridConfig(max_size_m=20.0))
    assert max(far.cells.shape) <= 20.0 / RES + 1 and (far.cells == OCCUPIED).sum() == (clean.cells == OCCUPIED).sum()


# ---------------------------------------------------------------- the mapper's grid

@pytest.fixture(scope="module")
def scene():
    return Scene(61)  # 3 chunks of 25 with overlap 7, a circle walk in a 12 m room


def _mapper(chunks, **cfg) -> Mapper:
    mapper = Mapper(MapperConfig(**{"align_stride": 1, "align_min_points": 100, **cfg}))
    for c in chunks:
        assert mapper.add_chunk(c).accepted
    return mapper


def _yaw_about(x: float, y: float, deg: float, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
    """A map-frame move: yaw by ``deg`` about (x, y), then translate by (dx, dy, dz)."""
    a = np.radians(deg)
    M = np.eye(4)
    M[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    M[:2, 3] = np.array([x, y]) - M[:2, :2] @ [x, y] + [dx, dy]
    M[2, 3] = dz
    return M


def _expected_occupied(mapper, poses, grid) -> set[tuple[int, int]]:
    """Cells holding >= min_points of the map's points within the band, placed by ``poses`` (numpy only)."""
    cfg = mapper.config.grid
    lo, hi = cfg.band(grid.floor_z)
    counts: dict[tuple[int, int], int] = {}
    for cid, (xyz, _) in mapper.assembly.clouds.items():
        p = transform_points(poses[cid], xyz)
        p = p[(p[:, 2] >= lo) & (p[:, 2] <= hi)]
        for key in zip(np.floor(p[:, 0] / RES).astype(int).tolist(), np.floor(p[:, 1] / RES).astype(int).tolist()):
            counts[key] = counts.get(key, 0) + 1
    return {k for k, n in counts.items() if n >= cfg.min_points}


def test_moving_a_chunk_moves_its_cells_and_matches_a_fresh_cast(scene):
    from g3t_ros.mapping.grid import MapGrid

    mapper = _mapper(scene.chunks())
    before = mapper.grid()
    assert mapper.grid_builder.last_refresh["chunks_cast"] == 3
    assert 1.4 < -before.floor_z < 1.6  # the room's floor, 1.5 m under the first camera
    assert cells_where(before, OCCUPIED) == _expected_occupied(mapper, mapper.chunk_poses(), before)
    # as a loop closure would: chunk 2 turns by 20 deg about a point and shifts by 0.4 m
    poses = mapper.chunk_poses()
    poses[2] = _yaw_about(1.0, -2.0, 20.0, dx=0.4) @ poses[2]
    moved = mapper.grid_builder.refresh(mapper.store, mapper.assembly, poses)
    assert mapper.grid_builder.last_refresh["chunks_cast"] == 0  # moved in 2-D, not cast again
    expected = _expected_occupied(mapper, poses, moved)
    assert cells_where(moved, OCCUPIED) == expected and expected != cells_where(before, OCCUPIED)
    fresh = MapGrid(mapper.config.grid, mapper.config.map_conf_rel, mapper.config.map_conf_min).refresh(
        mapper.store, mapper.assembly, poses)
    assert fresh.origin_xy_yaw == moved.origin_xy_yaw
    free_moved, free_fresh = cells_where(moved, FREE), cells_where(fresh, FREE)
    # its segments are drawn again where the chunk is now: a fresh cast's cells, up to which ray wins an azimuth bin
    assert len(free_moved ^ free_fresh) <= 0.01 * len(free_fresh)
    # the moved chunk's cameras stand on free cells where they are now
    T = poses[2] @ mapper.store.chunks[2].T_chunk_cam
    assert np.mean([cell_value(moved, *t[:2, 3]) == FREE for t in T]) >= 0.9
    # lifting a chunk by more than half a cell casts it again, the same as a fresh cast
    poses[1] = _yaw_about(0, 0, 0, dz=0.1) @ poses[1]
    lifted = mapper.grid_builder.refresh(mapper.store, mapper.assembly, poses)
    assert mapper.grid_builder.last_refresh["chunks_cast"] == 1
    fresh = MapGrid(mapper.config.grid, mapper.config.map_conf_rel, mapper.config.map_conf_min).refresh(
        mapper.store, mapper.assembly, poses)
    assert len(cells_where(lifted, FREE) ^ cells_where(fresh, FREE)) <= 0.01 * len(cells_where(fresh, FREE))
    # a move of a fifth of a cell only pastes the cells drawn before (nearest cell)
    poses[0] = _yaw_about(0, 0, 0, dx=0.01) @ poses[0]
    nudged = mapper.grid_builder.refresh(mapper.store, mapper.assembly, poses)
    assert mapper.grid_builder.last_refresh["chunks_cast"] == mapper.grid_builder.last_refresh["chunks_drawn"] == 0
    assert len(cells_where(nudged, FREE) ^ cells_where(lifted, FREE)) <= 0.01 * len(cells_where(lifted, FREE))


def test_a_loop_closure_moves_the_grid_onto_the_walls():
    """A drifting circle walk: the loop closure pulls the late chunks' walls back onto the true
    room walls (x = +-6 m and z = -6 m of the scene's gravity frame), in the grid too."""
    from test_mapping_scenes import chunk_frame_of

    from g3t_ros.mapping.frames import T_map_world

    loop_scene = Scene(169, seed=2)
    perturb = dict(noise=0.005, scale=0.01, drift_yaw_deg=3.0, drift_t=0.05)
    chunks = loop_scene.chunks(perturb, seed=4)
    n = len(loop_scene.stamps)
    loop = loop_scene.loop_chunk(100, np.arange(0, 3), np.arange(n - 3, n), noise=0.002)
    T_map_g = T_map_world(np.eye(3), np.zeros(3)) @ np.linalg.inv(chunk_frame_of(loop_scene.T_world_cam[0]))

    def on_walls(grid) -> float:
        """Fraction of occupied cells whose centre is within 2.5 cells of a true wall."""
        rows, cols = np.nonzero(grid.cells == OCCUPIED)
        xy = np.stack([grid.origin_xy_yaw[0] + (cols + 0.5) * RES, grid.origin_xy_yaw[1] + (rows + 0.5) * RES], 1)
        g = np.c_[xy, np.full(len(xy), grid.floor_z + 1.0), np.ones(len(xy))] @ np.linalg.inv(T_map_g).T
        to_wall = np.minimum(np.minimum(np.abs(g[:, 0] - 6.0), np.abs(g[:, 0] + 6.0)), np.abs(g[:, 2] + 6.0))
        return float(np.mean(to_wall <= 2.5 * RES))

    drifted = _mapper(chunks, fix_scale="false", loop_kernel_param=3.0)
    drifted_grid = drifted.grid()
    assert drifted.add_chunk(loop).optimized == "batch"
    closed_grid = drifted.grid()  # the same mapper: its cached rays move with the optimised poses
    print(f"occupied cells on the walls: {on_walls(drifted_grid):.3f} drifting, {on_walls(closed_grid):.3f} "
          "after the loop closure")
    # measured 0.59 -> 0.80 (the loop halves the trajectory error; chunk noise and scale errors stay)
    assert on_walls(closed_grid) >= 0.75 and on_walls(closed_grid) >= on_walls(drifted_grid) + 0.15


def test_save_load_gives_the_same_grid_and_export_writes_the_nav2_files(scene, tmp_path):
    mapper = _mapper(scene.chunks())
    grid = mapper.grid()
    mapper.save(tmp_path / "state")
    loaded = Mapper.load(tmp_path / "state")
    regrown = loaded.grid()  # nothing of the grid is saved: cast again from the loaded store
    assert loaded.grid_builder.last_refresh["chunks_cast"] == 3
    assert regrown.origin_xy_yaw == pytest.approx(grid.origin_xy_yaw) and regrown.floor_z == pytest.approx(
        grid.floor_z, abs=1e-6)
    assert np.mean(regrown.cells == grid.cells) >= 0.999  # poses re-solved on load: last bits may differ
    paths = mapper.export(tmp_path / "run")
    assert paths["grid"].name == "map.yaml" and paths["grid_image"].name == "map.pgm"
    read = read_nav2_map(paths["grid"])
    exported = mapper.grid()
    assert np.array_equal(read.cells, exported.cells) and read.resolution == RES
    assert read.origin_xy_yaw == pytest.approx(exported.origin_xy_yaw) and read.floor_z == pytest.approx(
        exported.floor_z)


def test_camera_chunks_mapped_in_sim3_get_a_grid(scene):
    """Chunks in their first camera's frame (no gravity): the map frame is still z up, the grid works."""
    from test_mapping_mapper import _as_camera_chunk

    mapper = _mapper([_as_camera_chunk(c) for c in scene.chunks()])
    assert mapper.group == "sim3"
    grid = mapper.grid()
    assert (grid.cells == OCCUPIED).sum() > 50 and (grid.cells == FREE).sum() > 500
    assert 1.4 < -grid.floor_z < 1.6

