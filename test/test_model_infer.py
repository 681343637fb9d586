"""``g3t infer`` on a small random-weight configuration (tiny, CPU) and real TUM images: output
names and shapes, agreement with the g3t backend's chunk for the same images, .npy input used
as it is, the PLY, VGGT, and bad input."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from g3t_ros.backends import make_backend
from g3t_ros.cli import main as g3t
from g3t_ros.io.image_sources import read_image_folder
from g3t_ros.io.ply import read_ply
from g3t_ros.model.factory import build_model
from g3t_ros.model.infer import load_images

S, H, W = 3, 392, 518  # TUM 640x480 -> 518x392


@pytest.fixture(scope="module")
def images_dir(tum_rpy, tmp_path_factory):
    folder = tmp_path_factory.mktemp("images")
    for path in sorted((tum_rpy / "rgb").glob("*.png"))[:60:20]:
        shutil.copy(path, folder / path.name)
    return folder


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Random tiny weights; the local head's fov bias at ~1 rad, so that no fov needs clamping
    and the backend's intrinsics are the published ones."""
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("ckpt")
    g3t = build_model("g3t", "tiny")
    with torch.no_grad():
        g3t.local_camera_head.pose_branch.fc2.weight[4:] *= 0.01
        g3t.local_camera_head.pose_branch.fc2.bias[4:] = 0.25   # 4 refinement steps: fov ~ 1 rad
    paths = {"g3t": root / "g3t.pt", "vggt": root / "vggt.pt"}
    torch.save(g3t.state_dict(), paths["g3t"])
    torch.save(build_model("vggt", "tiny").state_dict(), paths["vggt"])
    return paths


def assert_equal_to_float32_scale(actual, expected, err_msg: str = "") -> None:
    """Equal up to 1e-5 x the largest magnitude in ``expected``: float32 inference on the same
    input agrees to the last bits only on one CPU and one memory layout (MKL and oneDNN choose
    kernels by both; 4.7e-7 of the scale seen between two layouts on an AVX2 CPU)."""
    expected = np.asarray(expected, dtype=np.float64)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-5 * max(np.abs(expected).max(), 1e-30),
                               err_msg=err_msg)


def run_infer(*argv) -> int:
    return g3t(["infer", *map(str, argv)])


def test_infer_outputs_and_agreement_with_the_backend(images_dir, checkpoints, tmp_path):
    out_path, ply = tmp_path / "out.npz", tmp_path / "points.ply"
    assert run_infer(checkpoints["g3t"], images_dir, "--out", out_path, "--size", "tiny", "--device", "cpu",
                     "--ply", ply) == 0
    out = np.load(out_path)
    assert {k: out[k].shape for k in out.files} == {
        "local_pose_enc": (S, 6), "global_pose_enc": (S, 5), "depth": (S, H, W, 1), "depth_conf": (S, H, W),
        "world_points": (S, H, W, 3), "world_points_conf": (S, H, W), "w2c": (S, 4, 4), "intrinsics": (S, 3, 3),
        "R_grav_cam": (S, 3, 3), "image_names": (S,)}
    assert list(out["image_names"]) == sorted(p.name for p in images_dir.iterdir())
    chunk = make_backend("g3t", checkpoint=str(checkpoints["g3t"]), size="tiny",
                         device="cpu").predict(list(read_image_folder(images_dir)), chunk_id=0)
    assert chunk.info["fov_clamped"] == 0
    # the same model, preprocessing and decoding, fed by two readers of the same images
    assert_equal_to_float32_scale(chunk.points, out["world_points"])
    assert_equal_to_float32_scale(chunk.conf, out["world_points_conf"])
    assert_equal_to_float32_scale(chunk.depth, out["depth"][..., 0])
    assert_equal_to_float32_scale(chunk.depth_conf, out["depth_conf"])
    assert_equal_to_float32_scale(chunk.T_chunk_cam, np.linalg.inv(out["w2c"]))
    assert_equal_to_float32_scale(chunk.intrinsics, out["intrinsics"])
    assert_equal_to_float32_scale(chunk.R_grav_cam, out["R_grav_cam"])
    xyz, rgb = read_ply(ply)
    keep = out["world_points_conf"] >= 0.75 * out["world_points_conf"].mean()
    np.testing.assert_array_equal(xyz, out["world_points"][keep])
    np.testing.assert_array_equal(rgb, chunk.colors[keep])


