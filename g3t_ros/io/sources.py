"""One entry point for every recorded sequence: a TUM folder, a ROS 1 / ROS 2 bag, an image
folder or a video."""
from __future__ import annotations

import pathlib
from collections.abc import Iterator

from g3t_ros.frame import Frame
from g3t_ros.io.errors import SourceNotFoundError
from g3t_ros.io.image_sources import IMAGE_SUFFIXES, VIDEO_SUFFIXES

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def source_kind(path: str | pathlib.Path) -> str:
    """'tum' (folder with rgb.txt), 'bag' (.bag / .mcap / .db3 file or a folder with
    metadata.yaml), 'images' (another folder holding image files), 'video' (a file with a video
    suffix); raises SourceNotFoundError for anything else."""
    path = pathlib.Path(path)
    if not path.exists():
        raise SourceNotFoundError(f"sequence not found: {path}")
    if path.is_dir() and (path / "rgb.txt").is_file():
        return "tum"
    if (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix in BAG_SUFFIXES):
        return "bag"
    if path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        return "images"
    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        return "video"
    raise SourceNotFoundError(
        f"{path}: neither a TUM folder (rgb.txt), a bag (.bag, .mcap, .db3, or a folder with metadata.yaml), "
        f"a folder of images ({', '.join(IMAGE_SUFFIXES)}) nor a video ({', '.join(VIDEO_SUFFIXES)})"
    )


def open_sequence(path: str | pathlib.Path, **options) -> Iterator[Frame]:
    """Time-ordered frames of a TUM folder, a bag, an image folder or a video.

    ``options`` go to ``read_tum_folder`` (assoc_tol_s, accel_window_s, intrinsics,
    gt_max_gap_s), ``read_bag`` (the same plus topics, horizon_s) or, for image folders and
    videos, ``read_image_folder`` / ``read_video`` (every).  intrinsics None or 'auto' is each
    reader's default: the preset named by a folder's name; a bag's camera_info (the ROS default
    K of the official bags replaced by the named preset).  Opening errors
    (g3t_ros.io.errors.InputError subclasses) are raised at once.
    """
    kind = source_kind(path)
    if kind == "tum":
        from g3t_ros.io.tum_folder import read_tum_folder

        if options.get("intrinsics") == "auto":
            options["intrinsics"] = None
        return read_tum_folder(path, **options)
    if kind in ("images", "video"):
        from g3t_ros.io.image_sources import read_image_folder, read_video

        return (read_image_folder if kind == "images" else read_video)(path, **options)
    from g3t_ros.io.bags import read_bag

    return read_bag(path, **options)
