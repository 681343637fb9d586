"""Checkpoint forms as users have them (made with the safetensors package and torch.save): a
Hugging Face model folder (config.json + model.safetensors, pytorch_model.bin, or VGGT-1B's
model.pt), a .safetensors file, a .pt/.pth/.bin state dict bare or wrapped; memory-mapped
safetensors; damaged safetensors files and folders without weights refused."""
from __future__ import annotations

import hashlib
import json
import os

import pytest
import torch
from safetensors.torch import save_file, save_model

from g3t_ros.backends import BackendError, make_backend
from g3t_ros.model.checkpoint import CheckpointError, load_checkpoint, read_state_dict
from g3t_ros.model.factory import build_model

PUBLISHED_CONFIG = {"embed_dim": 1024, "enable_depth": True, "enable_gravity_camera_heads": True,
                    "enable_point": True, "img_size": 518, "patch_size": 14}


@pytest.fixture(scope="module")
def g3t_model():
    torch.manual_seed(0)
    return build_model("g3t", "tiny").eval()


def _hf_folder(root, model, weights: str):
    """A folder like PyTorchModelHubMixin.save_pretrained's (safetensors) or an older .bin one."""
    root.mkdir()
    (root / "config.json").write_text(json.dumps(PUBLISHED_CONFIG))
    if weights == "model.safetensors":
        save_model(model, str(root / weights), metadata={"format": "pt"})  # what save_pretrained calls
    else:
        torch.save(model.state_dict(), root / weights)
    return root


FORMS = {
    "folder-model.safetensors": lambda d, m: _hf_folder(d / "snapshot", m, "model.safetensors"),
    "folder-pytorch_model.bin": lambda d, m: _hf_folder(d / "snapshot", m, "pytorch_model.bin"),
    "folder-model.pt": lambda d, m: _hf_folder(d / "snapshot", m, "model.pt"),
    "file.safetensors": lambda d, m: (save_file(m.state_dict(), str(d / "g3t.safetensors")), d / "g3t.safetensors")[1],
    "pt-bare": lambda d, m: (torch.save(m.state_dict(), d / "g3t.pt"), d / "g3t.pt")[1],
    "pth-under-model": lambda d, m: (torch.save({"model": m.state_dict(), "epoch": 3}, d / "g3t.pth"),
                                     d / "g3t.pth")[1],
    "bin-under-state_dict": lambda d, m: (torch.save({"state_dict": m.state_dict()}, d / "g3t.bin"), d / "g3t.bin")[1],
}


@pytest.mark.parametrize("form", FORMS)
def test_every_form_loads_the_same_weights(tmp_path, g3t_model, form):
    path = FORMS[form](tmp_path, g3t_model)
    model = build_model("g3t", "tiny", init="empty")
    report = load_checkpoint(model, path)
    expected = g3t_model.state_dict()
    assert report.loaded == len(expected) and report.ignored == [] and report.converted == 0
    assert report.path.startswith(str(path))  # the folder's weights file is named
    got = model.state_dict()
    assert list(got) == list(expected)
    assert all(torch.equal(got[k], expected[k]) for k in expected)


def test_folder_prefers_safetensors_and_the_backend_takes_folders(tmp_path, g3t_model):
    folder = _hf_folder(tmp_path / "snapshot", g3t_model, "model.safetensors")
    (folder / "model.pt").write_bytes(b"not read: model.safetensors comes first")
    backend = make_backend("g3t", checkpoint=str(folder), size="tiny", device="cpu")
    assert backend.load_report.path == str(folder / "model.safetensors")


def test_safetensors_are_memory_mapped(tmp_path, g3t_model):
    path = tmp_path / "mapped.safetensors"
    save_file(g3t_model.state_dict(), str(path))
    state = read_state_dict(path)
    with open("/proc/self/maps") as f:
        assert str(path) in f.read()
    assert torch.equal(state["aggregator.camera_token"], g3t_model.aggregator.camera_token.detach())


