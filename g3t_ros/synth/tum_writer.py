"""Write a synthetic sequence as a TUM RGB-D folder.

Layout (as the TUM benchmark's downloads): rgb/<stamp>.png (8-bit colour), depth/<stamp>.png
(uint16, 5000 = 1 m, 0 = no reading), rgb.txt and depth.txt ('timestamp filename'),
accelerometer.txt ('timestamp ax ay az', m/s^2), groundtruth.txt ('timestamp tx ty tz qx qy
qz qw', the colour camera's optical centre in the z-up world, on the true clock), and
camera.yaml, the renderer's camera (``g3t_ros.io.cameras``: its intrinsics, no lens distortion,
the accelerometer's mounting as the sequence states it, the sensor's rolling shutter), which the
readers of the folder and of a bag beside it take.  Colour, depth and accelerometer stamps are
the sequence's written ones (offset from the true times by the sensor).  Stamps are written with
6 decimals, exact because synthetic stamps are whole microseconds.
"""
from __future__ import annotations

import dataclasses
import pathlib
from concurrent.futures import Future, ThreadPoolExecutor

import cv2
import numpy as np

from g3t_ros.geometry.rotations import quat_xyzw_from_R
from g3t_ros.io.cameras import CAMERA_FILE, CAMERAS, write_camera_file
from g3t_ros.io.trajectory import write_tum_trajectory

DEPTH_SCALE = 5000.0  # TUM depth PNG units per metre
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]
_MAX_PENDING = 8  # frames queued for the writer threads


def stamp_str(stamp_ns: int) -> str:
    """int nanoseconds -> 'seconds.micro' with 6 decimals (TUM style); stamps must be whole microseconds."""
    if stamp_ns % 1000:
        raise ValueError(f"stamp {stamp_ns} ns is not a whole microsecond")
    return f"{stamp_ns // 1_000_000_000}.{(stamp_ns % 1_000_000_000) // 1000:06d}"


def depth_to_png16(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float metres (NaN = none) -> uint16 TUM depth; readings outside 0..13.1 m become 0."""
    scaled = np.nan_to_num(np.asarray(depth_m, dtype=np.float64) * DEPTH_SCALE, nan=0.0)
    scaled = np.round(scaled)
    scaled[(scaled < 1) | (scaled > 65535)] = 0
    return scaled.astype(np.uint16)


def _write_frame(folder: pathlib.Path, names: tuple[str, str], rgb: np.ndarray, depth: np.ndarray) -> None:
    for path, image in ((folder / "rgb" / names[0], np.ascontiguousarray(rgb[..., ::-1])),
                        (folder / "depth" / names[1], depth_to_png16(depth))):
        if not cv2.imwrite(str(path), image, PNG_PARAMS):
            raise OSError(f"could not write {path}")


def _write_list(path: pathlib.Path, title: str, source: str, columns: str, rows: list[str]) -> None:
    header = [f"# {title}", f"# file: '{source}'", f"# {columns}"]
    path.write_text("\n".join(header + rows) + "\n")


def write_tum_folder(seq, out_dir: str | pathlib.Path, source: str | None = None) -> pathlib.Path:
    """Render every frame of ``seq`` (a SyntheticSequence) into a TUM folder at ``out_dir``.

    Images are encoded by two writer threads while the next frame renders.  Returns the folder.
    """
    folder = pathlib.Path(out_dir)
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    config = seq.config
    extras = [f"{name}={value}" for name, value in (("path_seed", config.path_seed), ("start", config.start))
              if value is not None]
    extras += [f"room={config.room}"] if config.room != "standard" else []
    extras += [] if config.sensor.is_exact else [f"sensor={config.sensor.name}"]
    source = source or " ".join([f"g3t synth seed={config.seed} frames={len(seq)} fps={config.fps:g}", *extras])
    names = {kind: [f"{stamp_str(int(s))}.png" for s in stamps]
             for kind, stamps in (("rgb", seq.stamps_ns), ("depth", seq.depth_stamps_ns))}
    pending: list[Future] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        for i, pair in enumerate(zip(names["rgb"], names["depth"])):
            rgb, depth = seq.render(i)
            pending.append(pool.submit(_write_frame, folder, pair, rgb, depth))
            if len(pending) >= _MAX_PENDING:
                pending.pop(0).result()
        for future in pending:
            future.result()
    for kind, title in (("rgb", "color images"), ("depth", "depth maps")):
        _write_list(folder / f"{kind}.txt", title, source, "timestamp filename",
                    [f"{name[:-4]} {kind}/{name}" for name in names[kind]])
    _write_list(folder / "accelerometer.txt", "accelerometer data", source, "timestamp ax ay az",
                [f"{stamp_str(int(s))} {a[0]:.6f} {a[1]:.6f} {a[2]:.6f}"
                 for s, a in zip(seq.accel_stamps_ns, seq.accel)])
    write_tum_trajectory(folder / "groundtruth.txt", seq.gt_stamps_ns, seq.gt_T_world_cam,
                         header=f"ground truth trajectory, file: '{source}'")
    sensor = config.sensor
    name = "g3t_synth" + ("" if sensor.is_exact else f"_{sensor.name}")
    camera = dataclasses.replace(CAMERAS["g3t_synth"], name=name, K=config.intrinsics,
                                 R_cam_imu=tuple(quat_xyzw_from_R(seq.R_cam_imu_stated).tolist()),
                                 rolling_shutter_s=sensor.rolling_shutter_s)
    write_camera_file(folder / CAMERA_FILE, camera)
    return folder
