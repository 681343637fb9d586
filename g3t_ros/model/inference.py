"""Loading a network for inference and running it on numpy images, shared by the network
backends and ``g3t infer``."""
from __future__ import annotations

import os

import numpy as np
import torch

from g3t_ros.model.checkpoint import LoadReport, load_checkpoint
from g3t_ros.model.factory import build_model, prepare_for_inference
from g3t_ros.model.vggt import GeometryNetwork


def load_for_inference(kind: str, size: str, checkpoint: str | os.PathLike,
                       device: str | torch.device) -> tuple[GeometryNetwork, LoadReport]:
    """A ``kind`` ("g3t" | "vggt") network of ``size`` holding the weights of ``checkpoint`` (any
    form ``g3t_ros.model.checkpoint`` reads), prepared for ``device`` (``prepare_for_inference``:
    fp32 on the CPU, bf16/fp16 aggregator on CUDA).  Raises CheckpointError."""
    model = build_model(kind, size, init="empty")
    report = load_checkpoint(model, checkpoint)
    return prepare_for_inference(model, device), report


class NetworkOutOfMemory(RuntimeError):
    """The device ran out of memory during a forward pass (CUDA's OutOfMemoryError, or the CPU
    allocator's "can't allocate memory")."""


def _is_out_of_memory(exc: RuntimeError) -> bool:
    return isinstance(exc, torch.OutOfMemoryError) or "can't allocate memory" in str(exc) or "out of memory" in str(exc)


def run_network(model: GeometryNetwork, images: np.ndarray, device: torch.device,
                frames_per_slice: int | None = None) -> dict[str, np.ndarray]:
    """images (S, 3, H, W) float32 in [0, 1] -> the raw outputs as float32 numpy arrays without
    the batch axis (names and shapes as published, e.g. depth (S, H, W, 1)).  Confidences
    (1 + exp(c)) that overflow float32 are clamped to its largest value.  Raises
    NetworkOutOfMemory."""
    try:
        with torch.inference_mode():
            out = model(torch.from_numpy(images).to(device)[None], frames_per_slice=frames_per_slice)
            arrays = {k: v[0].float().cpu().numpy() for k, v in out.items()}
    except RuntimeError as exc:
        if _is_out_of_memory(exc):
            raise NetworkOutOfMemory(f"{type(exc).__name__}: {exc}") from exc
        raise
    for name, values in arrays.items():
        if name.endswith("_conf"):
            np.nan_to_num(values, copy=False, posinf=np.finfo(np.float32).max)
    return arrays
