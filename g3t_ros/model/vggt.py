"""The VGGT network (aggregator + camera, point and depth heads) and the inference plumbing
shared with G3T: the aggregator under bf16/fp16 autocast on GPUs, the heads in fp32, only the
aggregator layers the heads read kept in memory.

Outputs (``forward``), named and shaped as the published code's, for images (B, S, 3, H, W) in
[0, 1]: depth (B, S, H, W, 1) > 0, depth_conf (B, S, H, W) >= 1, world_points (B, S, H, W, 3)
in the first camera's frame (VGGT) or its gravity frame (G3T), world_points_conf (B, S, H, W)
>= 1, plus the camera encodings of the subclass.
"""
from __future__ import annotations

import contextlib

import torch
from torch import nn

from g3t_ros.model.aggregator import Aggregator
from g3t_ros.model.camera_head import CameraHead
from g3t_ros.model.config import ModelConfig
from g3t_ros.model.dpt import DPTHead


class GeometryNetwork(nn.Module):
    """Aggregator, the subclass's camera heads, point head, depth head (registered in this order,
    the published checkpoints' order).

    ``camera_heads``: {attribute: (output name, encoding width, first index the ReLU applies
    to, or None for no activation)}."""

    kind = ""
    camera_heads: dict[str, tuple[str, int, int | None]] = {}

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.aggregator = Aggregator(cfg)
        for name, (_, width, relu_from) in self.camera_heads.items():
            setattr(self, name, CameraHead(cfg, out_dim=width, relu_from=relu_from))
        self.point_head = DPTHead(cfg, out_channels=4, activation="inv_log")
        self.depth_head = DPTHead(cfg, out_channels=2, activation="exp")
        self.autocast_dtype: torch.dtype | None = None

    def forward(self, images: torch.Tensor, keep_all_layers: bool = False,
                frames_per_slice: int | None = None) -> dict[str, torch.Tensor]:
        """images (B, S, 3, H, W) or (S, 3, H, W) in [0, 1].  ``frames_per_slice``: frames per
        DPT-head pass (default 4 on CUDA, 1 on the CPU, where memory matters more)."""
        if frames_per_slice is None:
            frames_per_slice = 4 if images.is_cuda else 1
        if images.ndim == 4:
            images = images[None]
        h, w = images.shape[-2:]
        keep = range(self.cfg.depth) if keep_all_layers else None
        autocast = (torch.autocast(images.device.type, dtype=self.autocast_dtype)
                    if self.autocast_dtype is not None else contextlib.nullcontext())
        with autocast:
            layers = self.aggregator(images, keep=keep)
        last = layers[self.cfg.depth - 1]
        out = {output: getattr(self, name)(last)[-1] for name, (output, _, _) in self.camera_heads.items()}
        out["depth"], out["depth_conf"] = self.depth_head(layers, (h, w), frames_per_slice)
        out["world_points"], out["world_points_conf"] = self.point_head(layers, (h, w), frames_per_slice)
        return out


class VGGT(GeometryNetwork):
    """VGGT: ``pose_enc`` (B, S, 9) = translation (3), quaternion xyzw (4), fov_h, fov_w (rad)
    of the camera-from-world extrinsics, world = the first camera's frame; ReLU on the fov."""

    kind = "vggt"
    camera_heads = {"camera_head": ("pose_enc", 9, 7)}
