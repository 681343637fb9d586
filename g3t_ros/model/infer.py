"""``g3t infer CHECKPOINT IMAGES --out OUT.npz``: one feed-forward pass of G3T (or VGGT) over a
set of images, as the feed-forward mode of the published ``run_inference.py``, keeping the raw
outputs.

IMAGES: a folder of images (sorted by name, read and preprocessed as the published loader does:
Pillow, BICUBIC, crop mode at width 518), or a ``.npy`` array (S, 3, H, W) in [0, 1] with H and
W multiples of 14, used as it is (e.g. another preprocessing).

OUT.npz, S first and no batch axis:
- the raw outputs under the published names and shapes: ``local_pose_enc`` (S, 6) and
  ``global_pose_enc`` (S, 5) for g3t, ``pose_enc`` (S, 9) for vggt; ``depth`` (S, H, W, 1),
  ``depth_conf``, ``world_points`` (S, H, W, 3), ``world_points_conf`` (S, H, W);
- decoded as published: ``w2c`` (S, 4, 4) camera-from-world (world = the first image's gravity
  frame for g3t, its camera frame for vggt), ``intrinsics`` (S, 3, 3) at H x W (not clamped),
  and for g3t ``R_grav_cam`` (S, 3, 3), the transpose of the local rotation as predicted;
- ``image_names`` (S,).
``--ply`` also writes the world points whose confidence is at least 0.75 x the mean (the
published default), coloured by the input.  CPU runs fp32; CUDA as ``prepare_for_inference``.
"""
from __future__ import annotations

import pathlib

import numpy as np

PLY_CONF_FACTOR = 0.75


class InferInputError(ValueError):
    """IMAGES that cannot be fed to the network."""


def load_images(source: str | pathlib.Path) -> tuple[np.ndarray, list[str]]:
    """(images (S, 3, H, W) float32 in [0, 1], names) from a folder or a .npy (see the module
    docstring).  Raises InferInputError or an InputError of g3t_ros.io."""
    from g3t_ros.io.image_sources import image_files, read_rgb
    from g3t_ros.model.preprocess import PATCH, PreprocessError, preprocess_images

    path = pathlib.Path(source)
    if path.suffix == ".npy":
        try:
            images = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InferInputError(f"{path}: not a readable .npy array ({exc})") from exc
        if (images.ndim != 4 or images.shape[0] < 1 or images.shape[1] != 3 or images.shape[2] % PATCH
                or images.shape[3] % PATCH or not np.issubdtype(images.dtype, np.floating)):
            raise InferInputError(f"{path}: expected a float array (S, 3, H, W) with H and W multiples of {PATCH}, "
                                  f"got {images.dtype} {images.shape}")
        if not np.all(np.isfinite(images)) or images.min() < 0 or images.max() > 1:
            raise InferInputError(f"{path}: values must be finite and in [0, 1]")
        return np.ascontiguousarray(images, dtype=np.float32), [f"{path.name}[{i}]" for i in range(len(images))]
    files = image_files(path)
    try:
        pre = preprocess_images([read_rgb(f) for f in files])
    except PreprocessError as exc:
        raise InferInputError(f"{path}: {exc}") from exc
    return pre.images, [f.name for f in files]


def decode(kind: str, out: dict[str, np.ndarray], height: int, width: int) -> dict[str, np.ndarray]:
    """w2c, intrinsics (and R_grav_cam for g3t) from the raw outputs, as published."""
    from g3t_ros.model.poses import g3t_poses, intrinsics_from_fov, vggt_T_cam_world

    if kind == "vggt":
        return {"w2c": vggt_T_cam_world(out["pose_enc"]),
                "intrinsics": intrinsics_from_fov(out["pose_enc"][:, 7:9], height, width)}
    poses = g3t_poses(out["local_pose_enc"], out["global_pose_enc"])
    return {"w2c": poses.T_cam_chunk, "intrinsics": intrinsics_from_fov(out["local_pose_enc"][:, 4:6], height, width),
            "R_grav_cam": poses.R_grav_cam}


def write_confident_ply(path: str | pathlib.Path, images: np.ndarray, points: np.ndarray, conf: np.ndarray) -> int:
    """Points with conf >= 0.75 x mean(conf), coloured by the (S, 3, H, W) input; returns their count."""
    from g3t_ros.io.ply import write_ply

    keep = conf >= PLY_CONF_FACTOR * conf.mean()
    colors = np.round(images.transpose(0, 2, 3, 1) * 255).astype(np.uint8)
    write_ply(path, points[keep], colors[keep])
    return int(keep.sum())
