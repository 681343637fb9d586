"""Network backends: ``g3t`` (G3T, gravity-frame chunks) and ``vggt`` (VGGT, camera-frame chunks,
or gravity-frame with ``gravity="imu"``).  Users bring the checkpoint; nothing is downloaded.

Outputs are at the network resolution (width 518, e.g. 518x392 for 640x480 input), with
intrinsics from the predicted field of view (clamped into [1, 179] degrees and counted in
``info["fov_clamped"]``), colours from the preprocessed images and ``metric=False`` (the scale is
the network's).
"""
from __future__ import annotations

import logging
import pathlib
import time
from typing import Sequence

import numpy as np

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.backends.options import G3tOptions, VggtOptions, backend_kwargs
from g3t_ros.backends.options import of as options_of
from g3t_ros.chunk import ChunkKind, ChunkPrediction
from g3t_ros.frame import Frame

MEMORY_HEADROOM = 0.9  # fraction of the free memory a chunk may plan to use

log = logging.getLogger(__name__)


class _NetworkBackend(Backend):
    """Shared loading, memory checks and inference; subclasses turn outputs into chunks.

    Options (declared in ``g3t_ros.backends.options``: ``G3tOptions`` / ``VggtOptions``):
    checkpoint (required), size, device, points_from, max_frames_in_memory (None: estimated from
    the device's free memory at each call), frames_per_slice (None: 4 on CUDA, 1 on the CPU).
    """

    model_kind = ""

    def __init__(self, **params):
        o = backend_kwargs(options_of(self.options, **params))
        self._init_network(**{k: o[k] for k in ("checkpoint", "size", "device", "points_from",
                                                 "max_frames_in_memory", "frames_per_slice")})
        self._init_head(o)

    def _init_head(self, options: dict) -> None:
        """The subclass's own options (from ``backend_kwargs``)."""

    def _init_network(self, checkpoint: str | None, size: str, device: str, points_from: str,
                      max_frames_in_memory: int | None, frames_per_slice: int | None) -> None:
        from g3t_ros.model.checkpoint import CheckpointError  # torch (heavy) only when a network backend is built
        from g3t_ros.model.config import get_config
        from g3t_ros.model.factory import resolve_device
        from g3t_ros.model.inference import load_for_inference

        if not checkpoint:
            raise BackendError(f"the {self.name} backend needs a checkpoint: pass checkpoint=PATH "
                               "(no weights are downloaded)")
        try:
            self.cfg = get_config(size)
            self.device = resolve_device(device)
        except ValueError as exc:
            raise BackendError(str(exc)) from exc
        self.checkpoint = str(pathlib.Path(checkpoint))
        self.points_from = points_from
        self.max_frames_in_memory = None if max_frames_in_memory is None else int(max_frames_in_memory)
        self.frames_per_slice = int(frames_per_slice or (4 if self.device.type == "cuda" else 1))
        try:
            self.model, self.load_report = load_for_inference(self.model_kind, size, self.checkpoint, self.device)
        except CheckpointError as exc:
            raise BackendError(str(exc)) from exc
        report = log.warning if self.load_report.converted else log.info
        report("%s backend: %s", self.name, self.load_report.summary())

    # -- memory -------------------------------------------------------------------------------
    def _check_fits(self, n: int, hw: tuple[int, int]) -> None:
        from g3t_ros.model.memory import available_bytes, estimate_inference_bytes, max_frames_that_fit

        h, w = hw
        if self.max_frames_in_memory is not None:
            if n > self.max_frames_in_memory:
                raise BackendError(f"chunk of {n} frames exceeds max_frames_in_memory={self.max_frames_in_memory}: "
                                   f"at most {self.max_frames_in_memory} frames fit; use smaller chunks")
            return
        budget = int(MEMORY_HEADROOM * available_bytes(self.device))
        need = estimate_inference_bytes(self.cfg, n, h, w, self.frames_per_slice)
        if need > budget:
            fit = max_frames_that_fit(self.cfg, h, w, budget, self.frames_per_slice)
            raise BackendError(f"chunk of {n} frames at {w}x{h} needs about {need / 2**30:.1f} GiB on "
                               f"{self.device}, {budget / 2**30:.1f} GiB are free: at most {fit} frames fit; "
                               "use smaller chunks")

    def _oom_error(self, n: int, hw: tuple[int, int], exc: Exception) -> BackendError:
        from g3t_ros.model.memory import available_bytes, max_frames_that_fit

        h, w = hw
        fit = max_frames_that_fit(self.cfg, h, w, int(MEMORY_HEADROOM * available_bytes(self.device)),
                                  self.frames_per_slice)
        return BackendError(f"out of memory on {self.device} for a chunk of {n} frames at {w}x{h}: "
                            f"about {fit} frames fit; use smaller chunks ({type(exc).__name__})")

    def pointmap_uv(self, uv: np.ndarray, image_hw: tuple[int, int], pointmap_hw: tuple[int, int]) -> np.ndarray:
        """Image pixels -> network pixels by the published preprocessing's map (resize, centre crop)."""
        from g3t_ros.model.preprocess import crop_resize_for

        return crop_resize_for(*image_hw).pixels_to_network(uv)

    # -- inference ----------------------------------------------------------------------------
    def _run(self, frames: Sequence[Frame]):
        """Preprocess and run the network: (outputs as numpy (S, ...) arrays, Preprocessed, info)."""
        from g3t_ros.model.inference import NetworkOutOfMemory, run_network
        from g3t_ros.model.preprocess import PreprocessError, crop_resize_for, preprocess_images

        if len(frames) == 0:
            raise BackendError("empty chunk")
        try:
            net_hw = crop_resize_for(*frames[0].size_hw).net_hw
        except PreprocessError as exc:
            raise BackendError(str(exc)) from exc
        self._check_fits(len(frames), net_hw)
        try:
            pre = preprocess_images([f.rgb for f in frames])
        except PreprocessError as exc:
            raise BackendError(str(exc)) from exc
        start = time.perf_counter()
        try:
            arrays = run_network(self.model, pre.images, self.device, self.frames_per_slice)
        except NetworkOutOfMemory as exc:
            raise self._oom_error(len(frames), net_hw, exc) from exc
        info = {"backend": self.name, "device": str(self.device), "network_s": time.perf_counter() - start,
                "points_from": self.points_from, "checkpoint": self.checkpoint,
                "ignored_tensors": len(self.load_report.ignored)}
        arrays["depth"] = arrays["depth"][..., 0]
        for k, v in arrays.items():
            if not np.all(np.isfinite(v)):
                raise BackendError(f"network output {k} holds NaN or inf (bad weights or input?)")
        return arrays, pre, info

    def _chunk(self, frames, chunk_id, kind, frame, out, pre, info, T_chunk_cam, R_grav_cam, K) -> ChunkPrediction:
        from g3t_ros.model.poses import unproject_depth

        if self.points_from == "depth":
            points, conf = unproject_depth(out["depth"], K, T_chunk_cam), out["depth_conf"]
        else:
            points, conf = out["world_points"], out["world_points_conf"]
        return ChunkPrediction(
            chunk_id=int(chunk_id), kind=kind, stamps=np.array([f.stamp_ns for f in frames], dtype=np.int64),
            frame=frame, points=np.ascontiguousarray(points, dtype=np.float32),
            conf=np.ascontiguousarray(conf, dtype=np.float32), colors=pre.colors, T_chunk_cam=T_chunk_cam,
            R_grav_cam=R_grav_cam, intrinsics=K, metric=False, depth=out["depth"].astype(np.float32),
            depth_conf=out["depth_conf"].astype(np.float32), info=info,
        ).validate()


