"""The perspective picture of a map (g3t_ros.eval.perspective): viewpoint, cut, z-buffer."""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.eval import perspective


def cameras_looking_along_x(n=5):
    """Optical cameras at z = 0 along y, looking along +x (image right = -y, down = -z)."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:, 1, 3] = np.linspace(-0.5, 0.5, n)
    return T


def test_the_cut_lies_above_the_highest_camera_only_when_points_reach_it():
    assert perspective.cut_height(np.array([-1.0, 2.0]), np.array([0.0, 0.3])) == pytest.approx(0.8)
    assert perspective.cut_height(np.array([-1.0, 0.7]), np.array([0.0, 0.3])) is None
    assert perspective.cut_height(np.array([1.0]), np.zeros(0)) is None


def test_the_view_looks_down_from_behind_the_cameras_and_frames_every_point():
    rng = np.random.default_rng(0)
    xyz = rng.uniform([2.0, -2.0, -1.0], [4.0, 2.0, 0.5], (5000, 3))
    T = cameras_looking_along_x()
    fov = np.radians(60.0)
    eye, target = perspective.framing_view(xyz, T, fov, aspect=4 / 3)
    assert eye[0] < T[:, 0, 3].min() and eye[2] > xyz[:, 2].max()  # behind the cameras, above the points
    view = perspective.look_at(eye, target)
    np.testing.assert_allclose(view[:3, :3].T @ view[:3, :3], np.eye(3), atol=1e-12)
    assert view[:3, 0] @ [0, 1, 0] < -0.99  # image right = the cameras' right (-y)
    size = (400, 300)
    uv, depth = perspective.project(np.concatenate([xyz, T[:, :3, 3]]), view, 150.0 / np.tan(fov / 2), size)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < size[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < size[1]) & (depth > 0)
    assert inside.mean() > 0.97 and inside[-len(T):].all()


def test_splat_draws_the_nearest_point_of_each_pixel():
    T_map_view = perspective.look_at(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    near = np.array([[1.0, 0.0, 0.0]])
    far = np.array([[2.0, 0.0, 0.0]])
    image = perspective.splat(np.concatenate([far, near]), np.array([[0, 0, 255], [255, 0, 0]]), T_map_view,
                              np.radians(60.0), (41, 31), point_m=0.05, max_radius_px=2)
    centre = image[15, 20]
    assert centre[0] > 100 and centre[2] == 0  # the red (near) point, darkened by no more than the fog
    assert image[0, 0].tolist() == [255, 255, 255]  # background
    assert (image != 255).any(axis=2).sum() <= 25  # one square of at most 5 x 5 pixels
