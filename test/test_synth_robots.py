"""Scenes for several robots (issue 27): a path seed apart from the scene seed, paths started at a
chosen pose inside the room's free area, rooms of other sizes."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from g3t_ros.cli import main
from g3t_ros.synth import SynthConfig, render_sequence
from g3t_ros.synth.path import CameraPath
from g3t_ros.synth.sequence import START_CLEARANCE_M

SMALL = dict(width=160, height=120, texels_per_m=80.0)


def _heading_deg(T_world_cam: np.ndarray) -> float:
    """Azimuth of the optical axis, degrees from world +x towards +y."""
    z = T_world_cam[:3, 2]
    return float(np.degrees(np.arctan2(z[1], z[0])))


def test_same_scene_seed_other_path_seed_same_room_other_path():
    a = render_sequence(SynthConfig(frames=30, seed=4, **SMALL))
    b = render_sequence(SynthConfig(frames=30, seed=4, path_seed=9, **SMALL))
    np.testing.assert_array_equal(a.scene.atlas, b.scene.atlas)
    assert [(x.lo.tolist(), x.hi.tolist()) for x in a.scene.boxes] == [(x.lo.tolist(), x.hi.tolist()) for x in
                                                                      b.scene.boxes]
    np.testing.assert_array_equal(a.scene.room.hi, b.scene.room.hi)
    assert np.linalg.norm(a.T_world_cam[:, :3, 3] - b.T_world_cam[:, :3, 3], axis=1).max() > 0.2
    other = render_sequence(SynthConfig(frames=30, seed=9, **SMALL))  # the path of seed 9 in another room
    np.testing.assert_array_equal(other.T_world_cam, b.T_world_cam)
    assert not np.array_equal(other.scene.atlas.shape, a.scene.atlas.shape) or not np.array_equal(
        other.scene.atlas, a.scene.atlas)


def test_the_default_path_seed_is_the_scene_seed_bit_for_bit():
    a = render_sequence(SynthConfig(frames=12, seed=5, **SMALL))
    b = render_sequence(SynthConfig(frames=12, seed=5, path_seed=5, **SMALL))
    for name in ("stamps_ns", "T_world_cam", "accel", "accel_stamps_ns", "gt_T_world_cam", "R_cam_imu"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for i in (0, 11):
        np.testing.assert_array_equal(a[i].rgb, b[i].rgb)
        np.testing.assert_array_equal(a[i].depth, b[i].depth)


def test_a_started_path_is_the_same_path_moved_rigidly():
    rng = lambda: np.random.default_rng([3, 1])  # noqa: E731
    plain = CameraPath(rng(), 10.0, 0.45, 35.0)
    moved = CameraPath(rng(), 10.0, 0.45, 35.0, start=(1.2, -0.4, 135.0))
    t = np.linspace(0, 10, 101)
    T0, T1 = plain.T_world_cam(t), moved.T_world_cam(t)
    np.testing.assert_allclose(T1[0, :2, 3], [1.2, -0.4], atol=1e-12)
    assert _heading_deg(T1[0]) == pytest.approx(135.0, abs=1e-9)
    # one rigid motion about world z maps every pose of the plain path onto the moved one
    M = T1[0] @ np.linalg.inv(T0[0])
    assert np.allclose(M[2, :3], [0, 0, 1]) and M[2, 3] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(M @ T0, T1, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(plain.velocity(t), axis=1), np.linalg.norm(moved.velocity(t), axis=1),
                               rtol=1e-9)
    np.testing.assert_allclose(plain.angular_rate(t), moved.angular_rate(t), rtol=1e-6, atol=1e-9)
    kept_heading = CameraPath(rng(), 10.0, 0.45, 35.0, start=(0.5, 0.5))
    assert _heading_deg(kept_heading.T_world_cam([0.0])[0]) == pytest.approx(_heading_deg(T0[0]), abs=1e-9)


def _covisible(a, depth_a: np.ndarray, i: int, b, depth_b: np.ndarray, j: int) -> float:
    """Fraction of the surface points of frame i of sequence ``a`` (depth ``depth_a``) that frame j
    of ``b`` sees: projected inside its image, at its depth within 2 %."""
    depth = depth_a[::4, ::4].astype(np.float64)
    v, u = np.mgrid[0:a.config.height:4, 0:a.config.width:4]
    K = a.K
    x = np.stack([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth], -1).reshape(-1, 3)
    T_b_a = np.linalg.inv(b.T_world_cam[j]) @ a.T_world_cam[i]
    y = x @ T_b_a[:3, :3].T + T_b_a[:3, 3]
    y = y[y[:, 2] > 0.1]
    ub = np.rint(K[0, 0] * y[:, 0] / y[:, 2] + K[0, 2]).astype(int)
    vb = np.rint(K[1, 1] * y[:, 1] / y[:, 2] + K[1, 2]).astype(int)
    inside = (ub >= 0) & (ub < b.config.width) & (vb >= 0) & (vb < b.config.height)
    seen = np.abs(depth_b[vb[inside], ub[inside]] - y[inside, 2]) < 0.02 * y[inside, 2]
    return seen.sum() / len(x)


def test_two_robots_start_a_metre_and_a_right_angle_apart_and_see_the_same_places():
    common = dict(frames=100, fps=10.0, seed=2, room="large", **SMALL)
    a = render_sequence(SynthConfig(path_seed=1, start=(-0.6, 0.2, 0.0), **common))
    b = render_sequence(SynthConfig(path_seed=2, start=(0.6, -0.3, 90.0), **common))
    assert np.linalg.norm(a.T_world_cam[0, :3, 3] - b.T_world_cam[0, :3, 3]) >= 1.0
    assert abs(_heading_deg(b.T_world_cam[0]) - _heading_deg(a.T_world_cam[0])) == pytest.approx(90.0, abs=1e-9)
    for seq in (a, b):  # inside the free area with the clearance, the furniture outside it
        lo, hi = seq.path.horizontal_extent()
        assert np.all(np.maximum(-lo, hi) <= seq.scene.free_half - START_CLEARANCE_M)
        assert not any(np.all(box.lo[:2] < seq.scene.free_half) and np.all(box.hi[:2] > -seq.scene.free_half)
                       for box in seq.scene.boxes)
    frames = range(0, 100, 5)
    depth_a, depth_b = ({i: seq.render(i)[1] for i in frames} for seq in (a, b))
    assert _covisible(a, depth_a[0], 0, b, depth_b[0], 0) < 0.05  # they start looking at different walls
    best = max(_covisible(a, depth_a[i], i, b, depth_b[j], j) for i in frames for j in frames)
    assert best > 0.5  # and later see the same part of the room (0.63 measured)


def test_a_path_leaving_the_free_area_is_a_clear_error():
    with pytest.raises(ValueError, match=r"outside \|x\| <= 1\.15"):
        render_sequence(SynthConfig(frames=3, start=(2.0, 0.0), **SMALL))
    with pytest.raises(ValueError, match="room 'small'"):  # the default path is too wide for the small room
        render_sequence(SynthConfig(frames=3, room="small", **SMALL))
    with pytest.raises(ValueError, match="start"):
        SynthConfig(start=(1.0,))
    with pytest.raises(ValueError, match="room"):
        SynthConfig(room="hall")


def test_other_room_sizes_keep_the_default_room_unchanged():
    standard = render_sequence(SynthConfig(frames=2, seed=3, **SMALL))
    explicit = render_sequence(dataclasses.replace(standard.config, room="standard"))
    np.testing.assert_array_equal(standard.scene.atlas, explicit.scene.atlas)
    large = render_sequence(SynthConfig(frames=2, seed=3, room="large", **SMALL)).scene
    small = render_sequence(SynthConfig(frames=2, seed=3, room="small", max_speed=0.2, loop_seconds=4.0,
                                        **SMALL)).scene
    assert large.room.hi[0] > 4.2 and small.room.hi[0] < 1.8 < standard.scene.room.hi[0]


def test_cli_path_seed_start_and_room(tmp_path, capsys):
    out = tmp_path / "robot_b"
    assert main(["synth", str(out), "--frames", "3", "--seed", "2", "--path-seed", "11", "--room", "large",
                 "--start", "0.6", "-0.3", "100", "--no-bag"]) == 0
    header = (out / "rgb.txt").read_text().splitlines()[1]
    assert "path_seed=11" in header and "room=large" in header
    seq = render_sequence(SynthConfig(frames=3, seed=2, path_seed=11, room="large", start=(0.6, -0.3, 100.0)))
    from g3t_ros.io.trajectory import read_tum_trajectory

    np.testing.assert_allclose(read_tum_trajectory(out / "groundtruth.txt").T_world_cam[10], seq.gt_T_world_cam[10],
                               atol=1e-6)
    capsys.readouterr()
    assert main(["synth", str(tmp_path / "x"), "--start", "0.5", "--no-bag"]) == 2
    assert "start" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "x"), "--start", "2.0", "0.0", "--no-bag", "--frames", "2"]) == 2
    assert "outside" in capsys.readouterr().err
