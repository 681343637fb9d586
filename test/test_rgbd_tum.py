"""The rgbd backend on real data: TUM freiburg1_rpy (every 3rd frame, ~10 Hz, fast roll/pitch/yaw
of up to ~100 deg/s, Kinect accelerometer, motion-capture ground truth).

Protocol (issue 4): calibrate the accelerometer rotation on the first half of the frames,
evaluate on the second half in chunks of 25 frames with 7 overlap (a cut chunk is followed by
one starting at its cut frame, as the pipeline does).  Ground truth: world z up, so the true up
in camera k is R_world_cam_k^T (0, 0, 1); per-chunk poses are compared after aligning each
chunk's first frame (with ground truth) to the ground truth.
"""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.backends import BackendError
from g3t_ros.backends.calibrate import estimate_R_cam_imu
from g3t_ros.backends.rgbd import RgbdBackend
from g3t_ros.eval.metrics import ape_rotation_rmse_deg, ape_translation_rmse, rotation_error_deg
from g3t_ros.geometry import R_grav_cam_from_up
from g3t_ros.io.cameras import CAMERAS

CHUNK, OVERLAP = 25, 7


@pytest.fixture(scope="module")
def tum_frames(tum_rpy):
    from g3t_ros.io.tum_folder import read_tum_folder

    return list(read_tum_folder(tum_rpy))


def run_chunks(backend, frames):
    """[(start, prediction)] over ``frames`` in 25/7 chunks, and the number of refused chunks."""
    out, refused, start = [], 0, 0
    while start + 1 < len(frames):
        try:
            p = backend.predict(frames[start:start + CHUNK], len(out))
        except BackendError:
            refused += 1
            start += 1
            continue
        out.append((start, p))
        if start + CHUNK >= len(frames):
            break
        start += p.info.get("cut_at", CHUNK - OVERLAP)
    return out, refused


def evaluate(chunks, frames):
    gravity_err, ape_t, ape_r = [], [], []
    for start, p in chunks:
        gt = [frames[start + k].T_world_cam_gt for k in range(p.num_frames)]
        has = np.array([T is not None for T in gt])
        T_gt = np.stack([T for T in gt if T is not None])
        T_est = p.T_chunk_cam[has]
        T_est = T_gt[0] @ np.linalg.inv(T_est[0]) @ T_est
        ape_t.append(ape_translation_rmse(T_gt, T_est))
        ape_r.append(ape_rotation_rmse_deg(T_gt, T_est))
        R_true = np.stack([R_grav_cam_from_up(T[:3, :3].T @ [0.0, 0.0, 1.0]) for T in T_gt])
        gravity_err.extend(rotation_error_deg(R_true, p.R_grav_cam[has]))
    return np.array(gravity_err), np.array(ape_t), np.array(ape_r)


@pytest.fixture(scope="module")
def second_half(tum_frames):
    half = len(tum_frames) // 2
    calib = estimate_R_cam_imu(tum_frames, first_fraction=0.5)
    frames = tum_frames[half:]
    freiburg1 = {**CAMERAS["freiburg1"].backend_params(), "R_cam_imu": calib.R_cam_imu}  # the rolling shutter
    chunks, refused = run_chunks(RgbdBackend(**freiburg1), frames)
    return calib, chunks, refused, evaluate(chunks, frames)


@pytest.mark.slow
def test_calibration_on_first_half_fixes_the_accelerometer(second_half):
    calib = second_half[0]
    assert calib.error_before_deg.mean() > 3.5  # FACTS.md: the Kinect accelerometer is several degrees off
    assert calib.error_after_deg.mean() < 2.0
    assert 3.0 < rotation_error_deg(calib.R_cam_imu, np.eye(3)) < 6.0


@pytest.mark.slow
def test_camera_to_gravity_on_second_half(second_half):
    _, chunks, refused, (gravity_err, _, _) = second_half
    assert refused == 0 and len(chunks) >= 6
    print(f"R_err mean {gravity_err.mean():.3f} median {np.median(gravity_err):.3f} deg over {gravity_err.size}")
    # 1.15-1.17 / 1.07 measured (1.11-1.18 / up to 1.12 over 12 RANSAC draws); the tight figure is
    # g3t bench accuracy's
    assert gravity_err.mean() <= 1.3
    assert np.median(gravity_err) <= 1.25


@pytest.mark.slow
def test_chunk_relative_poses_on_second_half(second_half):
    _, chunks, _, (_, ape_t, ape_r) = second_half
    print(f"per-chunk APE_t median {np.median(ape_t):.4f} m, APE_R median {np.median(ape_r):.3f} deg, "
          f"{len(chunks)} chunks")
    # 0.0131 m / 1.72 deg measured (0.0175 m before the bundle adjustment); over 12 RANSAC draws
    # 0.0106-0.0169 m and up to 1.87 deg: a median of 7 chunks moves with one registration
    assert np.median(ape_t) <= 0.020
    assert np.median(ape_r) <= 2.2
    assert ape_r.max() < 4.0 and ape_t.max() < 0.1  # no chunk is corrupted


