"""The rgbd backend on synthetic sequences with exact ground truth (g3t_ros.synth), and its
handling of bad input."""
from __future__ import annotations

import collections
import dataclasses
import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.backends import BackendError, make_backend
from g3t_ros.backends.rgbd import RgbdBackend
from g3t_ros.eval.metrics import ape_rotation_rmse_deg, ape_translation_rmse, rotation_error_deg
from g3t_ros.geometry import R_grav_cam_from_up, rot_y, yaw_of
from g3t_ros.geometry.rotations import quat_xyzw_from_R
from g3t_ros.synth import SynthConfig, render_sequence

# 10 Hz (the paper's every-5th-frame keyframes are 6 Hz), 320x240 to keep the suite fast.
CONFIG = SynthConfig(frames=104, fps=10.0, width=320, height=240, imu_misalignment_deg=3.0, seed=1)
GLOBAL_SHUTTER = {"rolling_shutter_s": 0.0}  # the synthetic renderer exposes all rows at once


@pytest.fixture(scope="module")
def seq():
    return render_sequence(CONFIG)


@pytest.fixture(scope="module")
def chunk_frames(seq):
    return [seq[i] for i in range(25)]


@pytest.fixture(scope="module")
def backend(seq):
    return RgbdBackend(R_cam_imu=seq.R_cam_imu, **GLOBAL_SHUTTER)


@pytest.fixture(scope="module")
def prediction(backend, chunk_frames):
    return backend.predict(chunk_frames, chunk_id=7)


def _aligned_at_first(prediction, frames):
    T_gt = np.stack([f.T_world_cam_gt for f in frames[:prediction.num_frames]])
    return T_gt, T_gt[0] @ np.linalg.inv(prediction.T_chunk_cam[0]) @ prediction.T_chunk_cam


def _gravity_errors(prediction, frames):
    return np.array([rotation_error_deg(prediction.R_grav_cam[k][None],
                                        R_grav_cam_from_up(f.T_world_cam_gt[:3, :3].T @ [0.0, 0.0, 1.0])[None])[0]
                     for k, f in enumerate(frames[:prediction.num_frames])])


def test_synthetic_chunk_matches_ground_truth(prediction, chunk_frames):
    """Exact depth, a global shutter: dense alignment tracks to a millimetre over ~1 m of motion
    (0.44 mm and 0.011 deg measured) and the fused gravity is within 0.3 deg (0.10 measured)."""
    p = prediction.validate()
    assert (p.chunk_id, p.kind, p.frame, p.metric) == (7, "sequential", "gravity", True)
    assert p.num_frames == 25 and "cut_at" not in p.info
    assert p.info["dense_refined"] == 24
    T_gt, T_est = _aligned_at_first(p, chunk_frames)
    assert ape_translation_rmse(T_gt, T_est) < 0.002  # metres
    assert ape_rotation_rmse_deg(T_gt, T_est) < 0.05
    assert _gravity_errors(p, chunk_frames).max() < 0.3  # degrees
    assert min(p.info["n_inliers"][1:]) >= 100


def test_pnp_alone_tracks_to_centimetres(chunk_frames, seq):
    """Without dense alignment and bundle adjustment the chunk is PnP-tracked (24.5 mm measured)."""
    pnp = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, bundle_adjust=False, **GLOBAL_SHUTTER)
    p = pnp.predict(chunk_frames, 0)
    assert p.info["dense_refined"] == 0 and p.info["bundle"] is None
    T_gt, T_est = _aligned_at_first(p, chunk_frames)
    assert 0.002 < ape_translation_rmse(T_gt, T_est) < 0.05


def test_bundle_adjustment_refines_the_pnp_tracking(chunk_frames, seq):
    """Where dense alignment is off (as for a rolling-shutter camera) the chunk's poses are
    bundle-adjusted over its landmarks: 12.3 mm against PnP's 24.5 mm measured (10.7-12.9 mm and
    rotation ratios up to 0.48 over 12 RANSAC draws)."""
    pnp = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, bundle_adjust=False, **GLOBAL_SHUTTER)
    adjusted = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, **GLOBAL_SHUTTER)
    assert adjusted.bundle_adjust  # "auto": on without dense alignment
    p_pnp, p = pnp.predict(chunk_frames, 0), adjusted.predict(chunk_frames, 0)
    assert p.info["bundle"]["landmarks"] > 300 and p.info["bundle"]["cost_after"] < p.info["bundle"]["cost_before"]
    assert "bundle" in p.info["timing_s"]
    error_pnp = ape_translation_rmse(*_aligned_at_first(p_pnp, chunk_frames))
    error = ape_translation_rmse(*_aligned_at_first(p, chunk_frames))
    assert error < 0.7 * error_pnp and error < 0.020
    assert ape_rotation_rmse_deg(*_aligned_at_first(p, chunk_frames)) < 0.65 * ape_rotation_rmse_deg(
        *_aligned_at_first(p_pnp, chunk_frames))


