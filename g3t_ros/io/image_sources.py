"""Image folders and videos as frame sources (colour only: no depth, no IMU, no intrinsics),
as the published G3T-Long takes them.

- ``read_rgb(path)``: one image file as the published loader reads it (Pillow; RGBA composited
  over white, then converted to RGB): (H, W, 3) uint8.
- ``image_files(folder)``: a folder's image files (by suffix), sorted by name.
- ``read_image_folder(folder, every=1)``: the frames of every ``every``-th image.  Stamps are
  the file names when every name is a time in seconds increasing with the name (TUM's
  ``rgb/``: ``1305031229.528748.png``), otherwise the position in the sorted list, in seconds.
- ``read_video(path, every)``: every ``every``-th frame of a video (OpenCV), stamped with its
  frame index / the video's frame rate (the index in seconds when the rate is unknown).

Opening errors (no such path, no image in the folder, a video OpenCV cannot open or decode)
are raised at once as ``SourceNotFoundError`` / ``MediaError``; an image of a folder that cannot
be read is skipped with a warning, as the TUM reader does.
"""
from __future__ import annotations

import logging
import pathlib
from collections.abc import Iterator

import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.io.errors import MediaError, SourceNotFoundError
from g3t_ros.io.trajectory import seconds_to_ns

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
NS = 1_000_000_000


def read_rgb(path: str | pathlib.Path) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB, as the published ``load_and_preprocess_images``
    reads it.  Raises MediaError when Pillow cannot read it."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.mode == "RGBA":
                img = Image.alpha_composite(Image.new("RGBA", img.size, (255, 255, 255, 255)), img)
            return np.asarray(img.convert("RGB"))
    except (OSError, ValueError) as exc:  # PIL.UnidentifiedImageError is an OSError
        raise MediaError(f"{path}: unreadable image ({exc})") from exc


def image_files(folder: str | pathlib.Path) -> list[pathlib.Path]:
    """The image files of ``folder`` sorted by name; raises SourceNotFoundError / MediaError when
    it is not a folder or holds none."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise SourceNotFoundError(f"image folder not found: {folder}")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise MediaError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _stamps_ns(files: list[pathlib.Path]) -> np.ndarray:
    try:
        stamps = np.array([seconds_to_ns(p.stem) for p in files], dtype=np.int64)
    except ValueError:
        stamps = None
    if stamps is None or np.any(np.diff(stamps) <= 0):
        stamps = np.arange(len(files), dtype=np.int64) * NS
    return stamps


def read_image_folder(folder: str | pathlib.Path, every: int = 1) -> Iterator[Frame]:
    """Frames of every ``every``-th image of a folder in name order (stamps: see the module
    docstring)."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    files = image_files(folder)
    return _folder_frames(files[::every], _stamps_ns(files)[::every])


def _folder_frames(files: list[pathlib.Path], stamps: np.ndarray) -> Iterator[Frame]:
    for path, stamp in zip(files, stamps):
        try:
            rgb = read_rgb(path)
        except MediaError as err:
            log.warning("skipped image (%s)", err)
            continue
        yield Frame(stamp_ns=int(stamp), rgb=rgb)


def read_video(path: str | pathlib.Path, every: int = 5) -> Iterator[Frame]:
    """Every ``every``-th frame of a video, from its first (G3T-Long's ``--nth_frame``)."""
    import cv2

    path = pathlib.Path(path)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if not path.is_file():
        raise SourceNotFoundError(f"video not found: {path}")
    capture = cv2.VideoCapture(str(path))
    ok, first = capture.read() if capture.isOpened() else (False, None)
    if not ok:
        capture.release()
        raise MediaError(f"{path}: OpenCV cannot open or decode this video")
    fps = capture.get(cv2.CAP_PROP_FPS)
    return _video_frames(capture, first, fps if np.isfinite(fps) and fps > 0 else 1.0, every)


def _video_frames(capture, first: np.ndarray, fps: float, every: int) -> Iterator[Frame]:
    import cv2

    index, bgr = 0, first
    try:
        while bgr is not None:
            if index % every == 0:
                yield Frame(stamp_ns=int(round(index / fps * NS)), rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            ok, bgr = capture.read()
            bgr = bgr if ok else None
            index += 1
    finally:
        capture.release()