@pytest.mark.slow
def test_published_camera_to_gravity_with_the_freiburg1_preset(tum_frames):
    """No calibration by the user: what the inference node publishes on /g3t/camera_to_gravity
    (each keyframe once, from its first chunk) with the pipeline's defaults and the freiburg1
    preset (mounting, rolling shutter, lens) over the whole sequence: mean <= 1.5 deg (0.88
    measured)."""
    from g3t_ros.backends import make_backend
    from g3t_ros.eval.budget import gravity_budget
    from g3t_ros.inference.pipeline import InferencePipeline
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.offline import map_sequence

    pipeline = InferencePipeline(make_backend("rgbd", camera=CAMERAS["freiburg1"]))
    mapped = map_sequence(tum_frames, pipeline, Mapper())
    gt = dict(zip(mapped.ground_truth.stamps_ns.tolist(), mapped.ground_truth.T_world_cam))
    published = gravity_budget(mapped.chunks, gt)["published_deg"]
    print(f"published R_err mean {published['mean']:.3f} median {published['median']:.3f} deg "
          f"over {published['count']} keyframes")
    assert published["count"] >= 110 and published["mean"] <= 1.5


@pytest.mark.slow
def test_g3t_map_with_the_defaults_meets_the_mapping_targets(tum_rpy):
    """``g3t map``'s runs of the folder with its defaults (``offline.set_up_mapping``: the freiburg1
    preset from its name) started 0-3 frames later (both keyframe sets twice), on 2 processes:
    their mean APE_t (SE(3)) <= 0.022 m and mean delta_y <= 0.008 m (0.0183 / 0.0053 measured;
    0.0179 / 0.0055 over starts 0-5, 0.0241 / 0.0085 before the retried registrations and the
    6-frame bundle adjustment), and no run corrupted.  One run says little: the odd starts take
    the other keyframe set (0.014-0.016 against 0.020-0.023 m, see the README)."""
    from g3t_ros.bench.accuracy import RunSpec, run_all

    runs = run_all([RunSpec(str(tum_rpy), start) for start in range(4)], workers=2)
    assert all(r["camera"] == "freiburg1" and r["pairs"] >= 110 for r in runs)
    ape_t, delta_y = (np.array([r[k] for r in runs]) for k in ("APE_t_se3", "delta_y_se3"))
    print(f"APE_t {np.round(ape_t, 4).tolist()} mean {ape_t.mean():.4f}; delta_y mean {delta_y.mean():.4f}")
    assert ape_t.mean() <= 0.022 and delta_y.mean() <= 0.008
    assert ape_t.max() <= 0.032


def test_a_lost_frame_relocalises_against_the_whole_chunk(tum_frames):
    """Frame 38 is blurred, and frames 39-42 see only what frames 4-10 saw (the camera swung back):
    instead of cutting the chunk, frame 39 registers to a frame further back than its neighbours
    (frame 10 with 102 inliers measured; frame 23, 95 inliers, is a genuine view too, so which
    wins is a RANSAC draw), and its pose relative to that frame agrees with the ground truth
    (frame 10, a 40 deg turn: 1.9-2.4 cm and 1.6 deg off measured; 0.9-3.2 cm over 12 draws)."""
    p = RgbdBackend(**CAMERAS["freiburg1"].backend_params()).predict(tum_frames[:48], 0)
    assert "cut_at" not in p.info and p.info["skipped"] == [38] and p.num_frames == 47
    kept = [k for k in range(48) if k != 38]
    parent = kept[p.info["parent"][kept.index(39)]]
    assert parent < 35 and p.info["n_inliers"][kept.index(39)] >= 60  # relocalised, not a neighbour
    T_parent_39 = np.linalg.inv(p.T_chunk_cam[kept.index(parent)]) @ p.T_chunk_cam[kept.index(39)]
    T_gt = np.linalg.inv(tum_frames[parent].T_world_cam_gt) @ tum_frames[39].T_world_cam_gt
    assert rotation_error_deg(T_gt[:3, :3], np.eye(3)) > 10.0
    assert np.linalg.norm(T_parent_39[:3, 3] - T_gt[:3, 3]) < 0.05
    assert rotation_error_deg(T_parent_39[:3, :3], T_gt[:3, :3]) < 3.0


def test_blurred_frames_cut_the_chunk_instead_of_corrupting_it(tum_frames):
    # frames 38-40 of this excerpt are heavily motion-blurred (~10 PnP inliers)
    p = RgbdBackend().predict(tum_frames[30:45], 0)
    assert p.info["cut_at"] == 8 and p.num_frames == 8
    # a chunk starting on a blurred frame drops it and tracks from the next good one
    p = RgbdBackend().predict(tum_frames[38:45], 0)
    assert p.stamps[0] != tum_frames[38].stamp_ns and 0 in p.info["skipped"]
    assert min(p.info["n_inliers"][1:]) >= 30 and p.stamps[-1] == tum_frames[44].stamp_ns
