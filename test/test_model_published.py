"""Known answer from the published G3T code: this project's network and decoding reproduce it.

The fixture (``test/data/g3t_tiny_published*``) was made by the published code
(github.com/g3t-paper/g3t at commit 193ce19: ``vggt/models/g3t.py``'s G3T with its Aggregator,
DinoVisionTransformer, CameraHead and DPTHead at this project's ``tiny`` widths and depths) in
fp32 on the CPU: random weights (LayerNorm affines, LayerScale gammas and the learned tokens
drawn away from their initial values), saved with ``safetensors.torch.save_file``; the input is
three TUM freiburg1_rpy frames through the published ``load_and_preprocess_images``,
area-averaged to 42x28; the outputs are its ``forward``'s, and w2c, intrinsics and c2g
(``R_grav_cam``) its ``pose_encoding_to_extri_intri`` decoding as ``run_inference.py`` composes
it.  The generating script is not part of this repository.
"""
from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch

from g3t_ros.model.infer import decode
from g3t_ros.model.inference import load_for_inference, run_network

DATA = pathlib.Path(__file__).parent / "data"
TOLERANCE = 1e-4  # max |ours - published| / max |published|, per output


@pytest.fixture(scope="module")
def published():
    return dict(np.load(DATA / "g3t_tiny_published_io.npz"))


def test_tiny_g3t_reproduces_the_published_outputs(published):
    model, report = load_for_inference("g3t", "tiny", DATA / "g3t_tiny_published.safetensors", "cpu")
    assert report.loaded == 360
    images = published.pop("images")
    out = run_network(model, images, torch.device("cpu"))
    out.update(decode("g3t", out, *images.shape[2:]))
    assert set(published) == {"local_pose_enc", "global_pose_enc", "depth", "depth_conf", "world_points",
                              "world_points_conf", "w2c", "intrinsics", "R_grav_cam"}
    for name, expected in published.items():
        assert out[name].shape == expected.shape, name
        scale = np.abs(expected).max()
        assert np.abs(out[name] - expected).max() <= TOLERANCE * scale, name