def test_bundle_adjustment_is_on_where_dense_alignment_is_off():
    assert RgbdBackend(rolling_shutter_s=0.03).bundle_adjust and not RgbdBackend().bundle_adjust
    assert RgbdBackend(bundle_adjust=True).bundle_adjust
    with pytest.raises(ValueError, match="bundle_adjust"):
        RgbdBackend(bundle_adjust="yes")


def test_a_failed_bundle_adjustment_keeps_the_tracked_poses(chunk_frames, seq, monkeypatch, caplog):
    from g3t_ros.backends import bundle

    def singular(*args, **kwargs):
        raise RuntimeError("Indeterminant linear system detected")

    tracked = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, bundle_adjust=False, **GLOBAL_SHUTTER).predict(
        chunk_frames, 0)
    monkeypatch.setattr(bundle, "adjust", singular)
    with caplog.at_level(logging.WARNING):
        p = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, **GLOBAL_SHUTTER).predict(chunk_frames, 0)
    assert p.info["bundle"] == {"failed": "Indeterminant linear system detected"}
    assert "bundle adjustment failed" in caplog.text
    np.testing.assert_allclose(p.T_chunk_cam, tracked.T_chunk_cam, atol=1e-9)


def test_chunk_frame_is_first_gravity_frame_and_gravity_agrees_with_the_poses(prediction):
    """The chunk frame is frame 0's gravity frame (by the whole chunk's estimate: roll and pitch
    only, within 0.3 deg of frame 0's own); every frame's own camera-to-gravity rotation is roll
    and pitch only, and within 0.3 deg of the tilt its pose in the chunk frame implies."""
    p = prediction
    R_chunk_c0 = p.T_chunk_cam[0][:3, :3]
    np.testing.assert_allclose(R_chunk_c0, R_grav_cam_from_up(R_chunk_c0.T @ [0.0, -1.0, 0.0]), atol=1e-9)
    assert rotation_error_deg(R_chunk_c0[None], p.R_grav_cam[:1])[0] < 0.3
    np.testing.assert_allclose(p.T_chunk_cam[0][:3, 3], 0.0, atol=1e-12)
    for k in range(p.num_frames):
        up_cam = p.R_grav_cam[k].T @ [0.0, -1.0, 0.0]
        np.testing.assert_allclose(p.R_grav_cam[k], R_grav_cam_from_up(up_cam), atol=1e-9)  # no yaw
        R_chunk_grav_k = p.T_chunk_cam[k][:3, :3] @ p.R_grav_cam[k].T  # gravity frame k -> chunk frame
        assert rotation_error_deg(R_chunk_grav_k[None], rot_y(yaw_of(R_chunk_grav_k))[None])[0] < 0.3


def test_the_chunk_frame_takes_the_whole_chunks_gravity(backend, chunk_frames, prediction, monkeypatch):
    """The chunk frame is built from the fusion's chunk-wide up vector, not from frame 0's own:
    tilting that one vector by 5 deg tilts the chunk frame by 5 deg and leaves every frame's
    camera-to-gravity rotation as it was."""
    from g3t_ros.backends import rgbd

    fuse_up = rgbd.fuse_up
    tilt = Rotation.from_rotvec([np.radians(5.0), 0.0, 0.0]).as_matrix()

    def tilted(*args, **kwargs):
        up_cam, up_c0 = fuse_up(*args, **kwargs)
        return up_cam, tilt @ up_c0

    monkeypatch.setattr(rgbd, "fuse_up", tilted)
    p = backend.predict(chunk_frames, chunk_id=7)
    np.testing.assert_allclose(p.R_grav_cam, prediction.R_grav_cam, atol=1e-9)
    up_chunk = prediction.T_chunk_cam[0][:3, :3].T @ [0.0, -1.0, 0.0]  # the chunk's up in camera 0
    np.testing.assert_allclose(p.T_chunk_cam[0][:3, :3], R_grav_cam_from_up(tilt @ up_chunk), atol=1e-9)


