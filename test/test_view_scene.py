"""What ``g3t view`` sends the browser (no browser here): the map up to the cap, only the tiles
that changed, cameras and gravity frames, the occupancy grid; and the run folder it reads."""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.io.nav2_map import OccupancyGrid
from g3t_ros.view.tiles import TiledCloud, decimation_step


def room(points=30_000, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-3.0, -2.0, -1.0], [3.0, 2.0, 1.5], (points, 3)).astype(np.float32)
    return xyz, rng.integers(0, 256, (points, 3), dtype=np.uint8)


def assert_same_cloud(xyz, rgb, want_xyz, want_rgb, atol):
    """The clouds hold the same points in any order: each point within ``atol`` of its own
    counterpart (one to one), with the same colour."""
    from scipy.spatial import cKDTree

    assert len(xyz) == len(want_xyz)
    distance, index = cKDTree(want_xyz).query(xyz)
    assert distance.max() <= atol and len(np.unique(index)) == len(index)
    np.testing.assert_array_equal(rgb, want_rgb[index])


def union(tiles):
    xyz = np.concatenate([t.origin + t.xyz.astype(np.float64) for t in tiles.values()])
    return xyz, np.concatenate([t.rgb for t in tiles.values()])


def test_decimation_step_is_a_power_of_two_under_the_cap():
    assert [decimation_step(m, 100) for m in (0, 100, 101, 200, 201, 1000)] == [1, 1, 2, 2, 4, 16]


def test_tiles_hold_the_decimated_map_and_only_changes_go_out_again():
    xyz, rgb = room()
    cloud = TiledCloud(max_points=10_000, tile_m=1.0)
    first = cloud.update(xyz, rgb)
    assert first.points_shown == len(xyz[::4]) <= 10_000 and not first.removed
    assert_same_cloud(*union(first.changed), xyz[::4], rgb[::4], atol=1e-6)
    # a new chunk appended in one corner: only the tiles it touches go out again
    extra = np.random.default_rng(1).uniform([2.1, 1.1, 0.1], [2.9, 1.9, 0.9], (400, 3)).astype(np.float32)
    grown = np.concatenate([xyz, extra]), np.concatenate([rgb, np.zeros((400, 3), np.uint8)])
    update = cloud.update(*grown)
    assert list(update.changed) == [(2, 1, 0)] and update.bytes == 9 * len(update.changed[(2, 1, 0)].xyz)
    assert_same_cloud(*union(cloud.sent), grown[0][::4], grown[1][::4], atol=1e-6)
    # moved by less than the tolerance: only the tiles that points entered or left; by 1 cm: every tile
    moved = grown[0] + np.float32(0.001)
    key_of = lambda p: [tuple(k) for k in np.floor(p[::4] / 1.0).astype(int)]  # noqa: E731
    crossed = {k for a, b in zip(key_of(grown[0]), key_of(moved)) if a != b for k in (a, b)}
    changed = cloud.update(moved, grown[1]).changed
    assert crossed and set(changed) == crossed
    assert len(cloud.update(grown[0] + np.float32(0.01), grown[1]).changed) == len(cloud.sent)
    # the points of a region gone: its tiles are removed
    keep = grown[0][:, 0] < 0
    update = cloud.update(grown[0], grown[1], keep)
    assert update.removed and all(key[0] < 0 for key in cloud.sent) and update.points_shown == keep[::4].sum()


@pytest.fixture
def viser_server():
    from g3t_ros.view.server import start_server, stop_server

    server = start_server("127.0.0.1", 0, "test")
    yield server
    stop_server(server)


def recording(monkeypatch, api, method: str) -> list[dict]:
    """Every call of ``api.method`` (keyword arguments, positional ones as arg0, arg1, ...)."""
    calls, original = [], getattr(api, method)

    def record(*args, **kwargs):
        calls.append({**{f"arg{i}": a for i, a in enumerate(args)}, **kwargs})
        return original(*args, **kwargs)

    monkeypatch.setattr(api, method, record)
    return calls


def test_the_server_sends_the_map_it_was_given_up_to_the_cap(viser_server, monkeypatch):
    from g3t_ros.view.scene import ViewScene

    clouds = recording(monkeypatch, viser_server.scene, "add_point_cloud")
    xyz, rgb = room()
    scene = ViewScene(viser_server, max_points=8_000, tile_m=2.0)
    update = scene.show_map(xyz, rgb)
    step = decimation_step(len(xyz), 8_000)
    assert len(clouds) == len(update.changed) and update.points_shown == len(xyz[::step]) <= 8_000
    sent_xyz = np.concatenate([np.asarray(c["position"]) + c["arg1"].astype(np.float16).astype(np.float64)
                               for c in clouds])
    sent_rgb = np.concatenate([c["arg2"] for c in clouds])
    assert all(c["precision"] == "float16" for c in clouds)
    assert_same_cloud(sent_xyz, sent_rgb, xyz[::step], rgb[::step], atol=1e-3)  # float16 in a 2 m tile


