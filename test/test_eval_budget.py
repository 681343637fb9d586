"""The error budget (g3t_ros.eval.budget): known answers stage by stage, and the demo's synthetic
sequence mapped with the defaults against the issue's targets."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.eval.budget import (
    ChunkPoses,
    gravity_budget,
    motion_budget,
    per_100_deg,
    tilt_and_yaw_deg,
    tracking_budget,
)
from g3t_ros.geometry import R_grav_cam_from_up


def _pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _gt(n: int) -> dict[int, np.ndarray]:
    """Cameras of a z-up world looking level (optical z horizontal), turning and moving."""
    R_world_cam0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # x right -> -y, y down -> -z
    out = {}
    for k in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.1 * k]).as_matrix() @ R_world_cam0
        T[:3, 3] = [0.2 * k, 0.05 * k, 1.5]
        out[1000 + k] = T
    return out


def _chunk(gt: dict, stamps: list[int], perturb=None, tilt_deg: float = 0.0) -> ChunkPoses:
    """The exact chunk of those stamps (frame: the first camera's gravity frame), optionally with
    frame k moved by ``perturb[k]`` and every R_grav_cam tilted by ``tilt_deg`` about its x axis."""
    T0 = gt[stamps[0]]
    R_grav_cam0 = R_grav_cam_from_up(T0[:3, :3].T @ [0.0, 0.0, 1.0])
    G0 = np.eye(4)
    G0[:3, :3] = R_grav_cam0
    T_chunk_cam = np.stack([G0 @ np.linalg.inv(T0) @ gt[s] for s in stamps])
    if perturb:
        for k, T in perturb.items():
            T_chunk_cam[k] = T_chunk_cam[k] @ T
    tilt = Rotation.from_rotvec([np.radians(tilt_deg), 0.0, 0.0]).as_matrix()
    R_grav_cam = np.stack([tilt @ R_grav_cam_from_up(gt[s][:3, :3].T @ [0.0, 0.0, 1.0]) for s in stamps])
    return ChunkPoses(0, "sequential", "gravity", True, np.array(stamps, np.int64), T_chunk_cam, R_grav_cam)


def test_exact_chunks_have_no_tracking_or_gravity_error():
    gt = _gt(10)
    budget = tracking_budget([_chunk(gt, list(gt))], gt)
    assert budget["translation_m"]["max"] < 1e-12 and budget["rotation_deg"]["max"] < 1e-6
    assert budget["translation_m"]["count"] == 9 and budget["chunks"] == 1
    assert gravity_budget([_chunk(gt, list(gt))], gt)["frames_deg"]["max"] < 1e-6


def test_a_displaced_frame_and_a_tilted_gravity_show_as_their_own_size():
    gt = _gt(10)
    chunk = _chunk(gt, list(gt), perturb={4: _pose([0.0, 0.0, 0.0], [0.03, 0.0, 0.04])}, tilt_deg=2.0)
    track = tracking_budget([chunk], gt)
    assert track["translation_m"]["max"] == pytest.approx(0.05, abs=1e-9)  # |(0.03, 0, 0.04)|
    assert track["translation_m"]["median"] == pytest.approx(0.0, abs=1e-9)
    gravity = gravity_budget([chunk], gt)
    assert gravity["chunk_frame_deg"]["max"] == pytest.approx(2.0, abs=1e-6)
    assert gravity["published_deg"]["count"] == 10 and gravity["published_deg"]["mean"] == pytest.approx(2.0, abs=1e-6)


def test_tilt_and_yaw_split_a_rotation_about_and_across_up():
    up = np.array([[0.0, 0.0, 1.0]])
    R = (Rotation.from_rotvec([0.0, 0.0, np.radians(3.0)]) * Rotation.from_rotvec([np.radians(1.0), 0.0, 0.0]))
    tilt, yaw = tilt_and_yaw_deg(R.as_matrix()[None], up)
    assert tilt[0] == pytest.approx(1.0, abs=1e-9) and yaw[0] == pytest.approx(3.0, abs=1e-2)


def test_motion_and_the_stages_per_100_degrees_of_it():
    """_gt turns 0.1 rad and moves |(0.2, 0.05, 0)| m per frame: a 10-frame chunk turns 51.57 deg."""
    gt = _gt(10)
    motion = motion_budget([_chunk(gt, list(gt))], gt)
    assert motion["chunk_rotation_deg"]["mean"] == pytest.approx(9 * np.degrees(0.1), rel=1e-9)
    assert motion["chunk_distance_m"]["mean"] == pytest.approx(9 * np.hypot(0.2, 0.05), rel=1e-9)
    budget = {"motion": motion, "tracking": {"translation_m": {"rmse": 0.0103}, "rotation_deg": {"rmse": 0.5}},
              "gravity": {"chunk_frame_deg": {"rmse": 1.0}}, "alignment": {"sequential": {"tilt_deg": {"count": 0}}}}
    per = per_100_deg(budget)
    turn = 9 * np.degrees(0.1)
    assert per["tracking_translation_mm"] == pytest.approx(10.3 * 100 / turn)
    assert per["tracking_rotation_deg"] == pytest.approx(0.5 * 100 / turn)
    assert per["chunk_frame_gravity_deg"] == pytest.approx(100 / turn)
    assert per["alignment_tilt_deg"] is None  # no alignment in the budget


@pytest.mark.slow
def test_the_demo_sequence_maps_to_the_targets_with_the_defaults(tmp_path):
    """g3t demo's synthetic sequence (330 frames, exact depth), g3t map's defaults: APE_t <= 8 mm
    (2.5 measured) and each chunk's tracking within 5 mm (0.9 measured, median over chunks)."""
    from g3t_ros.bench.accuracy import RunSpec, run_one, synthetic_config, write_synthetic

    run = run_one(RunSpec(write_synthetic(tmp_path / "demo", synthetic_config())))
    budget = run["budget"]
    assert run["camera"] == "g3t_synth"  # from the camera.yaml g3t synth writes
    assert budget["graph"]["optimised"]["APE_t"] <= 0.008
    assert budget["tracking"]["chunk_translation_rmse_median_m"] <= 0.005
    assert budget["gravity"]["chunk_frame_deg"]["rmse"] <= 0.5
    assert budget["alignment"]["sequential"]["translation_m"]["count"] >= 3
