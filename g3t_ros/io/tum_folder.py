"""TUM RGB-D folders: ``rgb.txt``, ``depth.txt``, ``accelerometer.txt``, ``groundtruth.txt``
plus the PNGs they list.

Only ``rgb.txt`` is required.  Colour PNGs are 8-bit (read as RGB); depth PNGs are 16-bit
with ``DEPTH_SCALE`` = 5000 units per metre, 0 = no reading (-> NaN).  Each colour image is
paired with the nearest depth image within ``assoc_tol_s``; its accelerometer reading is the
mean of the samples within +-``accel_window_s`` (accelerometer axes, m/s^2); its
ground-truth pose is groundtruth.txt interpolated at the colour stamp.  Malformed text lines
are skipped, counted in ``TumFolder.skipped_lines`` and logged.
"""
from __future__ import annotations

import logging
import pathlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.io.association import accel_window, nearest_within, poses_at
from g3t_ros.io.cameras import resolve_calibration
from g3t_ros.io.errors import SourceNotFoundError, TumFormatError
from g3t_ros.io.trajectory import Trajectory, read_tum_trajectory, seconds_to_ns

log = logging.getLogger(__name__)

DEPTH_SCALE = 5000.0  # PNG units per metre
_WARN_LINES = 5  # malformed lines reported one by one per file; the rest only counted


def _read_table(path: pathlib.Path, n_values: int, parse) -> tuple[list[int], list, int]:
    """(stamps_ns, parsed rows, skipped) of a '#'-commented text table 'stamp v1 .. vn'."""
    stamps, rows, skipped = [], [], 0
    for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        try:
            if len(fields) != n_values + 1:
                raise ValueError(f"expected {n_values + 1} fields, got {len(fields)}")
            stamp, row = seconds_to_ns(fields[0]), parse(fields[1:])
        except ValueError as err:
            skipped += 1
            if skipped <= _WARN_LINES:
                log.warning("%s:%d: skipped malformed line (%s)", path, lineno, err)
            continue
        stamps.append(stamp)
        rows.append(row)
    if skipped:
        log.warning("%s: skipped %d malformed line(s)", path, skipped)
    return stamps, rows, skipped


def _finite_floats(fields: list[str]) -> tuple[float, ...]:
    values = tuple(float(f) for f in fields)
    if not all(np.isfinite(values)):
        raise ValueError("non-finite value")
    return values


def _sorted(stamps: list[int], rows: list) -> tuple[np.ndarray, list]:
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    return np.asarray(stamps, dtype=np.int64)[order], [rows[i] for i in order]