def test_cameras_gravity_frames_and_grid(viser_server, monkeypatch):
    from g3t_ros.view.scene import ViewScene

    frustums = recording(monkeypatch, viser_server.scene, "add_camera_frustum")
    axes = recording(monkeypatch, viser_server.scene, "add_batched_axes")
    images = recording(monkeypatch, viser_server.scene, "add_image")
    scene = ViewScene(viser_server)
    scene.show_map(*room())
    n = 50
    T = np.tile(np.eye(4), (n, 1, 1))
    pitch = np.radians(20.0)  # optical cameras looking along +x, tilted 20 deg down
    forward, down = np.array([np.cos(pitch), 0, -np.sin(pitch)]), np.array([-np.sin(pitch), 0, -np.cos(pitch)])
    T[:, :3, :3] = np.column_stack([np.cross(down, forward), down, forward])
    T[:, 1, 3] = np.linspace(0.0, 2.0, n)
    scene.show_trajectory(T)
    assert 2 <= len(frustums) <= n and frustums[-1]["position"].tolist() == T[-1, :3, 3].tolist()
    gravity = axes[-1]
    assert len(gravity["arg1"]) == len(frustums)
    R = np.array([_matrix(q) for q in gravity["arg1"]])
    np.testing.assert_allclose(R[:, :, 1], [[0, 0, -1]] * len(R), atol=1e-6)  # y along gravity: tilt removed
    np.testing.assert_allclose(R[:, :, 2], [[1, 0, 0]] * len(R), atol=1e-6)   # the heading kept
    cells = np.zeros((20, 40), np.int8)
    cells[:, :20] = 100
    scene.show_grid(OccupancyGrid(cells, 0.1, (1.0, 2.0, 0.0), floor_z=-0.5))
    image = images[-1]
    assert (image["arg2"], image["arg3"]) == (pytest.approx(4.0), pytest.approx(2.0))
    np.testing.assert_allclose(image["position"], [3.0, 3.0, -0.5])
    assert image["arg1"][0, 0, 3] > 0 and image["arg1"][0, 0, :3].max() < 100  # occupied: dark, opaque


def test_a_mapper_reset_empties_the_scene(viser_server, monkeypatch):
    from g3t_ros.view.scene import ViewScene

    removed = recording(monkeypatch, viser_server.scene, "remove_by_name")
    scene = ViewScene(viser_server, tile_m=1.0)
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = np.arange(4)
    scene.show_trajectory(T)
    scene.show_pose(T[-1])
    first = scene.show_map(*room(5000))
    update = scene.show_map(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
    scene.show_trajectory(np.zeros((0, 4, 4)))
    assert sorted(update.removed) == sorted(first.changed) and update.points_in == 0
    assert {"/trajectory/path", "/gravity/frames", "/pose/camera", "/trajectory/camera_0"} <= {
        call["arg0"] for call in removed}


def _matrix(wxyz):
    from scipy.spatial.transform import Rotation

    w, x, y, z = wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def test_a_run_folder_with_its_ground_truth_in_the_map_frame(tmp_path):
    from g3t_ros.io.ply import write_ply
    from g3t_ros.io.trajectory import write_tum_trajectory
    from g3t_ros.view.run_folder import RunFolderError, load_run

    n = 40
    T_map_cam = np.tile(np.eye(4), (n, 1, 1))
    T_map_cam[:, :3, 3] = np.column_stack([np.cos(np.linspace(0, 3, n)), np.sin(np.linspace(0, 3, n)),
                                           0.1 * np.linspace(0, 1, n)])
    S = np.eye(4)  # the ground-truth world: the map turned 30 deg, scaled by 2 and moved
    c, s = np.cos(0.5), np.sin(0.5)
    S[:3, :3] = 2.0 * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    S[:3, 3] = [5.0, -1.0, 0.3]
    T_world_cam = T_map_cam.copy()
    T_world_cam[:, :3, :3] = S[:3, :3] / 2.0 @ T_map_cam[:, :3, :3]
    T_world_cam[:, :3, 3] = T_map_cam[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    stamps = 10**12 + np.arange(n, dtype=np.int64) * 10**8
    run = tmp_path / "run"
    with pytest.raises(RunFolderError, match="not found"):
        load_run(run)
    run.mkdir()
    with pytest.raises(RunFolderError, match="empty"):
        load_run(run)
    write_tum_trajectory(run / "trajectory.txt", stamps, T_map_cam)
    with pytest.raises(RunFolderError, match="no map.ply"):
        load_run(run)
    write_ply(run / "map.ply", *room(1000))
    write_tum_trajectory(run / "groundtruth.txt", stamps, T_world_cam)
    content = load_run(run)
    assert len(content.xyz) == 1000 and content.grid is None and content.T_map_cam.shape == (n, 4, 4)
    np.testing.assert_allclose(content.T_map_gtcam, T_map_cam, atol=1e-6)
    assert content.ground_truth_label.startswith("sim3-aligned on 40 poses, APE_t 0.000 m")
