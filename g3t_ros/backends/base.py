"""The backend interface: turn the frames of one chunk into a ChunkPrediction."""
from __future__ import annotations

import abc
from typing import Sequence

import numpy as np

from g3t_ros.chunk import ChunkKind, ChunkPrediction
from g3t_ros.frame import Frame


class BackendError(RuntimeError):
    """A backend cannot produce a trustworthy prediction for these frames (tracking lost,
    loop-chunk halves that do not overlap, missing required input).  Callers skip the chunk
    and count it; they never get a wrong answer instead."""


class Backend(abc.ABC):
    """One way of predicting a chunk.  Subclasses set ``name`` and implement ``predict``."""

    name: str = ""
    # the declared options (a ``g3t_ros.settings`` dataclass, see ``g3t_ros.backends.options``):
    # the ROS parameters ``<name>.*``, the flags and the check of ``backend_params``; None for a
    # plug-in that declares none (its keyword arguments are then passed as they are)
    options: type | None = None
    # keyword parameters a camera preset supplies (``make_backend(..., camera=)``) unless given
    camera_params: tuple[str, ...] = ()

    @abc.abstractmethod
    def predict(self, frames: Sequence[Frame], chunk_id: int,
                kind: ChunkKind = "sequential") -> ChunkPrediction:
        """Predict pointmaps and poses of ``frames`` in the first frame's gravity frame (or its
        camera frame, marked ``frame="camera"``, when gravity is unknown).  Raises BackendError."""

    def missing_input(self, frame: Frame) -> str | None:
        """The input this backend needs that ``frame`` lacks ("depth", "intrinsics", "imu"), or
        None when the frame is usable.  The pipeline leaves such a keyframe out of its chunk (and
        counts it), so that one frame's missing input never costs the whole chunk."""
        return None

    def pointmap_uv(self, uv: np.ndarray, image_hw: tuple[int, int], pointmap_hw: tuple[int, int]) -> np.ndarray:
        """(M, 2) pixels (x, y) of a keyframe's image (``image_hw``: the image its ORB features are of)
        -> the same points on its pointmap grid (``pointmap_hw``), for sampling the pointmap at
        keypoints (places).  Default: each axis scaled (pixel centres kept), the identity when the
        sizes agree (the rgbd backend's pointmaps are its undistorted images)."""
        uv = np.asarray(uv, dtype=np.float64)
        scale = np.array([pointmap_hw[1] / image_hw[1], pointmap_hw[0] / image_hw[0]])
        return (uv + 0.5) * scale - 0.5

    def prepare(self, frame: Frame) -> None:  # noqa: B027 (an optional hook: doing nothing is the default)
        """Optional: do per-frame work for a keyframe that a later ``predict`` will hold (called
        once per keyframe as it arrives, on the thread that calls ``predict``), so that less is
        left when its chunk completes.  Never raises: a bad frame is ``predict``'s to report."""