def test_pointmaps_are_depth_in_chunk_frame(prediction, chunk_frames):
    p = prediction
    assert p.points.dtype == np.float32 and p.conf.dtype == np.float32 and p.colors.dtype == np.uint8
    np.testing.assert_array_equal(p.colors[3], chunk_frames[3].rgb)
    k, (v, u) = 12, (100, 150)
    z = chunk_frames[k].depth[v, u]
    K = chunk_frames[k].K
    x_cam = np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, 1.0])
    np.testing.assert_allclose(p.points[k, v, u], (p.T_chunk_cam[k] @ x_cam)[:3], rtol=1e-5, atol=1e-5)
    # mapped to the world by the first frame's ground truth, the points lie on the true surface
    A = np.linalg.inv(p.T_chunk_cam[0])
    T_gt, _ = _aligned_at_first(p, chunk_frames)
    world_est = p.points[k] @ (T_gt[0][:3, :3] @ A[:3, :3]).T + (T_gt[0] @ A)[:3, 3]
    uu, vv = np.meshgrid(np.arange(320), np.arange(240))
    depth = chunk_frames[k].depth
    cam = np.dstack([(uu - K[0, 2]) / K[0, 0] * depth, (vv - K[1, 2]) / K[1, 1] * depth, depth])
    world_gt = cam @ T_gt[k][:3, :3].T + T_gt[k][:3, 3]
    valid = p.conf[k] > 0
    assert valid.mean() > 0.9
    assert np.median(np.linalg.norm(world_est[valid] - world_gt[valid], axis=1)) < 0.05


def test_make_backend_and_quaternion_parameter(seq, chunk_frames):
    q = quat_xyzw_from_R(seq.R_cam_imu)
    a = make_backend("rgbd", R_cam_imu=q.tolist(), **GLOBAL_SHUTTER).predict(chunk_frames[:6], 0)
    b = RgbdBackend(R_cam_imu=seq.R_cam_imu, **GLOBAL_SHUTTER).predict(chunk_frames[:6], 0)
    np.testing.assert_allclose(a.T_chunk_cam, b.T_chunk_cam, atol=1e-9)
    with pytest.raises(ValueError):
        RgbdBackend(R_cam_imu=np.eye(3) * 2)


def test_without_accelerometer_chunk_is_in_camera_frame(chunk_frames, caplog):
    frames = [dataclasses.replace(f, accel=None, accel_samples=None) for f in chunk_frames[:8]]
    with caplog.at_level(logging.WARNING, logger="g3t_ros.backends.rgbd"):
        p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 3)
    assert p.frame == "camera" and p.info["gravity"] == "none"
    assert "camera frame" in caplog.text
    np.testing.assert_allclose(p.T_chunk_cam[0], np.eye(4))
    np.testing.assert_allclose(p.R_grav_cam, np.tile(np.eye(3), (8, 1, 1)))
    T_gt, T_est = _aligned_at_first(p, frames)
    assert ape_translation_rmse(T_gt, T_est) < 0.04


def test_missing_depth_and_intrinsics_are_clear_errors(chunk_frames):
    frames = list(chunk_frames[:4])
    frames[2] = dataclasses.replace(frames[2], depth=None)
    with pytest.raises(BackendError, match="frame 2 .* no depth"):
        RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    no_k = [dataclasses.replace(f, K=None) for f in chunk_frames[:4]]
    with pytest.raises(BackendError, match="no intrinsics"):
        RgbdBackend(**GLOBAL_SHUTTER).predict(no_k, 0)
    p = RgbdBackend(intrinsics=chunk_frames[0].K, **GLOBAL_SHUTTER).predict(no_k, 0)
    np.testing.assert_allclose(p.intrinsics[0], chunk_frames[0].K)
    assert RgbdBackend(intrinsics="freiburg1").K_default[0, 0] == pytest.approx(517.3)