class G3TBackend(_NetworkBackend):
    """G3T as published: pointmaps in the first frame's gravity frame; camera poses
    w2c = [R_cam_grav | 0] @ w2g from the local and global heads, the local rotation as predicted.

    project_roll_pitch: report each frame's camera-to-gravity rotation reduced to roll and pitch
                 (its gravity direction kept, its yaw about gravity dropped) instead of the local
                 head's rotation; camera poses and points are unchanged.  Either way
                 ``info["local_yaw_deg_max"]`` is the largest such yaw of the chunk (about 0 for
                 trained weights).
    """

    name = "g3t"
    model_kind = "g3t"
    options = G3tOptions

    def _init_head(self, options: dict) -> None:
        self.project_roll_pitch = options["project_roll_pitch"]

    def predict(self, frames: Sequence[Frame], chunk_id: int, kind: ChunkKind = "sequential") -> ChunkPrediction:
        from g3t_ros.model.poses import clamp_fov, g3t_poses, intrinsics_from_fov, roll_pitch_only

        out, pre, info = self._run(frames)
        h, w = pre.net_hw
        fov, clamped = clamp_fov(out["local_pose_enc"][:, 4:6])
        K = intrinsics_from_fov(fov, h, w)
        poses = g3t_poses(out["local_pose_enc"], out["global_pose_enc"])
        R_grav_cam_rp, yaw_deg = roll_pitch_only(poses.R_cam_grav)
        R_grav_cam = R_grav_cam_rp if self.project_roll_pitch else poses.R_grav_cam
        info.update(fov_clamped=clamped, local_yaw_deg_max=float(yaw_deg.max()),
                    project_roll_pitch=self.project_roll_pitch)
        return self._chunk(frames, chunk_id, kind, "gravity", out, pre, info, poses.T_chunk_cam, R_grav_cam, K)


