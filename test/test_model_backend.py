"""The g3t and vggt network backends (tiny configuration, random weights, CPU): chunk contents,
gravity with the accelerometer, point-head vs depth pointmaps, and bad input."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from g3t_ros.backends import BackendError, make_backend
from g3t_ros.frame import Frame
from g3t_ros.geometry import R_grav_cam_from_up, up_from_accel
from g3t_ros.model import memory
from g3t_ros.model.factory import build_model
from g3t_ros.model.poses import roll_pitch_only, unproject_depth

ACCEL = np.array([0.8, -9.6, 1.1])  # TUM accelerometer axes: up_cam ~ (-ax, -ay, az)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("ckpt")
    paths = {}
    for kind in ("g3t", "vggt"):
        paths[kind] = root / f"{kind}.pt"
        torch.save(build_model(kind, "tiny").state_dict(), paths[kind])
    return paths


def frames(n=2, h=240, w=320, seed=0, accel=ACCEL):
    rng = np.random.default_rng(seed)
    return [Frame(stamp_ns=1_000_000_000 + i * 33_000_000, rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                  accel=None if accel is None else accel + 0.01 * i) for i in range(n)]


def test_g3t_backend_chunk(checkpoints):
    backend = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny", device="cpu")
    chunk = backend.predict(frames(), chunk_id=7, kind="loop")
    assert (chunk.chunk_id, chunk.kind, chunk.frame, chunk.metric) == (7, "loop", "gravity", False)
    assert chunk.points.shape == (2, 392, 518, 3) and chunk.colors.shape == (2, 392, 518, 3)
    assert chunk.conf.min() >= 1 and chunk.depth.min() > 0 and chunk.depth_conf.min() >= 1
    np.testing.assert_allclose(chunk.intrinsics[:, 0, 2], 259.0)
    np.testing.assert_allclose(chunk.intrinsics[:, 1, 2], 196.0)
    for T, R_gc in zip(chunk.T_chunk_cam, chunk.R_grav_cam):
        R_g1_gi = T[:3, :3] @ R_gc.T               # gravity frames differ by a yaw only
        np.testing.assert_allclose(R_g1_gi[1], [0, 1, 0], atol=1e-9)
    # points_from="depth": the pointmaps are the depth unprojected with the composed poses
    backend_d = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny", device="cpu",
                             points_from="depth")
    chunk_d = backend_d.predict(frames(), chunk_id=7)
    np.testing.assert_allclose(chunk_d.depth, chunk.depth, rtol=1e-5)
    np.testing.assert_allclose(chunk_d.points, unproject_depth(chunk.depth, chunk.intrinsics, chunk.T_chunk_cam),
                               rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(chunk_d.conf, chunk.depth_conf)
    # project_roll_pitch: the same poses and points, R_grav_cam reduced to roll and pitch, the yaw reported
    chunk_rp = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny", device="cpu",
                            project_roll_pitch=True).predict(frames(), chunk_id=7)
    np.testing.assert_array_equal(chunk_rp.T_chunk_cam, chunk.T_chunk_cam)
    np.testing.assert_array_equal(chunk_rp.points, chunk.points)
    R_rp, yaw_deg = roll_pitch_only(np.swapaxes(chunk.R_grav_cam, 1, 2))
    np.testing.assert_allclose(chunk_rp.R_grav_cam, R_rp, atol=1e-12)
    assert chunk.info["local_yaw_deg_max"] == chunk_rp.info["local_yaw_deg_max"] == pytest.approx(yaw_deg.max())
    assert (chunk.info["project_roll_pitch"], chunk_rp.info["project_roll_pitch"]) == (False, True)
    for R_gc in chunk_rp.R_grav_cam:                # roll and pitch only: no yaw left
        np.testing.assert_allclose(roll_pitch_only(R_gc.T[None])[1], 0.0, atol=1e-6)


def test_vggt_backend_camera_and_imu_gravity(checkpoints):
    camera = make_backend("vggt", checkpoint=str(checkpoints["vggt"]), size="tiny", device="cpu").predict(frames(), 0)
    assert camera.frame == "camera"
    np.testing.assert_array_equal(camera.R_grav_cam, np.repeat(np.eye(3)[None], 2, axis=0))
    imu = make_backend("vggt", checkpoint=str(checkpoints["vggt"]), size="tiny", device="cpu",
                       gravity="imu").predict(frames(), 0)
    assert imu.frame == "gravity"
    R = R_grav_cam_from_up(up_from_accel(ACCEL))
    np.testing.assert_allclose(imu.points, camera.points @ R.T.astype(np.float32), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(imu.T_chunk_cam[:, :3, :3], R @ camera.T_chunk_cam[:, :3, :3], atol=1e-9)
    for T, R_gc in zip(imu.T_chunk_cam, imu.R_grav_cam):
        R_g1_gi = T[:3, :3] @ R_gc.T
        np.testing.assert_allclose(R_g1_gi[1], [0, 1, 0], atol=1e-9)
    with pytest.raises(BackendError, match="accelerometer"):
        make_backend("vggt", checkpoint=str(checkpoints["vggt"]), size="tiny", device="cpu",
                     gravity="imu").predict(frames(accel=None), 0)


def test_bad_checkpoints(checkpoints, tmp_path):
    with pytest.raises(BackendError, match="needs a checkpoint"):
        make_backend("g3t", size="tiny")
    with pytest.raises(BackendError, match="not found"):
        make_backend("g3t", checkpoint=str(tmp_path / "missing.pt"), size="tiny", device="cpu")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00garbage")
    with pytest.raises(BackendError, match="cannot read"):
        make_backend("vggt", checkpoint=str(garbage), size="tiny", device="cpu")
    with pytest.raises(BackendError) as err:
        make_backend("g3t", checkpoint=str(checkpoints["vggt"]), size="tiny", device="cpu")
    msg = str(err.value)
    assert "missing keys: global_camera_head." in msg and "unexpected keys: camera_head." in msg


def test_bad_chunks(checkpoints, monkeypatch):
    backend = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny", device="cpu",
                           max_frames_in_memory=2)
    with pytest.raises(BackendError, match="at most 2 frames fit"):
        backend.predict(frames(3), 0)
    mixed = frames(1) + frames(1, h=180, w=320, seed=1)
    with pytest.raises(BackendError, match="different shapes"):
        backend.predict(mixed, 0)
    with pytest.raises(BackendError, match="empty chunk"):
        backend.predict([], 0)
    # automatic limit: with little free memory the error names the number of frames that fit
    auto = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny", device="cpu")
    budget = memory.estimate_inference_bytes(auto.cfg, 4, 392, 518, auto.frames_per_slice)
    monkeypatch.setattr(memory, "available_bytes", lambda device: int(budget / 0.9) + 1)
    fit = memory.max_frames_that_fit(auto.cfg, 392, 518, budget + 1, auto.frames_per_slice)
    assert fit == 4
    with pytest.raises(BackendError, match="at most 4 frames fit"):
        auto.predict(frames(6), 0)


def test_bench_child_reports_time_and_memory():
    from g3t_ros.bench.model import _cpu_child

    cfg = {"model": "vggt", "size": "tiny", "frames": 2, "height": 56, "width": 70, "repeats": 1,
           "frames_per_slice": 1, "keep_all": True}
    result = _cpu_child(cfg)
    assert result["time_s"] > 0 and result["peak_total_mb"] > result["peak_mb"] >= 0
    expected_weights = sum(p.numel() for p in build_model("vggt", "tiny", init="empty").parameters()) * 4 / 1e6
    assert result["weights_mb"] == pytest.approx(expected_weights)


def test_out_of_memory_becomes_backend_error(checkpoints, monkeypatch):
    backend = make_backend("vggt", checkpoint=str(checkpoints["vggt"]), size="tiny", device="cpu")

    def exhausted(*args, **kwargs):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")

    monkeypatch.setattr(backend, "model", exhausted)
    monkeypatch.setattr(memory, "available_bytes", lambda device: 2 * memory.estimate_inference_bytes(
        backend.cfg, 3, 392, 518, backend.frames_per_slice))
    with pytest.raises(BackendError, match=r"out of memory on cpu for a chunk of 2 frames .*about \d+ frames fit"):
        backend.predict(frames(2), 0)