def test_nan_inf_depth_gets_zero_confidence(chunk_frames):
    frames = []
    for f in chunk_frames[:5]:
        depth = f.depth.copy()
        depth[:40] = np.nan
        depth[40:60] = np.inf
        depth[60:70] = -1.0
        frames.append(dataclasses.replace(f, depth=depth))
    p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    assert np.all(p.conf[:, :70] == 0) and np.all(p.points[:, :70] == 0)
    assert np.all(np.isfinite(p.points)) and np.all(np.isfinite(p.depth))
    assert np.mean(p.conf[:, 70:] > 0) > 0.9


def test_half_size_depth_is_resized_to_colour(chunk_frames):
    frames = [dataclasses.replace(f, depth=np.ascontiguousarray(f.depth[::2, ::2])) for f in chunk_frames[:5]]
    p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    assert p.depth.shape == (5, 240, 320)
    np.testing.assert_array_equal(p.depth[0, ::2, ::2], np.nan_to_num(frames[0].depth))
    bad = [dataclasses.replace(f, depth=f.depth[:, :200]) for f in chunk_frames[:3]]
    with pytest.raises(BackendError, match="aspect ratio"):
        RgbdBackend(**GLOBAL_SHUTTER).predict(bad, 0)


def _blank(frame):
    return dataclasses.replace(frame, rgb=np.full_like(frame.rgb, 128))


def test_a_frame_without_features_is_skipped_and_tracking_continues(chunk_frames):
    frames = list(chunk_frames[:10])
    frames[6] = _blank(frames[6])
    p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    assert "cut_at" not in p.info and p.info["skipped"] == [6]
    np.testing.assert_array_equal(p.stamps, [f.stamp_ns for i, f in enumerate(frames) if i != 6])
    T_gt = [np.linalg.inv(frames[0].T_world_cam_gt) @ f.T_world_cam_gt for i, f in enumerate(frames) if i != 6]
    T_est = np.linalg.inv(p.T_chunk_cam[0]) @ p.T_chunk_cam  # first camera's frame
    assert np.max(np.linalg.norm(T_est[:, :3, 3] - np.array(T_gt)[:, :3, 3], axis=1)) < 0.03


def test_worker_threads_do_not_change_the_prediction(chunk_frames):
    frames = list(chunk_frames[:10])
    frames[6] = _blank(frames[6])  # a skipped frame: the kept subset of every array
    one, three = (RgbdBackend(workers=w, **GLOBAL_SHUTTER).predict(frames, 0) for w in (1, 3))
    for name in ("stamps", "points", "conf", "depth", "colors", "T_chunk_cam", "R_grav_cam"):
        np.testing.assert_array_equal(getattr(one, name), getattr(three, name), err_msg=name)
    np.testing.assert_array_equal(one.colors[6], frames[7].rgb)
    assert one.info["skipped"] == three.info["skipped"] == [6]
    with pytest.raises(ValueError, match="workers=0 must be >= 1"):
        RgbdBackend(workers=0)


def test_overlapping_chunks_extract_the_shared_frames_once(chunk_frames):
    backend = RgbdBackend(feature_cache=16, **GLOBAL_SHUTTER)
    assert backend.predict(chunk_frames[:10], 0).info["features_cached"] == 0
    second = chunk_frames[6:16]
    p = backend.predict(second, 1)
    assert p.info["features_cached"] == 4
    fresh = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER).predict(second, 1)
    np.testing.assert_array_equal(p.T_chunk_cam, fresh.T_chunk_cam)
    assert p.info["n_inliers"] == fresh.info["n_inliers"]
    # the same stamp with other pixels is extracted again
    changed = [dataclasses.replace(f, rgb=f.rgb.copy()) for f in second[:3]] + second[3:]
    assert backend.predict(changed, 2).info["features_cached"] == 7


def test_prepared_frames_give_the_same_prediction_from_cached_features(chunk_frames):
    frames = list(chunk_frames[:10])
    backend = RgbdBackend(feature_cache=16, **GLOBAL_SHUTTER)
    backend.prepare(dataclasses.replace(frames[0], depth=None))  # predict reports it, prepare does not
    for f in frames:
        backend.prepare(f)
    p = backend.predict(frames, 0)
    assert p.info["features_cached"] == 10
    fresh = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER).predict(frames, 0)
    for name in ("points", "conf", "T_chunk_cam", "R_grav_cam"):
        np.testing.assert_array_equal(getattr(p, name), getattr(fresh, name), err_msg=name)
    off = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER)
    off.prepare(frames[0])  # no cache: nothing to prepare
    assert off.predict(frames, 0).info["features_cached"] == 0