class VGGTBackend(_NetworkBackend):
    """VGGT: camera-frame chunks (``frame="camera"``, the mapper aligns them in Sim(3)).

    gravity="imu": each chunk is rotated into its first frame's gravity frame with the
    camera-to-gravity rotation estimated from that frame's accelerometer (``Frame.accel``,
    mapped with ``accel_axes`` / ``R_cam_imu``; the paper's VGGT + GeoCalib composition with
    the accelerometer in GeoCalib's place) and marked ``frame="gravity"`` (Sim_y(3) mapping).
    Each frame's R_grav_cam then follows from its predicted pose.
    """

    name = "vggt"
    model_kind = "vggt"
    options = VggtOptions
    camera_params = ("R_cam_imu",)

    def _init_head(self, options: dict) -> None:
        self.gravity, self.accel_axes, self.R_cam_imu = options["gravity"], options["accel_axes"], options["R_cam_imu"]

    def _R_grav_cam1(self, frame: Frame) -> np.ndarray:
        from g3t_ros.geometry import GeometryError, R_grav_cam_from_up, up_from_accel

        accel = frame.accel if frame.accel is not None else frame.accel_samples
        if accel is None:
            raise BackendError("vggt with gravity='imu' needs the first frame's accelerometer reading "
                               f"(frame {frame.stamp_ns} has none)")
        try:
            return R_grav_cam_from_up(up_from_accel(accel, axes=self.accel_axes, R_cam_imu=self.R_cam_imu))
        except GeometryError as exc:
            raise BackendError(f"cannot estimate gravity from frame {frame.stamp_ns}: {exc}") from exc

    def predict(self, frames: Sequence[Frame], chunk_id: int, kind: ChunkKind = "sequential") -> ChunkPrediction:
        from g3t_ros.model.poses import clamp_fov, intrinsics_from_fov, invert_rigid, roll_pitch_only, vggt_T_cam_world

        R_g1_c1 = self._R_grav_cam1(frames[0]) if self.gravity == "imu" and len(frames) else None
        out, pre, info = self._run(frames)
        h, w = pre.net_hw
        n = len(frames)
        fov, clamped = clamp_fov(out["pose_enc"][:, 7:9])
        K = intrinsics_from_fov(fov, h, w)
        T_chunk_cam = invert_rigid(vggt_T_cam_world(out["pose_enc"]))
        info.update(fov_clamped=clamped, gravity=self.gravity)
        if R_g1_c1 is None:
            return self._chunk(frames, chunk_id, kind, "camera", out, pre, info, T_chunk_cam,
                               np.repeat(np.eye(3)[None], n, axis=0), K)
        T_g1_c1 = np.eye(4)
        T_g1_c1[:3, :3] = R_g1_c1
        T_chunk_cam = T_g1_c1 @ T_chunk_cam
        out["world_points"] = out["world_points"] @ R_g1_c1.T.astype(np.float32)
        R_grav_cam = roll_pitch_only(np.swapaxes(T_chunk_cam[:, :3, :3], 1, 2))[0]  # of R_cam_g1
        return self._chunk(frames, chunk_id, kind, "gravity", out, pre, info, T_chunk_cam, R_grav_cam, K)