def read_depth_png(path: pathlib.Path, scale: float = DEPTH_SCALE) -> np.ndarray:
    """16-bit TUM depth PNG -> (H, W) float32 metres, NaN where 0."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise TumFormatError(f"{path}: not a single-channel 16-bit depth PNG")
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[raw == 0] = np.nan
    return depth


def read_rgb_png(path: pathlib.Path) -> np.ndarray:
    """8-bit colour (or grey) image -> (H, W, 3) uint8 RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise TumFormatError(f"{path}: missing or unreadable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass
class TumFolder:
    """The parsed text files of one TUM folder (images are loaded lazily by ``frames``).

    skipped_lines: malformed lines per text file; skipped_frames: listed colour images that
    could not be read (counted while iterating ``frames``).
    """

    path: pathlib.Path
    rgb_stamps_ns: np.ndarray
    rgb_files: list[str]
    depth_stamps_ns: np.ndarray
    depth_files: list[str]
    accel_stamps_ns: np.ndarray
    accel: np.ndarray  # (M, 3) m/s^2, accelerometer axes
    groundtruth: Trajectory | None
    K: np.ndarray
    distortion: np.ndarray | None  # (5,) of the colour images, None for pinhole images
    skipped_lines: dict[str, int] = field(default_factory=dict)
    skipped_frames: int = 0

    def __len__(self) -> int:
        return int(self.rgb_stamps_ns.size)

    @classmethod
    def open(cls, path: str | pathlib.Path, *, intrinsics=None) -> TumFolder:
        """Parse the text files.  ``intrinsics``: a (3, 3) pinhole K, a camera preset name, or None
        (the folder's camera: its camera.yaml, or the camera its name names)."""
        path = pathlib.Path(path)
        if not path.is_dir():
            raise SourceNotFoundError(f"TUM folder not found: {path}")
        if not (path / "rgb.txt").is_file():
            raise SourceNotFoundError(f"{path}: not a TUM folder (no rgb.txt)")
        skipped: dict[str, int] = {}

        def table(name: str, n_values: int, parse):
            if not (path / name).is_file():
                return [], []
            stamps, rows, skipped[name] = _read_table(path / name, n_values, parse)
            return _sorted(stamps, rows)

        rgb_stamps, rgb_files = table("rgb.txt", 1, lambda f: f[0])
        if len(rgb_files) == 0:
            raise TumFormatError(f"{path / 'rgb.txt'}: no valid 'timestamp filename' line")
        depth_stamps, depth_files = table("depth.txt", 1, lambda f: f[0])
        accel_stamps, accel_rows = table("accelerometer.txt", 3, _finite_floats)
        groundtruth = None
        if (path / "groundtruth.txt").is_file():
            groundtruth = read_tum_trajectory(path / "groundtruth.txt")
            skipped["groundtruth.txt"] = groundtruth.skipped_lines
        return cls(
            path=path,
            rgb_stamps_ns=np.asarray(rgb_stamps, dtype=np.int64),
            rgb_files=list(rgb_files),
            depth_stamps_ns=np.asarray(depth_stamps, dtype=np.int64),
            depth_files=list(depth_files),
            accel_stamps_ns=np.asarray(accel_stamps, dtype=np.int64),
            accel=np.asarray(accel_rows, dtype=np.float64).reshape(-1, 3),
            groundtruth=groundtruth,
            **_camera_fields(intrinsics, path),
            skipped_lines=skipped,
        )

    def frames(self, *, assoc_tol_s: float = 0.02, accel_window_s: float = 0.05,
               gt_max_gap_s: float = 0.05) -> Iterator[Frame]:
        """Frames in stamp order, one per readable colour image."""
        depth_idx = nearest_within(self.rgb_stamps_ns, self.depth_stamps_ns, int(round(assoc_tol_s * 1e9)))
        if self.depth_files and (depth_idx < 0).any():
            log.warning("%s: %d colour image(s) without depth within %.3f s", self.path, int((depth_idx < 0).sum()),
                        assoc_tol_s)
        poses = poses_at(self.groundtruth, self.rgb_stamps_ns, int(round(gt_max_gap_s * 1e9)))
        half_window_ns = int(round(accel_window_s * 1e9))
        for i, stamp in enumerate(self.rgb_stamps_ns):
            try:
                rgb = read_rgb_png(self.path / self.rgb_files[i])
                depth = read_depth_png(self.path / self.depth_files[depth_idx[i]]) if depth_idx[i] >= 0 else None
                if depth is not None and depth.shape != rgb.shape[:2]:
                    raise TumFormatError(f"depth {depth.shape} and colour {rgb.shape[:2]} sizes differ at {stamp} ns")
            except TumFormatError as err:
                self.skipped_frames += 1
                log.warning("%s: skipped frame (%s)", self.path, err)
                continue
            mean, samples = accel_window(self.accel_stamps_ns, self.accel, int(stamp), half_window_ns)
            yield Frame(
                stamp_ns=int(stamp), rgb=rgb, depth=depth, accel=mean, accel_samples=samples,
                K=self.K.copy(), distortion=None if self.distortion is None else self.distortion.copy(),
                T_world_cam_gt=poses[i],
            )


def _camera_fields(intrinsics, path: pathlib.Path) -> dict:
    """K and distortion of a folder's frames from the ``intrinsics`` argument (see ``open``)."""
    K, distortion = resolve_calibration(intrinsics, path)
    return {"K": K, "distortion": distortion}


def read_tum_folder(path: str | pathlib.Path, *, assoc_tol_s: float = 0.02, accel_window_s: float = 0.05,
                    intrinsics=None, gt_max_gap_s: float = 0.05) -> Iterator[Frame]:
    """Frames of a TUM RGB-D folder in stamp order (see the module docstring for conventions).

    intrinsics: a (3, 3) pinhole K, a camera preset name ('freiburg1', ...), or None = the
    folder's camera (``g3t_ros.io.cameras.camera_of_source``; freiburg1 with a warning when
    nothing names one), whose lens distortion the frames carry.  Raises
    SourceNotFoundError / TumFormatError at once (not at the first ``next``).
    """
    folder = TumFolder.open(path, intrinsics=intrinsics)
    return folder.frames(assoc_tol_s=assoc_tol_s, accel_window_s=accel_window_s, gt_max_gap_s=gt_max_gap_s)