def test_a_run_of_untrackable_frames_cuts_the_chunk(chunk_frames):
    frames = list(chunk_frames[:10])
    for i in (5, 6, 7):
        frames[i] = _blank(frames[i])
    p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    assert p.info["cut_at"] == 5 and p.num_frames == 5
    np.testing.assert_array_equal(p.stamps, [f.stamp_ns for f in frames[:5]])


def test_an_untrackable_first_frame_is_dropped(chunk_frames):
    frames = list(chunk_frames[:10])
    frames[0] = _blank(frames[0])
    p = RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)
    assert "cut_at" not in p.info and p.stamps[0] == frames[1].stamp_ns
    assert p.stamps[-1] == frames[-1].stamp_ns


def test_no_two_frames_registering_is_a_backend_error(chunk_frames):
    frames = [_blank(f) for f in chunk_frames[:6]]
    with pytest.raises(BackendError, match="tracking lost"):
        RgbdBackend(**GLOBAL_SHUTTER).predict(frames, 0)


def test_loop_chunk_bridges_the_two_places(backend, seq):
    # the synthetic path returns to its start pose after loop_seconds = 10 s (frame 100)
    frames = [seq[i] for i in (0, 1, 2, 100, 101, 102)]
    p = backend.predict(frames, 11, kind="loop")
    assert p.kind == "loop" and p.info["loop_split"] == 3 and p.info["parent"][3] in (0, 1, 2)
    T_gt, T_est = _aligned_at_first(p, frames)
    assert ape_translation_rmse(T_gt, T_est) < 0.03
    assert ape_rotation_rmse_deg(T_gt, T_est) < 0.5


def test_loop_chunk_without_overlap_is_refused(backend, seq):
    """A second half from another room (the opposite side of this one shares texture: up to 56
    inliers measured there, too close to the 60 the bridge needs)."""
    other = render_sequence(dataclasses.replace(CONFIG, frames=3, seed=CONFIG.seed + 10))
    later = 7_000_000_000  # its frames 7 s after this room's
    frames = [seq[i] for i in (0, 1, 2)] + [dataclasses.replace(other[i], stamp_ns=other[i].stamp_ns + later)
                                           for i in range(3)]
    with pytest.raises(BackendError, match="loop halves do not overlap"):
        backend.predict(frames, 12, kind="loop")



def _spy(monkeypatch, owner, name) -> list:
    """Wrap ``owner.name`` so that each call's [args, result] is recorded (result None when the call
    raised); returns the record."""
    calls, function = [], getattr(owner, name)

    def spied(*args):
        call = [args, None]
        calls.append(call)
        call[1] = function(*args)
        return call[1]

    monkeypatch.setattr(owner, name, spied)
    return calls


def test_the_pipeline_extracts_each_keyframe_once_for_the_loop_detector_and_the_tracker(seq, monkeypatch):
    """Every 2nd frame a keyframe (52), 10/3 chunks, the revisit at frame 100 makes loop chunks:
    each keyframe's ORB features are extracted once (by the backend's prepare), and the very same
    objects are what the loop detector verifies with and what tracking lifts, loop chunks included.

    Counted per keyframe, whatever RANSAC decides at its margins: a keyframe is lifted once for
    the sequential chunks (the feature cache serves the overlap) and once more for every loop
    chunk that holds it, whether or not that loop chunk is then accepted (its archived keyframes
    are new frames to the cache, with the features they carried)."""
    from g3t_ros.backends import rgbd
    from g3t_ros.features import OrbExtractor
    from g3t_ros.inference.loops import LoopConfig, LoopDetector
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig

    extractions = _spy(monkeypatch, OrbExtractor, "__call__")
    loop_adds = _spy(monkeypatch, LoopDetector, "add")
    lifts = _spy(monkeypatch, rgbd, "lift_features")
    predictions = _spy(monkeypatch, RgbdBackend, "_predict")  # (self, frames, chunk_id, kind, pool)
    config = PipelineConfig(chunk_size=10, overlap=3, keyframe_every=2, loop=LoopConfig(min_gap_keyframes=20))
    pipeline = InferencePipeline(RgbdBackend(R_cam_imu=seq.R_cam_imu, **GLOBAL_SHUTTER), config)
    for i in range(len(seq)):
        pipeline.push(seq[i])
    pipeline.flush()
    loop_chunks = [args[1] for args, _ in predictions if args[3] == "loop"]
    assert pipeline.stats["keyframes"] == 52 and loop_chunks
    extracted = [id(features) for _, features in extractions]
    assert len(extracted) == 52
    assert [id(args[2]) for args, _ in loop_adds] == extracted  # add(self, rgb, features)
    lifted = collections.Counter(id(args[0]) for args, _ in lifts)  # lift_features(orb, depth, K)
    in_loops = collections.Counter(id(frame.orb_features) for frames in loop_chunks for frame in frames)
    assert set(lifted) == set(extracted) and set(in_loops) <= set(extracted)
    assert {features: lifted[features] - in_loops[features] for features in extracted} == dict.fromkeys(extracted, 1)