def test_infer_takes_npy_as_it_is_and_vggt(images_dir, checkpoints, tmp_path):
    images, _ = load_images(images_dir)
    np.save(tmp_path / "images.npy", images.astype(np.float64))
    for source, name in ((tmp_path / "images.npy", "npy.npz"), (images_dir, "dir.npz")):
        assert run_infer(checkpoints["g3t"], source, "--out", tmp_path / name, "--size", "tiny", "--device", "cpu") == 0
    from_npy, from_dir = np.load(tmp_path / "npy.npz"), np.load(tmp_path / "dir.npz")
    assert list(from_npy["image_names"]) == [f"images.npy[{i}]" for i in range(S)]
    for key in from_dir.files:  # the same pixels, another buffer: MKL's kernels move the last bits
        if key != "image_names":
            assert_equal_to_float32_scale(from_npy[key], from_dir[key], err_msg=key)
    np.save(tmp_path / "small.npy", images[:, :, :280, :392])  # any multiple of 14 is used as it is
    assert run_infer(checkpoints["vggt"], tmp_path / "small.npy", "--out", tmp_path / "vggt.npz", "--size", "tiny",
                     "--device", "cpu", "--model", "vggt") == 0
    vggt = np.load(tmp_path / "vggt.npz")
    assert vggt["pose_enc"].shape == (S, 9) and vggt["world_points"].shape == (S, 280, 392, 3)
    assert "R_grav_cam" not in vggt.files
    np.testing.assert_array_equal(vggt["intrinsics"][:, :2, 2], np.tile([196.0, 140.0], (S, 1)))


BAD_INPUTS = {
    "empty-folder": (lambda d: d / "empty", "no image files"),
    "unreadable-image": (lambda d: d / "broken", "unreadable image"),
    "npy-wrong-shape": (lambda d: d / "wrong.npy", "expected a float array"),
    "npy-out-of-range": (lambda d: d / "range.npy", "values must be finite and in"),
    "missing": (lambda d: d / "nowhere", "image folder not found"),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_infer_bad_input_is_one_line(checkpoints, tmp_path, capsys, case):
    (tmp_path / "empty").mkdir()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "a.png").write_bytes(b"not a png")
    np.save(tmp_path / "wrong.npy", np.zeros((2, 3, 30, 42), dtype=np.float32))
    np.save(tmp_path / "range.npy", np.full((1, 3, 28, 42), 2.0, dtype=np.float32))
    where, text = BAD_INPUTS[case]
    assert run_infer(checkpoints["g3t"], where(tmp_path), "--out", tmp_path / "o.npz", "--size", "tiny",
                     "--device", "cpu") == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1 and not (tmp_path / "o.npz").exists()


def test_infer_bad_checkpoint(images_dir, checkpoints, tmp_path, capsys):
    assert run_infer(tmp_path / "none.safetensors", images_dir, "--out", tmp_path / "o.npz", "--size", "tiny",
                     "--device", "cpu") == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert run_infer(checkpoints["vggt"], images_dir, "--out", tmp_path / "o.npz", "--size", "tiny",
                     "--device", "cpu") == 2
    assert "looks like a VGGT checkpoint" in capsys.readouterr().err


def test_out_of_memory_on_the_cpu_is_one_line(checkpoints, tmp_path, capsys, monkeypatch):
    """The CPU allocator's failure is a RuntimeError, not torch.OutOfMemoryError: run_network
    turns both into NetworkOutOfMemory, which `g3t infer` reports in one line, writing nothing."""
    from g3t_ros.model.vggt import GeometryNetwork

    def exhausted(self, *args, **kwargs):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: can't allocate memory")

    monkeypatch.setattr(GeometryNetwork, "forward", exhausted)
    np.save(tmp_path / "x.npy", np.full((2, 3, 28, 42), 0.5, dtype=np.float32))
    assert run_infer(checkpoints["g3t"], tmp_path / "x.npy", "--out", tmp_path / "o.npz", "--size", "tiny",
                     "--device", "cpu") == 1
    err = capsys.readouterr().err
    assert "out of memory on cpu for 2 images" in err and err.count("\n") == 1 and not (tmp_path / "o.npz").exists()


def test_run_network_clamps_overflowing_confidence():
    from g3t_ros.model.inference import run_network

    def network(images, frames_per_slice=None):
        conf = torch.tensor([[[1.0, float("inf")]]])
        return {"depth_conf": conf, "depth": torch.ones(1, 1, 2)}

    out = run_network(network, np.zeros((1, 3, 14, 14), dtype=np.float32), torch.device("cpu"))
    assert out["depth_conf"].tolist() == [[1.0, np.finfo(np.float32).max]]
    assert out["depth"].tolist() == [[1.0, 1.0]]