def test_vggt_release_folder_drops_the_track_head(tmp_path):
    torch.manual_seed(1)
    state = build_model("vggt", "tiny").state_dict()
    state["track_head.tracker.query_ref_token"] = torch.zeros(1, 2, 1, 8)
    folder = tmp_path / "VGGT-1B"
    folder.mkdir()
    save_file(state, str(folder / "model.safetensors"))
    report = load_checkpoint(build_model("vggt", "tiny", init="empty"), folder)
    assert report.ignored == ["track_head.tracker.query_ref_token"] and report.loaded == len(state) - 1


def test_folder_without_weights(tmp_path):
    folder = tmp_path / "snapshot"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(PUBLISHED_CONFIG))
    with pytest.raises(CheckpointError, match=r"checkpoint not found: folder .* holds none of model.safetensors"):
        load_checkpoint(build_model("g3t", "tiny", init="empty"), folder)
    with pytest.raises(BackendError, match="holds none of"):
        make_backend("g3t", checkpoint=str(folder), size="tiny", device="cpu")


def _flip_last_byte(data: bytes) -> bytes:
    return data[:-1] + bytes([data[-1] ^ 0xFF])


DAMAGED = {
    "empty": lambda good: b"",
    "one-byte-short": lambda good: good[:-1],
    "header-cut": lambda good: good[:40],
    "header-garbage": lambda good: good[:8] + b"#" * 16 + good[24:],
    "text": lambda good: b"weights: none\n",
}


@pytest.mark.parametrize("case", DAMAGED)
def test_damaged_safetensors_cannot_be_read(tmp_path, g3t_model, case):
    good = tmp_path / "good.safetensors"
    save_file(g3t_model.state_dict(), str(good))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(DAMAGED[case](good.read_bytes()))
    with pytest.raises(BackendError, match=r"cannot read checkpoint .*bad\.safetensors: SafetensorError") as err:
        make_backend("g3t", checkpoint=str(bad), size="tiny", device="cpu")
    assert "\n" not in str(err.value)


def test_damaged_bytes_caught_by_the_sha256_hugging_face_recorded(tmp_path, g3t_model):
    """Tensor bytes flipped (the header intact) are caught where Hugging Face recorded the
    file's SHA-256: a cache blob's name, a --local-dir download's metadata; intact files load."""
    source = tmp_path / "source.safetensors"
    save_file(g3t_model.state_dict(), str(source))
    data = source.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    # the hub cache: snapshots/<revision>/model.safetensors -> ../../blobs/<sha256>
    cache = tmp_path / "models--thatbrguy--g3t"
    (cache / "blobs").mkdir(parents=True)
    (cache / "snapshots" / "abc123").mkdir(parents=True)
    (cache / "blobs" / sha).write_bytes(data)
    os.symlink(f"../../blobs/{sha}", cache / "snapshots" / "abc123" / "model.safetensors")
    snapshot = cache / "snapshots" / "abc123"
    assert load_checkpoint(build_model("g3t", "tiny", init="empty"), snapshot).loaded == len(g3t_model.state_dict())
    (cache / "blobs" / sha).write_bytes(_flip_last_byte(data))
    with pytest.raises(CheckpointError, match="is damaged: its SHA-256 differs"):
        load_checkpoint(build_model("g3t", "tiny", init="empty"), snapshot)
    # huggingface-cli download thatbrguy/g3t --local-dir DIR
    local = tmp_path / "local"
    (local / ".cache" / "huggingface" / "download").mkdir(parents=True)
    (local / ".cache" / "huggingface" / "download" / "model.safetensors.metadata").write_text(
        f"0123abcd\n{sha}\n1700000000.0\n")
    (local / "model.safetensors").write_bytes(data)
    assert load_checkpoint(build_model("g3t", "tiny", init="empty"), local).loaded == len(g3t_model.state_dict())
    (local / "model.safetensors").write_bytes(_flip_last_byte(data))
    with pytest.raises(CheckpointError, match="is damaged"):
        load_checkpoint(build_model("g3t", "tiny", init="empty"), local)
    # without a recorded hash the same damage cannot be seen (documented): it loads
    plain = tmp_path / "plain.safetensors"
    plain.write_bytes(_flip_last_byte(data))
    state, expected = read_state_dict(plain), g3t_model.state_dict()
    assert sum(not torch.equal(state[k], expected[k]) for k in expected) == 1