def test_features_a_frame_carries_are_used_only_when_they_are_of_the_image_tracked(chunk_frames, monkeypatch):
    """Features of the image as delivered serve a pinhole frame; a frame with lens distortion is
    tracked on its undistorted image, so it is extracted again (and the prediction is unchanged)."""
    from g3t_ros.features import OrbExtractor

    extractions = _spy(monkeypatch, OrbExtractor, "__call__")
    pinhole = [dataclasses.replace(f) for f in chunk_frames[:6]]
    carried = [f.orb(OrbExtractor()) for f in pinhole]
    p = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER).predict(pinhole, 0)
    assert len(extractions) == 6 and p.info["n_features"] == [f.count for f in carried]

    lens = np.array([0.05, -0.02, 0.0, 0.0, 0.0])
    distorted = [dataclasses.replace(f, distortion=lens) for f in chunk_frames[:6]]
    fresh = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER).predict(distorted, 0)
    for f in distorted:
        f.orb(OrbExtractor())
    extractions.clear()
    p = RgbdBackend(feature_cache=0, **GLOBAL_SHUTTER).predict(distorted, 0)
    assert len(extractions) == 6 and all(features.lens is not None for _, features in extractions)
    np.testing.assert_array_equal(p.T_chunk_cam, fresh.T_chunk_cam)
    assert p.info["n_inliers"] == fresh.info["n_inliers"]
    assert all(f.orb_features.lens is None for f in distorted)  # predict leaves its frames as they came


def test_a_bundle_adjustment_that_moves_a_pose_too_far_is_rejected(chunk_frames, seq, monkeypatch):
    from g3t_ros.backends import bundle

    adjust = bundle.adjust

    def far(features, Ks, T_c0_cam, tracks, **kwargs):
        result = adjust(features, Ks, T_c0_cam, tracks, **kwargs)
        T = result.T_c0_cam.copy()
        T[-1, :3, 3] += [0.5, 0.0, 0.0]
        return dataclasses.replace(result, T_c0_cam=T)

    tracked = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, bundle_adjust=False, **GLOBAL_SHUTTER).predict(
        chunk_frames, 0)
    monkeypatch.setattr(bundle, "adjust", far)
    p = RgbdBackend(R_cam_imu=seq.R_cam_imu, dense=False, **GLOBAL_SHUTTER).predict(chunk_frames, 0)
    moved_m = float(p.info["bundle"]["rejected"].split("moved a pose by ")[1].split(" m")[0])
    assert moved_m > 0.45
    np.testing.assert_allclose(p.T_chunk_cam, tracked.T_chunk_cam, atol=1e-9)


def test_a_registration_implying_impossible_motion_is_refused(chunk_frames, seq):
    """The synthetic path moves at most 0.45 m/s and 35 deg/s: within the default limits nothing is
    refused; below the path's own speed every registration is refused and the chunk cannot be
    tracked (the limit is what decides, not the inliers)."""
    p = RgbdBackend(R_cam_imu=seq.R_cam_imu, **GLOBAL_SHUTTER).predict(chunk_frames[:8], 0)
    assert p.info["refused_jumps"] == 0 and p.num_frames == 8
    speeds = np.linalg.norm(np.diff([f.T_world_cam_gt[:3, 3] for f in chunk_frames[:8]], axis=0), axis=1) * CONFIG.fps
    assert speeds.min() > 0.02
    with pytest.raises(BackendError, match="tracking lost"):
        RgbdBackend(R_cam_imu=seq.R_cam_imu, max_speed_m_s=0.01, **GLOBAL_SHUTTER).predict(chunk_frames[:8], 0)
