"""``g3t convert-tum``: write a TUM RGB-D folder as a bag in the official TUM layout.

Every colour and depth image at its own stamp (rgb8 and 32FC1 metres, depth 0 -> NaN), a
camera_info with the calibrated intrinsics and lens distortion beside each, every accelerometer
sample on /imu,
every ground-truth pose on /tf (/world -> /kinect).  Messages are written in stamp order.
"""
from __future__ import annotations

import heapq
import logging
import pathlib

from g3t_ros.io.bag_layout import ROS1
from g3t_ros.io.errors import TumFormatError

log = logging.getLogger(__name__)


def convert_tum_folder(folder: str | pathlib.Path, out: str | pathlib.Path, fmt: str = ROS1, compress: bool = False,
                       storage: str = "sqlite3", *, intrinsics=None, max_frames: int | None = None) -> pathlib.Path:
    """Write ``folder`` as a bag at ``out`` and return ``out``.

    fmt 'ros1' (``out`` ends in .bag; ``compress`` = bz2 chunks like the official bags) or
    'ros2' (``out`` is a folder; ``storage`` sqlite3 or mcap; ``compress`` = zstd messages).
    intrinsics: (3, 3) K or a preset name for camera_info; None = the calibrated preset of the
    Kinect named in the folder name.  max_frames: only the first N colour images, and the
    other streams up to (excluding) the stamp of colour image N+1.  Unreadable images are skipped with a warning.
    """
    from g3t_ros.io.bag_writer import TumBagWriter
    from g3t_ros.io.tum_folder import TumFolder, read_depth_png, read_rgb_png

    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    tum = TumFolder.open(folder, intrinsics=intrinsics)
    rgb = list(zip(tum.rgb_stamps_ns.tolist(), tum.rgb_files))
    end_ns = rgb[max_frames][0] if max_frames is not None and max_frames < len(rgb) else None
    rgb = rgb[:max_frames]

    def until_end(items):
        return [item for item in items if end_ns is None or item[0] < end_ns]

    depth = until_end(zip(tum.depth_stamps_ns.tolist(), tum.depth_files))
    accel = until_end(zip(tum.accel_stamps_ns.tolist(), tum.accel))
    poses = until_end(zip(tum.groundtruth.stamps_ns.tolist(), tum.groundtruth.T_world_cam)) if tum.groundtruth else []
    streams = [[(s, "rgb", v) for s, v in rgb], [(s, "depth", v) for s, v in depth],
               [(s, "imu", v) for s, v in accel], [(s, "gt", v) for s, v in poses]]
    skipped = 0
    out = pathlib.Path(out)
    with TumBagWriter(out, fmt, compress=compress, storage=storage) as writer:
        for stamp, kind, value in heapq.merge(*streams, key=lambda item: item[0]):
            if kind in ("rgb", "depth"):
                try:
                    image = read_rgb_png(tum.path / value) if kind == "rgb" else read_depth_png(tum.path / value)
                except TumFormatError as err:
                    skipped += 1
                    log.warning("skipped %s image (%s)", kind, err)
                    continue
                (writer.write_rgb if kind == "rgb" else writer.write_depth)(stamp, image)
                writer.write_camera_info(stamp, tum.K, image.shape[1], image.shape[0], depth=kind == "depth",
                                         distortion=tum.distortion)
            elif kind == "imu":
                writer.write_imu(stamp, value)
            else:
                writer.write_groundtruth(stamp, value)
    if skipped:
        log.warning("%s: %d unreadable image(s) not written", tum.path, skipped)
    log.info("wrote %s: %s", out, writer.counts)
    return out
