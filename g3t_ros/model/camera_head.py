"""VGGT's camera head with a parametrised output width.

It reads the camera token (index 0) of every image from the last aggregator layer, runs
``iterations`` refinement steps: the current encoding (a learned empty token at first) is
embedded and modulates the LayerNorm-ed tokens (adaptive LayerNorm: shift, scale, gate), a
trunk of transformer blocks attends across images, and an MLP predicts an update of the
encoding.  Output widths: 9 for VGGT (translation 3, quaternion xyzw 4, fov 2), 6 for G3T's
local head (quaternion 4, fov 2), 5 for G3T's global head (translation 3, q_y, q_w).
``relu_from``: ReLU on the encoding from this index on (VGGT: 7, its field of view); None for
no activation (both G3T heads, as published).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from g3t_ros.model.config import ModelConfig
from g3t_ros.model.layers import Block, Mlp


class CameraHead(nn.Module):
    def __init__(self, cfg: ModelConfig, out_dim: int, relu_from: int | None):
        super().__init__()
        dim = 2 * cfg.embed_dim
        self.iterations = cfg.camera_iterations
        self.relu_from = relu_from
        self.trunk = nn.Sequential(*(Block(dim, cfg.camera_heads, cfg.mlp_ratio, cfg.layerscale_init)
                                     for _ in range(cfg.camera_depth)))
        self.token_norm = nn.LayerNorm(dim)
        self.trunk_norm = nn.LayerNorm(dim)
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, out_dim))
        self.embed_pose = nn.Linear(out_dim, dim)
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * dim))
        self.adaln_norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.pose_branch = Mlp(dim, dim // 2, out_dim)

    def forward(self, last_layer: torch.Tensor) -> list[torch.Tensor]:
        """last_layer (B, S, P, 2C) -> one (B, S, out_dim) encoding per refinement iteration."""
        tokens = self.token_norm(last_layer[:, :, 0].float())
        b, s, _ = tokens.shape
        encoding = None
        outputs = []
        for _ in range(self.iterations):
            source = self.empty_pose_tokens.expand(b, s, -1) if encoding is None else encoding
            shift, scale, gate = self.poseLN_modulation(self.embed_pose(source)).chunk(3, dim=-1)
            x = tokens + gate * (self.adaln_norm(tokens) * (1 + scale) + shift)
            delta = self.pose_branch(self.trunk_norm(self.trunk(x)))
            encoding = delta if encoding is None else encoding + delta
            outputs.append(self._activate(encoding))
        return outputs

    def _activate(self, encoding: torch.Tensor) -> torch.Tensor:
        if self.relu_from is None:
            return encoding
        return torch.cat((encoding[..., :self.relu_from], F.relu(encoding[..., self.relu_from:])), dim=-1)
