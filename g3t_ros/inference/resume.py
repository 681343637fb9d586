"""The inference pipeline's resume point on disk: the next chunk id and the keyframes the next
chunk starts with (``InferencePipeline.resume_point``), one ``.npz`` written atomically."""
from __future__ import annotations

import pathlib
import zipfile

import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.io.atomic import write_atomic

_FRAME_FIELDS = ("rgb", "depth", "accel", "accel_samples", "K", "distortion", "T_world_cam_gt")


class ResumePointError(ValueError):
    """A file that does not hold a readable resume point."""


def save_resume_point(path: str | pathlib.Path, next_chunk_id: int, keyframes: list[Frame]) -> None:
    """``InferencePipeline.resume_point()`` as one ``.npz``, written atomically."""
    arrays = {"next_chunk_id": np.array(int(next_chunk_id)),
              "stamps": np.array([f.stamp_ns for f in keyframes], np.int64)}
    for i, frame in enumerate(keyframes):
        arrays.update({f"{i}_{name}": getattr(frame, name) for name in _FRAME_FIELDS
                       if getattr(frame, name) is not None})
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda f: np.savez(f, **arrays))


def load_resume_point(path: str | pathlib.Path) -> tuple[int, list[Frame]]:
    """Inverse of ``save_resume_point``: (next chunk id, keyframes); ResumePointError when unreadable."""
    try:
        with np.load(path) as npz:
            frames = [Frame(stamp_ns=int(stamp), **{name: npz[f"{i}_{name}"] for name in _FRAME_FIELDS
                                                   if f"{i}_{name}" in npz.files})
                      for i, stamp in enumerate(npz["stamps"])]
            return int(npz["next_chunk_id"]), frames
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile) as err:
        raise ResumePointError(f"{path}: not a readable resume point ({type(err).__name__}: {err})") from err
