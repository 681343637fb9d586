"""Model sizes.  ``1b`` is VGGT-1B (every name and shape as in facebook/VGGT-1B's model.pt);
``tiny`` keeps the architecture but shrinks every width and depth (112k parameters), for tests
on a CPU and the known-answer fixture made with the published code."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModelConfig:
    """Architecture hyperparameters shared by VGGT and G3T.

    patch_size:       ViT patch side in pixels (input sides must be multiples of it).
    img_size:         image side the DINOv2 position embedding was trained for (a square grid of
                      img_size / patch_size patches, interpolated to the input size).
    embed_dim:        token width C of the DINOv2 encoder and of the alternating blocks.
    dino_depth, dino_heads, dino_registers: DINOv2 ViT depth, heads and register tokens.
    depth, heads:     number of frame/global block pairs and their heads.
    num_registers:    register tokens prepended per image after the camera token.
    head_layers:      aggregator layers the DPT heads read (the camera head reads the last).
    dpt_features, dpt_channels: DPT fusion width and per-layer projection widths.
    camera_depth, camera_heads, camera_iterations: camera-head trunk and refinement loop.
    """

    patch_size: int = 14
    img_size: int = 518
    embed_dim: int = 1024
    dino_depth: int = 24
    dino_heads: int = 16
    dino_registers: int = 4
    depth: int = 24
    heads: int = 16
    mlp_ratio: float = 4.0
    num_registers: int = 4
    rope_frequency: float = 100.0
    layerscale_init: float = 0.01
    head_layers: tuple[int, ...] = (4, 11, 17, 23)
    dpt_features: int = 256
    dpt_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    camera_depth: int = 4
    camera_heads: int = 16
    camera_iterations: int = 4

    @property
    def patch_start(self) -> int:
        """Index of the first patch token of an image (after 1 camera + registers)."""
        return 1 + self.num_registers

    @property
    def kept_layers(self) -> tuple[int, ...]:
        """Aggregator layers the heads read: the DPT layers plus the last one."""
        return tuple(sorted(set(self.head_layers) | {self.depth - 1}))


CONFIGS: dict[str, ModelConfig] = {
    "1b": ModelConfig(),
    "tiny": ModelConfig(
        img_size=70, embed_dim=16, dino_depth=2, dino_heads=2, depth=4, heads=2, head_layers=(0, 1, 2, 3),
        dpt_features=8, dpt_channels=(4, 8, 16, 16), camera_depth=1, camera_heads=2,
    ),
}

SIZES = tuple(CONFIGS)


def get_config(size: str) -> ModelConfig:
    """The configuration called ``size`` ("1b" or "tiny"); ValueError for any other name."""
    try:
        return CONFIGS[size]
    except KeyError:
        raise ValueError(f"unknown model size {size!r}; choose one of {', '.join(SIZES)}") from None
