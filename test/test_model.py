"""The VGGT / G3T networks: checkpoint layouts against the published manifests (VGGT-1B, G3T),
conversion, output ranges, frame-permutation symmetry, Procrustes-RANSAC, preprocessing sizes.
Pose decoding: test_model_poses.py; checkpoint forms: test_model_checkpoints.py."""
from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from g3t_ros.cli import main as g3t_command
from g3t_ros.geometry import rotation_error_deg
from g3t_ros.model import convert, gravity_ransac
from g3t_ros.model.checkpoint import CheckpointError, load_checkpoint, load_state_dict_strict
from g3t_ros.model.factory import build_model
from g3t_ros.model.g3t import GLOBAL_FROM_VGGT, LOCAL_FROM_VGGT
from g3t_ros.model.poses import g3t_poses, invert_rigid, vggt_T_cam_world
from g3t_ros.model.preprocess import PreprocessError, crop_resize_for, preprocess_images

MANIFESTS = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "model"
DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def manifest_state_dict(name: str = "vggt_1b_state_dict.tsv") -> dict[str, torch.Tensor]:
    """Every tensor of a published checkpoint (VGGT-1B's model.pt; G3T's model.safetensors), in
    its order, as meta tensors of the manifest's shape and dtype."""
    manifest = MANIFESTS / name
    if not manifest.is_file():
        pytest.skip(f"manifest not found at {manifest}")
    state = {}
    for line in manifest.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        key, shape, dtype = line.split("\t")
        dims = tuple(int(d) for d in shape.strip("()").split(",") if d.strip())
        state[key] = torch.empty(dims, dtype=DTYPES[dtype], device="meta")
    return state


# -- layout -----------------------------------------------------------------------------------

def test_vggt_1b_loads_manifest_strictly():
    state = manifest_state_dict()
    assert len(state) == 1797
    model = build_model("vggt", "1b", init="empty")
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    non_track = {k: tuple(v.shape) for k, v in state.items() if not k.startswith("track_head.")}
    assert expected == non_track
    report = load_state_dict_strict(model, state)
    assert report.loaded == len(non_track) == 1403
    assert len(report.ignored) == 394 and all(k.startswith("track_head.") for k in report.ignored)
    assert "ignored 394 track_head tensors" in report.summary()
    assert sum(p.numel() for p in model.parameters()) == 1_190_596_120  # 1,256,537,516 minus the track head


def test_g3t_1b_is_the_published_layout_and_convert_vggt_writes_it():
    """The published G3T's 1472 tensors (names, order, shapes) are this model's state dict, and
    what convert-vggt makes from VGGT-1B's manifest, tensor for tensor in the same order."""
    published = manifest_state_dict("g3t_1b_state_dict.tsv")
    assert len(published) == 1472
    model = build_model("g3t", "1b", init="empty")
    as_listed = [(k, tuple(v.shape)) for k, v in published.items()]
    assert [(k, tuple(v.shape)) for k, v in model.state_dict().items()] == as_listed
    report = load_state_dict_strict(model, published)
    assert (report.loaded, report.ignored, report.converted) == (1472, [], 0)
    g3t_state = convert.convert_vggt_state_dict(manifest_state_dict())
    assert [(k, tuple(v.shape)) for k, v in g3t_state.items()] == as_listed


