"""``g3t convert-vggt model.pt OUT``: a G3T initialisation from VGGT weights, as the paper does,
in the published G3T layout (names and order of its ``save_pretrained``: aggregator,
local_camera_head, global_camera_head, point_head, depth_head).

Aggregator, point head and depth head are copied unchanged.  Both G3T camera heads start from
VGGT's camera head; the layers whose width is the encoding size (``empty_pose_tokens``, the
pose-embedding input ``embed_pose`` and the last linear layer ``pose_branch.fc2``) keep the
slices of VGGT's 9-D encoding (t 0:3, q_xyzw 3:7, fov 7:9) that match the head's outputs:
local head (q_x, q_y, q_z, q_w, fov_h, fov_w) = 3:9; global head (t, q_y, q_w) = (0, 1, 2, 4, 6).
The track head is dropped.  The global head gets its own copy of the shared weights.

Also here: ``upgrade_relative_head``, which turns this project's earlier G3T layout
(``relative_camera_head``, encoding (q_y, q_w, t)) into the published one.
"""
from __future__ import annotations

# Camera-head tensors whose size is the encoding width, and the axis that holds it.
_ENCODING_AXIS = {"empty_pose_tokens": -1, "embed_pose.weight": 1, "pose_branch.fc2.weight": 0,
                  "pose_branch.fc2.bias": 0}
LEGACY_HEAD = "relative_camera_head."
# The earlier relative encoding (q_y, q_w, t_x, t_y, t_z) -> the published (t_x, t_y, t_z, q_y, q_w).
GLOBAL_FROM_RELATIVE = (2, 3, 4, 0, 1)


def _head_tensors(camera: dict, prefix: str, index: tuple[int, ...], copy: bool) -> dict:
    """A camera head's tensors under ``prefix`` with the encoding-width axes reduced to ``index``."""
    import torch

    out = {}
    for name, tensor in camera.items():
        if name in _ENCODING_AXIS:
            idx = torch.tensor(index, device=tensor.device)
            out[prefix + name] = tensor.index_select(_ENCODING_AXIS[name] % tensor.ndim, idx)
        else:
            out[prefix + name] = tensor.clone() if copy else tensor
    return out


def convert_vggt_state_dict(vggt_state: dict) -> dict:
    """VGGT state dict (track head optional) -> G3T state dict in the published order (works on
    meta tensors too)."""
    from g3t_ros.model.g3t import GLOBAL_FROM_VGGT, LOCAL_FROM_VGGT

    camera = {k[len("camera_head."):]: v for k, v in vggt_state.items() if k.startswith("camera_head.")}
    if not camera:
        raise ValueError("no camera_head.* tensors: not a VGGT state dict")
    out = {k: v for k, v in vggt_state.items() if k.startswith("aggregator.")}
    out.update(_head_tensors(camera, "local_camera_head.", LOCAL_FROM_VGGT, copy=False))
    out.update(_head_tensors(camera, "global_camera_head.", GLOBAL_FROM_VGGT, copy=True))
    for head in ("point_head.", "depth_head."):
        out.update({k: v for k, v in vggt_state.items() if k.startswith(head)})
    return out


def upgrade_relative_head(state: dict) -> tuple[dict, int]:
    """(state with ``relative_camera_head.*`` renamed to ``global_camera_head.*`` and its encoding
    axes reordered to (t, q_y, q_w), number of tensors converted); ``state`` itself, 0 when it
    holds no such tensor."""
    legacy = {k[len(LEGACY_HEAD):]: v for k, v in state.items() if k.startswith(LEGACY_HEAD)}
    if not legacy:
        return state, 0
    out = {k: v for k, v in state.items() if not k.startswith(LEGACY_HEAD)}
    out.update(_head_tensors(legacy, "global_camera_head.", GLOBAL_FROM_RELATIVE, copy=False))
    return out, len(legacy)


def save_state_dict(state: dict, path: str) -> None:
    """``.safetensors`` (as ``save_pretrained`` writes it) by the suffix, otherwise torch.save."""
    if str(path).endswith(".safetensors"):
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in state.items()}, path, metadata={"format": "pt"})
    else:
        import torch

        torch.save(state, path)
