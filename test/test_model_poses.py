"""Decoding G3T's and VGGT's camera encodings, against hand-built encodings of known poses:
w2c, g2c, w2g and intrinsics as the published ``pose_encoding_to_extri_intri`` gives them, the
earlier head order converted on load, the optional roll-pitch projection, depth unprojection."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import R_grav_cam_from_up
from g3t_ros.model.checkpoint import load_state_dict_strict
from g3t_ros.model.convert import GLOBAL_FROM_RELATIVE
from g3t_ros.model.factory import build_model
from g3t_ros.model.poses import (
    clamp_fov,
    g3t_poses,
    intrinsics_from_fov,
    invert_rigid,
    roll_pitch_only,
    unproject_depth,
    vggt_T_cam_world,
)

H, W = 28, 42


def R_y(angle: float) -> np.ndarray:
    return Rotation.from_euler("y", angle).as_matrix()


def rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def scene():
    """Three images: roll/pitch-only gravity frames, yaws and translations of G_i from G1 (w2g),
    intrinsics; and their G3T encodings (quaternions deliberately not unit length)."""
    R_grav_cam = [R_grav_cam_from_up(u) for u in ([0.1, -1, 0.2], [-0.2, -1, 0.05], [0, -1, -0.3])]
    yaws = [0.0, 0.4, -0.7]
    t = np.array([[0.0, 0, 0], [0.5, -0.1, 0.3], [-1.2, 0.2, 0.8]])
    fy, fx = 38.0, 40.0
    fov = [2 * math.atan(H / 2 / fy), 2 * math.atan(W / 2 / fx)]
    local, glob, T_grav_chunk, T_cam_chunk = [], [], [], []
    for i in range(3):
        q_cam_grav = Rotation.from_matrix(R_grav_cam[i].T).as_quat() * (1.5 + i)   # x y z w
        q_yaw = Rotation.from_matrix(R_y(yaws[i])).as_quat() * 0.7
        assert abs(q_yaw[0]) < 1e-12 and abs(q_yaw[2]) < 1e-12
        local.append(np.r_[q_cam_grav, fov])
        glob.append(np.r_[t[i], q_yaw[1], q_yaw[3]])                              # (t, q_y, q_w)
        T_grav_chunk.append(rigid(R_y(yaws[i]), t[i]))
        T_cam_chunk.append(rigid(R_grav_cam[i].T, np.zeros(3)) @ T_grav_chunk[i])
    K = np.array([[fx, 0, W / 2], [0, fy, H / 2], [0, 0, 1]])
    return (np.array(local), np.array(glob), np.array(R_grav_cam), np.array(T_grav_chunk), np.array(T_cam_chunk), K)


def test_g3t_decoding_known_poses():
    local, glob, R_grav_cam, T_grav_chunk, T_cam_chunk, K = scene()
    poses = g3t_poses(local, glob)
    np.testing.assert_allclose(poses.R_cam_grav, np.swapaxes(R_grav_cam, 1, 2), atol=1e-12)   # g2c
    np.testing.assert_allclose(poses.T_grav_chunk, T_grav_chunk, atol=1e-12)                  # w2g
    np.testing.assert_allclose(poses.T_cam_chunk, T_cam_chunk, atol=1e-12)                    # w2c
    np.testing.assert_allclose(poses.T_chunk_cam, np.linalg.inv(T_cam_chunk), atol=1e-12)
    np.testing.assert_allclose(poses.R_grav_cam, R_grav_cam, atol=1e-12)
    np.testing.assert_allclose(intrinsics_from_fov(local[:, 4:6], H, W), np.repeat(K[None], 3, 0), atol=1e-9)
    # a point of the chunk frame seen by camera 2: x_cam = R_cam_grav (R_y X + t), projected with K
    X = np.array([0.3, -0.4, 2.5])
    x_cam = R_grav_cam[2].T @ (R_y(-0.7) @ X + np.array([-1.2, 0.2, 0.8]))
    np.testing.assert_allclose((poses.T_cam_chunk[2] @ np.r_[X, 1])[:3], x_cam, atol=1e-12)


def test_g3t_decoding_uses_the_local_rotation_as_predicted():
    """A local rotation with a yaw about gravity enters w2c as it is; roll_pitch_only reports
    that yaw and the roll-pitch rotation with the same gravity direction."""
    local, glob, R_grav_cam, T_grav_chunk, _, _ = scene()
    yaw = math.radians(25.0)
    R_cam_grav = np.swapaxes(R_grav_cam, 1, 2) @ R_y(yaw)      # g2c: yaw about gravity, then roll/pitch
    local[:, :4] = Rotation.from_matrix(R_cam_grav).as_quat()
    poses = g3t_poses(local, glob)
    np.testing.assert_allclose(poses.R_cam_grav, R_cam_grav, atol=1e-12)
    np.testing.assert_allclose(poses.T_cam_chunk[:, :3, :3], R_cam_grav @ T_grav_chunk[:, :3, :3], atol=1e-12)
    R_rp, yaw_deg = roll_pitch_only(poses.R_cam_grav)
    np.testing.assert_allclose(R_rp, R_grav_cam, atol=1e-12)
    np.testing.assert_allclose(yaw_deg, 25.0, atol=1e-9)
    _, none = roll_pitch_only(np.swapaxes(R_grav_cam, 1, 2))
    np.testing.assert_allclose(none, 0.0, atol=1e-9)


def test_fov_is_not_clamped_in_decoding_but_by_clamp_fov():
    fov = np.array([[math.radians(60), -0.2], [math.nan, math.radians(200)]])
    K = intrinsics_from_fov(fov, H, W)
    assert K[0, 0, 0] == pytest.approx((W / 2) / math.tan(-0.1)) and K[0, 0, 0] < 0   # as published
    clamped, n = clamp_fov(fov)
    assert n == 3
    np.testing.assert_allclose(clamped, np.radians([[60, 1], [1, 179]]))


def test_vggt_decoding_known_pose():
    T_cam_world = rigid(Rotation.from_euler("xyz", [0.1, -0.3, 0.2]).as_matrix(), [0.4, -0.2, 1.1])
    fov = [2 * math.atan(H / 2 / 30.0), 2 * math.atan(W / 2 / 31.0)]
    enc = np.r_[T_cam_world[:3, 3], Rotation.from_matrix(T_cam_world[:3, :3]).as_quat() * 2.0, fov][None]
    np.testing.assert_allclose(vggt_T_cam_world(enc)[0], T_cam_world, atol=1e-12)
    np.testing.assert_allclose(intrinsics_from_fov(enc[:, 7:9], H, W)[0],
                               [[31.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]], atol=1e-9)


def test_earlier_head_order_is_converted_on_load():
    """A checkpoint with the earlier ``relative_camera_head`` (q_y, q_w, t) loads, reported, and
    gives the very encodings of the published (t, q_y, q_w) head."""
    torch.manual_seed(4)
    model = build_model("g3t", "tiny").eval()
    relative_from_global = np.argsort(GLOBAL_FROM_RELATIVE)          # (3, 4, 0, 1, 2)
    assert [int(i) for i in relative_from_global] == [3, 4, 0, 1, 2]
    old = {}
    for k, v in model.state_dict().items():
        if k.startswith("global_camera_head."):
            name = k[len("global_camera_head."):]
            axis = {"empty_pose_tokens": 2, "embed_pose.weight": 1, "pose_branch.fc2.weight": 0,
                    "pose_branch.fc2.bias": 0}.get(name)
            v = v if axis is None else v.index_select(axis, torch.from_numpy(relative_from_global))
            k = "relative_camera_head." + name
        old[k] = v
    loaded = build_model("g3t", "tiny", init="empty")
    report = load_state_dict_strict(loaded, old, source="old.pt")
    head_tensors = sum(k.startswith("global_camera_head.") for k in model.state_dict())
    assert report.converted == head_tensors and "converted" in report.summary()
    images = torch.rand(1, 3, 3, 28, 42)
    with torch.inference_mode():
        ref, out = model(images), loaded.eval()(images)
    torch.testing.assert_close(out["global_pose_enc"], ref["global_pose_enc"], rtol=0, atol=0)
    torch.testing.assert_close(out["local_pose_enc"], ref["local_pose_enc"], rtol=0, atol=0)


def test_depth_unprojection_with_composed_poses_matches_the_scene():
    """Depth unprojected with the decoded poses and intrinsics gives the scene points in the chunk
    frame (the paper's _D variants); VGGT's camera-from-world encoding gives the same."""
    rng = np.random.default_rng(3)
    local, glob, _, _, T_cam_chunk, K = scene()
    poses = g3t_poses(local, glob)
    Ks = intrinsics_from_fov(local[:, 4:6], H, W)
    depth = rng.uniform(1, 4, size=(3, H, W))
    points = unproject_depth(depth, Ks, poses.T_chunk_cam)
    v, u = 7, 30
    cam = depth[2, v, u] * np.array([(u - W / 2) / K[0, 0], (v - H / 2) / K[1, 1], 1.0])
    T_chunk_cam = np.linalg.inv(T_cam_chunk[2])
    np.testing.assert_allclose(points[2, v, u], T_chunk_cam[:3, :3] @ cam + T_chunk_cam[:3, 3], rtol=1e-5)
    enc = np.concatenate([T_cam_chunk[:, :3, 3], Rotation.from_matrix(T_cam_chunk[:, :3, :3]).as_quat(),
                          local[:, 4:6]], axis=1)
    np.testing.assert_allclose(unproject_depth(depth, Ks, invert_rigid(vggt_T_cam_world(enc))), points,
                               rtol=1e-5, atol=1e-5)