def test_wrong_model_checkpoint_lists_missing_and_unexpected(tmp_path):
    path = tmp_path / "vggt.pt"
    torch.save(build_model("vggt", "tiny").state_dict(), path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(build_model("g3t", "tiny", init="empty"), path)
    e = err.value
    assert e.missing and all(k.startswith(("local_camera_head.", "global_camera_head.")) for k in e.missing)
    assert e.unexpected and all(k.startswith("camera_head.") for k in e.unexpected)
    assert "missing keys" in str(e) and "unexpected keys" in str(e) and "convert-vggt" in str(e)
    # a 1b checkpoint into the tiny model: shape mismatches are listed too
    with pytest.raises(CheckpointError, match="shape mismatches"):
        load_state_dict_strict(build_model("vggt", "tiny", init="empty"),
                               {k: v for k, v in manifest_state_dict().items()})


def test_missing_and_unreadable_checkpoint(tmp_path):
    model = build_model("vggt", "tiny", init="empty")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(model, tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(model, bad)


def test_convert_cli_slices_the_camera_head(tmp_path):
    """Both G3T heads of a converted checkpoint reproduce VGGT's first refinement step on the
    kept encoding entries (VGGT's fov ReLU off, the G3T heads having none); written as
    safetensors, in the published order."""
    torch.manual_seed(0)
    vggt = build_model("vggt", "tiny").eval()
    vggt.camera_head.relu_from = None
    with torch.no_grad():  # the dropped components of the empty token at 0: iteration 1 then matches exactly
        vggt.camera_head.empty_pose_tokens.normal_()
    src, dst = tmp_path / "vggt.pt", tmp_path / "g3t.safetensors"
    state = vggt.state_dict()
    state["track_head.tracker.query_ref_token"] = torch.zeros(1, 2, 1, 8)  # dropped, not an error
    torch.save(state, src)
    assert g3t_command(["convert-vggt", str(src), str(dst), "--size", "tiny"]) == 0
    g3t = build_model("g3t", "tiny", init="empty")
    assert load_checkpoint(g3t, dst).loaded == len(g3t.state_dict())
    from safetensors import safe_open

    with safe_open(dst, "pt") as f:
        assert sorted(f.keys()) == sorted(g3t.state_dict())
    g3t.eval()
    layer = torch.randn(1, 3, 6, 2 * g3t.cfg.embed_dim)
    original = vggt.camera_head.empty_pose_tokens.detach().clone()
    for head, index in ((g3t.local_camera_head, LOCAL_FROM_VGGT), (g3t.global_camera_head, GLOBAL_FROM_VGGT)):
        zeroed = original.clone()
        keep = torch.zeros(9, dtype=torch.bool)
        keep[list(index)] = True
        zeroed[..., ~keep] = 0
        with torch.no_grad():
            vggt.camera_head.empty_pose_tokens.copy_(zeroed)
            first_vggt = vggt.camera_head(layer)[0]
            first = head(layer)[0]
        torch.testing.assert_close(first, first_vggt[..., list(index)], rtol=1e-5, atol=1e-5)
    a = g3t.local_camera_head.trunk[0].attn.qkv.weight
    b = g3t.global_camera_head.trunk[0].attn.qkv.weight
    assert torch.equal(a, b) and a.data_ptr() != b.data_ptr()  # equal values, separate storage
    torch.testing.assert_close(g3t.aggregator.frame_blocks[1].mlp.fc1.weight,
                               vggt.aggregator.frame_blocks[1].mlp.fc1.weight)
    assert g3t_command(["convert-vggt", str(dst), str(tmp_path / "again.pt"), "--size",
                        "tiny"]) == 2  # a G3T checkpoint is not a VGGT one


# -- outputs ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def g3t_tiny():
    torch.manual_seed(1)
    model = build_model("g3t", "tiny").eval()
    with torch.no_grad():  # make frame 1's learned tokens clearly different from the others'
        model.aggregator.camera_token.normal_()
        model.aggregator.register_token.normal_()
    return model


def test_output_names_shapes_and_ranges(g3t_tiny):
    images = torch.rand(1, 3, 3, 56, 70)
    with torch.inference_mode():
        out = g3t_tiny(images)
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "local_pose_enc": (1, 3, 6), "global_pose_enc": (1, 3, 5), "depth": (1, 3, 56, 70, 1),
        "depth_conf": (1, 3, 56, 70), "world_points": (1, 3, 56, 70, 3), "world_points_conf": (1, 3, 56, 70)}
    assert bool((out["depth"] > 0).all()) and bool((out["depth_conf"] >= 1).all())
    assert bool((out["world_points_conf"] >= 1).all())
    poses = g3t_poses(out["local_pose_enc"][0].numpy(), out["global_pose_enc"][0].numpy())
    for T, R_gc in zip(poses.T_chunk_cam, poses.R_grav_cam):
        np.testing.assert_allclose(R_gc @ R_gc.T, np.eye(3), atol=1e-9)
        # R_g1_gi = R_g1_cam R_cam_gi: the rotation between gravity frames is about y only
        R_g1_gi = T[:3, :3] @ R_gc.T
        np.testing.assert_allclose(R_g1_gi[1], [0, 1, 0], atol=1e-9)
        np.testing.assert_allclose(R_g1_gi[:, 1], [0, 1, 0], atol=1e-9)
        assert abs(np.linalg.det(R_g1_gi) - 1) < 1e-9
    vggt = build_model("vggt", "tiny").eval()
    with torch.inference_mode():
        out = vggt(images)
    assert tuple(out["pose_enc"].shape) == (1, 3, 9) and bool((out["pose_enc"][..., 7:] >= 0).all())
    T = invert_rigid(vggt_T_cam_world(out["pose_enc"][0].numpy()))
    RtR = np.einsum("nji,njk->nik", T[:, :3, :3], T[:, :3, :3])
    np.testing.assert_allclose(RtR, np.repeat(np.eye(3)[None], 3, 0), atol=1e-9)


def test_camera_heads_activations_as_published():
    """With the last layer's weight at 0 and its bias b, a head's encoding is 4 b after its four
    refinement steps whatever the tokens: G3T's heads keep it as it is (negative fov
    included), VGGT's clamps its fov entries 7:9 at 0."""
    torch.manual_seed(3)
    images = torch.rand(1, 2, 3, 28, 42)
    biases = {}
    for kind, heads in (("g3t", ("local_camera_head", "global_camera_head")), ("vggt", ("camera_head",))):
        model = build_model(kind, "tiny").eval()
        for name in heads:
            fc2 = getattr(model, name).pose_branch.fc2
            with torch.no_grad():
                fc2.weight.zero_()
                fc2.bias.uniform_(-1, 1)
                fc2.bias[-2:] = torch.tensor([-0.3, 0.2])  # one negative fov (or t_z, q_w for the global head)
            biases[name] = fc2.bias.detach().clone()
        with torch.inference_mode():
            out = model(images)
        if kind == "g3t":
            torch.testing.assert_close(out["local_pose_enc"], (4 * biases["local_camera_head"]).expand(1, 2, 6))
            torch.testing.assert_close(out["global_pose_enc"], (4 * biases["global_camera_head"]).expand(1, 2, 5))
        else:
            expected = 4 * biases["camera_head"]
            expected[7:] = expected[7:].clamp(min=0)
            torch.testing.assert_close(out["pose_enc"], expected.expand(1, 2, 9))


def test_permuting_frames_2_to_n_permutes_outputs(g3t_tiny):
    torch.manual_seed(2)
    images = torch.rand(1, 4, 3, 42, 56)
    perm = [0, 2, 3, 1]
    with torch.inference_mode():
        base = g3t_tiny(images)
        permuted = g3t_tiny(images[:, perm])
        swapped = g3t_tiny(images[:, [1, 0, 2, 3]])
    for key in base:
        torch.testing.assert_close(permuted[key], base[key][:, perm], rtol=1e-4, atol=1e-5)
    # frame 1 is special: putting another image first changes the predictions beyond reordering
    for key in ("local_pose_enc", "global_pose_enc"):
        assert not torch.allclose(swapped[key], base[key][:, [1, 0, 2, 3]], rtol=1e-3, atol=1e-3)


# -- Procrustes-RANSAC --------------------------------------------------------------------------

def _corrupted_pointmaps(rng, R, s=2.3, n=4, h=60, w=80):
    P = rng.normal(size=(n, h, w, 3)) + np.array([0, 0, 3.0])       # camera frame C1
    Q = s * P @ R.T + rng.normal(scale=0.005, size=P.shape)          # gravity frame G1
    cq, cp = 1 + rng.exponential(3, size=(n, h, w)), 1 + rng.exponential(3, size=(n, h, w))
    garbage = rng.random((n, h, w)) < 0.3                            # low-confidence garbage
    Q[garbage] = rng.normal(scale=5, size=(garbage.sum(), 3))
    cq[garbage] = 1.0 + 0.01 * rng.random(garbage.sum())
    gross = rng.random((n, h, w)) < 0.03                             # confident outliers
    P[gross] = rng.normal(scale=2, size=(gross.sum(), 3))
    return Q, cq, P, cp


def test_procrustes_ransac_recovers_known_rotation():
    rng = np.random.default_rng(4)
    R = Rotation.from_euler("xz", [14, -9], degrees=True).as_matrix()
    Q, cq, P, cp = _corrupted_pointmaps(rng, R)
    result = gravity_ransac.camera_to_gravity_procrustes(Q, cq, P, cp, iterations=1000)
    assert rotation_error_deg(result.R_grav_cam, R) < 0.5
    assert result.points_used == Q[..., 0].size // 2
    assert 0.85 < result.inlier_fraction <= 1.0
    with pytest.raises(gravity_ransac.GravityProcrustesError):
        gravity_ransac.camera_to_gravity_procrustes(Q[:2], cq[:2], P, cp)


def test_gravity_procrustes_cli(tmp_path, capsys):
    rng = np.random.default_rng(5)
    R = Rotation.from_euler("xz", [-6, 11], degrees=True).as_matrix()
    Q, cq, P, cp = _corrupted_pointmaps(rng, R, n=2)
    np.savez(tmp_path / "g3t.npz", world_points=Q, world_points_conf=cq)  # as `g3t infer` names them
    np.savez(tmp_path / "vggt.npz", points=P, conf=cp)
    assert g3t_command(["gravity-procrustes", str(tmp_path / "g3t.npz"), str(tmp_path / "vggt.npz"), "--iterations",
                        "500", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert rotation_error_deg(np.array(out["R_grav_cam"]), R) < 0.5
    (tmp_path / "bad.npz").write_bytes(b"nope")
    np.savez(tmp_path / "other.npz", depth=cq)
    for bad in ("bad.npz", "other.npz"):
        capsys.readouterr()
        assert g3t_command(["gravity-procrustes", str(tmp_path / bad), str(tmp_path / "vggt.npz")]) == 2
        assert f"cannot read {tmp_path / bad}" in capsys.readouterr().err


# -- preprocessing ----------------------------------------------------------------------------

def test_crop_mode_sizes_and_intrinsics_round_trip():
    m = crop_resize_for(480, 640)
    assert m.net_hw == (392, 518) and m.crop_top == 0
    tall = crop_resize_for(640, 480)           # portrait: 518 x 686 (49 patches) -> centre crop to 518
    assert tall.net_hw == (518, 518) and tall.crop_top == (686 - 518) // 2 and tall.scale_y == 686 / 640
    K = np.array([[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1]])
    X = np.array([0.3, -0.2, 2.0])
    for mp in (m, tall):
        uv = (K @ X)[:2] / X[2]
        uv_net = (mp.K_to_network(K) @ X)[:2] / X[2]
        np.testing.assert_allclose(mp.pixels_to_network(uv), uv_net, atol=1e-9)
        np.testing.assert_allclose(mp.pixels_to_original(uv_net), uv, atol=1e-9)
        np.testing.assert_allclose(mp.K_to_original(mp.K_to_network(K)), K, atol=1e-9)


def test_preprocess_images_consistent_sizes_or_clear_error():
    rng = np.random.default_rng(6)
    a = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    pre = preprocess_images([a, b])            # same aspect: both become 518 x 392
    assert pre.images.shape == (2, 3, 392, 518) and pre.colors.shape == (2, 392, 518, 3)
    assert pre.images.dtype == np.float32 and 0 <= pre.images.min() and pre.images.max() <= 1
    np.testing.assert_allclose(pre.images[0].transpose(1, 2, 0) * 255, pre.colors[0], atol=1e-3)
    with pytest.raises(PreprocessError, match="different shapes"):
        preprocess_images([a, rng.integers(0, 256, (360, 640, 3), dtype=np.uint8)])
