"""Every backend's options, declared once (``g3t_ros.settings``): default, description, check.

The same declarations serve the Python constructors (``RgbdBackend(ransac_iters=200)``), the
inference node's ROS parameters (``rgbd.ransac_iters``, ``g3t.checkpoint``, ``vggt.gravity``:
nested under ``BackendChoice``), ``config/g3t.yaml``, the flags of ``g3t map`` / ``g3t replay``
(``--rgbd.ransac-iters``) and the keys of ``backend_params``: a misspelt key or a bad value is
named at start, all of them at once.

Values ROS parameters can carry stand for the Python ones:

* "from the camera preset, else none": ``R_cam_imu`` [0, 0, 0, 0] (no quaternion is all zeros),
  ``rolling_shutter_s`` -1;
* none: ``intrinsics`` [0, 0, 0, 0], ``distortion`` all zeros, ``checkpoint`` "",
  ``max_frames_in_memory`` / ``frames_per_slice`` 0 (estimated / the device's default);
* a mode or a boolean: "auto", "true" or "false" (``dense``, ``bundle_adjust``);
* pairs and per-level values: lists (``dense_widths`` [160, 320]).

``of(cls, **kwargs)`` also takes what Python callers hand over: None for those, a (3, 3) matrix for
``R_cam_imu`` or ``intrinsics``, a preset name for ``intrinsics``, booleans for the modes, tuples.
``backend_kwargs`` gives the constructor what it works with (None, quaternions, tuples).
"""
from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import Any

import numpy as np

from g3t_ros.features import ORB_FEATURES
from g3t_ros.geometry.gravity import AXES
from g3t_ros.settings import at_least, in_range, non_negative, one_of, positive, setting, settings_of, validate

MODES = ("auto", "true", "false")
FROM_PRESET_QUATERNION = [0.0, 0.0, 0.0, 0.0]
FROM_PRESET_SECONDS = -1.0
NO_INTRINSICS = [0.0, 0.0, 0.0, 0.0]


def _quaternion(v: list) -> str | None:
    if len(v) != 4:
        return "must hold 4 numbers [x, y, z, w] (all zeros: from the camera preset)"
    return None if v == FROM_PRESET_QUATERNION or np.linalg.norm(v) > 1e-6 else "must not be near zero"


def _intrinsics(v: list) -> str | None:
    if len(v) != 4:
        return "must hold 4 numbers [fx, fy, cx, cy]"
    return None if v == NO_INTRINSICS or (v[0] > 0 and v[1] > 0) else "needs fx, fy > 0 (all zeros: none)"


def _distortion(v: list) -> str | None:
    return None if len(v) in (4, 5, 8) else "must hold 4, 5 or 8 OpenCV coefficients (all zeros: none)"


def _seconds_or_preset(v: float) -> str | None:
    return None if v >= 0 or v == FROM_PRESET_SECONDS else "must be >= 0 (or -1: from the camera preset)"


def _pair(v: list) -> str | None:
    return None if len(v) == 2 and min(v) > 0 else "must hold 2 numbers > 0 [metres, degrees]"


def _levels(v: list) -> str | None:
    if not v or any(int(w) != w for w in v) or sorted(v) != list(v) or min(v) < 16:
        return "must list growing whole image widths, coarsest first, each >= 16 px"
    return None


def _counts(v: list) -> str | None:
    return None if v and all(int(i) == i and i >= 1 for i in v) else "must list whole numbers >= 1"


@dataclass(frozen=True)
class RgbdOptions:
    """Options of the ``rgbd`` backend (``g3t_ros.backends.rgbd``, whose docstring explains the
    method).  Units: metres, seconds, pixels, degrees as named."""

    intrinsics: list = setting(NO_INTRINSICS, "[fx, fy, cx, cy] (pixels, at the colour size) for frames "
                               "that carry no K; all zeros: frames must carry K (camera_info, camera).",
                               _intrinsics)
    imu_axes: str = setting("tum", "Accelerometer axes -> camera axes before R_cam_imu (tum: the Kinect's, up "
                            "= (-ax, -ay, az)).", one_of(*AXES))
    R_cam_imu: list = setting(FROM_PRESET_QUATERNION, "Accelerometer-to-camera rotation after the axis map, "
                              "quaternion [x, y, z, w] (g3t calibrate-imu estimates it); all zeros: from the "
                              "camera preset, identity without one.", _quaternion)
    gravity_window_s: float = setting(2.0, "Sigma (s) of the Gaussian window of the gravity fusion.", positive)
    accel_window_s: float = setting(0.3, "Sigma (s) of the fit of the camera's own acceleration, which the "
                                    "gravity fusion subtracts from the accelerometer.", positive)
    accel_norm_sigma: float = setting(0.5, "m/s^2: accelerometer samples are weighted by their distance from "
                                      "1 g.", positive)
    min_depth: float = setting(0.3, "Depth readings below this (m) are invalid.", non_negative)
    max_depth: float = setting(5.0, "Depth readings above this (m) are invalid.", positive)
    n_features: int = setting(ORB_FEATURES, "ORB features per frame.", at_least(10))
    ransac_px: float = setting(3.0, "PnP-RANSAC inlier threshold (pixels).", positive)
    ransac_iters: int = setting(100, "Most PnP-RANSAC iterations of a registration (OpenCV stops at 99.9 % "
                                "confidence: a well-matched pair takes a few dozen).", at_least(1))
    ransac_retry_iters: int = setting(1000, "A registration keeping fewer than keyframe_inliers inliers, but at "
                                      "least min_inliers / 3, is solved again with up to this many PnP-RANSAC "
                                      "iterations (a low inlier ratio, which ransac_iters cuts short); 0: never.",
                                      non_negative)
    loop_ransac_iters: int = setting(1000, "Most PnP-RANSAC iterations of the bridge between a loop chunk's "
                                     "halves (30 % inliers or fewer: about 850 draws for 99.9 %).", at_least(1))
    min_inliers: int = setting(30, "Fewest PnP inliers for a frame to count as tracked.", at_least(4))
    keyframe_inliers: int = setting(100, "A tracked frame with fewer inliers than this becomes the tracking "
                                    "keyframe.", at_least(4))
    loop_min_inliers: int = setting(60, "Fewest inliers of the bridge between a loop chunk's halves (at least "
                                    "min_inliers).", at_least(4))
    max_speed_m_s: float = setting(1.0, "A registration implying faster motion (m/s) from the last tracked frame "
                                   "is refused (a wrong one with many inliers, e.g. onto a repeated texture, jumps); "
                                   "the frame then tries its other parents.", positive)
    max_rate_deg_s: float = setting(400.0, "... or turning faster than this (deg/s).", positive)
    max_skipped_frames: int = setting(2, "Untrackable frames in a row left out of a chunk before it is cut.",
                                      non_negative)
    distortion: list = setting([0.0] * 5, "OpenCV lens distortion [k1, k2, p1, p2, k3] (4, 5 or 8 numbers) of "
                               "frames that carry none; all zeros: none.", _distortion)
    dense: str = setting("auto", "Refine registrations by dense RGB-D alignment: true, false, or auto (for "
                         "global-shutter cameras, rolling_shutter_s 0).", one_of(*MODES))
    dense_widths: list = setting([160, 320], "Image widths (pixels) of the dense alignment's pyramid levels, "
                                 "coarsest first.", _levels)
    dense_iterations: list = setting([3, 2], "Levenberg-Marquardt systems of the dense alignment per level.",
                                     _counts)
    dense_points: int = setting(3000, "Source pixels of the dense alignment per level.", at_least(10))
    dense_sigma_intensity: float = setting(0.2, "Photometric noise scale of the dense alignment.", positive)
    dense_max_correction: list = setting([0.15, 8.0], "[metres, degrees] the dense alignment may move a PnP "
                                         "pose at most.", _pair)
    dense_min_overlap: float = setting(0.3, "Fewest source pixels in the overlap (fraction) for a dense result "
                                       "to be kept.", in_range(0.0, 1.0))
    rolling_shutter_s: float = setting(FROM_PRESET_SECONDS, "Colour readout time, top to bottom row (s; 0: "
                                       "global shutter); -1: from the camera preset, 0 without one.",
                                       _seconds_or_preset)
    bundle_adjust: str = setting("auto", "Bundle-adjust each chunk over its ORB landmarks with depth: true, "
                                 "false, or auto (where dense alignment is off).", one_of(*MODES))
    bundle_window_s: float = setting(1.25, "Seconds before each frame within which the frames' keypoints are matched "
                                     "to its own for the bundle adjustment (guided by the tracked poses); 0: its "
                                     "tracking parent's only.", non_negative)
    bundle_min_views: int = setting(3, "Fewest frames seeing a landmark for it to be adjusted.", at_least(2))
    bundle_iterations: int = setting(2, "Levenberg-Marquardt iterations of the bundle adjustment.", at_least(1))
    bundle_pixel_sigma: float = setting(1.0, "Pixel noise (pixels) of the bundle adjustment's observations.",
                                        positive)
    bundle_depth_noise_per_m: float = setting(0.06, "Depth noise of the observations: sigma_z = this x z^2 "
                                              "(1/m).", positive)
    bundle_max_correction: list = setting([0.15, 8.0], "[metres, degrees] the bundle adjustment may move a "
                                          "tracked pose at most.", _pair)
    workers: int = setting(2, "Threads for the per-frame work (depth, ORB, pointmaps) beside the tracking "
                           "thread.", at_least(1))
    feature_cache: int = setting(32, "Frames whose tracking data are kept for later chunks (0: none).",
                                 non_negative)

    def __post_init__(self) -> None:
        validate(self)
        if self.min_depth >= self.max_depth:
            raise ValueError(f"invalid RgbdOptions: min_depth={self.min_depth} must be < max_depth={self.max_depth}")
        if len(self.dense_iterations) != len(self.dense_widths):
            raise ValueError("invalid RgbdOptions: dense_iterations needs one entry per dense_widths level")


@dataclass(frozen=True)
class NetworkOptions:
    """Options of both network backends (``g3t_ros.backends.network``)."""

    checkpoint: str = setting("", "The weights: a model folder (config.json + model.safetensors or "
                              "pytorch_model.bin, or VGGT-1B's model.pt), a .safetensors file or a .pt/.pth/.bin "
                              "state dict (nothing is downloaded); required.")
    size: str = setting("1b", "Model size: 1b (the published layout) or tiny (tests).", one_of("1b", "tiny"))
    device: str = setting("auto", "auto (CUDA when available), cpu, cuda, cuda:1, ...")
    points_from: str = setting("point_head", "Pointmaps from the point head, or depth (unprojected with the "
                               "composed poses, the paper's _D variants).", one_of("point_head", "depth"))
    max_frames_in_memory: int = setting(0, "Most frames per chunk (0: estimated from the device's free memory "
                                        "at each chunk).", non_negative)
    frames_per_slice: int = setting(0, "Frames per DPT-head pass (0: 4 on CUDA, 1 on the CPU).", non_negative)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class G3tOptions(NetworkOptions):
    """Options of the ``g3t`` backend."""

    project_roll_pitch: bool = setting(False, "Report each frame's camera-to-gravity rotation reduced to roll "
                                       "and pitch (poses unchanged).")


@dataclass(frozen=True)
class VggtOptions(NetworkOptions):
    """Options of the ``vggt`` backend."""

    gravity: str = setting("none", "none: camera-frame chunks (Sim(3) mapping); imu: each chunk rotated into "
                           "its first frame's gravity frame by the accelerometer (Sim_y(3)).", one_of("none", "imu"))
    accel_axes: str = setting("tum", "With gravity imu: accelerometer axes -> camera axes.", one_of(*AXES))
    R_cam_imu: list = setting(FROM_PRESET_QUATERNION, "With gravity imu: accelerometer-to-camera rotation "
                              "[x, y, z, w]; all zeros: from the camera preset, identity without one.", _quaternion)


# -- Python values <-> declared values --------------------------------------------------------------
def _declared(name: str, value: Any) -> Any:
    """A Python caller's value of option ``name`` as declared (see the module docstring)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    if value is None:
        return {"R_cam_imu": FROM_PRESET_QUATERNION, "rolling_shutter_s": FROM_PRESET_SECONDS,
                "intrinsics": NO_INTRINSICS, "distortion": [0.0] * 5, "checkpoint": "",
                "max_frames_in_memory": 0, "frames_per_slice": 0}.get(name, value)
    if name in ("dense", "bundle_adjust") and isinstance(value, bool):
        return "true" if value else "false"
    if name == "R_cam_imu" and np.shape(value) == (3, 3):
        from g3t_ros.geometry.rotations import quat_xyzw_from_R

        R = np.asarray(value, dtype=np.float64)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"R_cam_imu must be a rotation matrix or an xyzw quaternion, got {R.tolist()}")
        return [float(q) for q in quat_xyzw_from_R(R)]
    if name == "intrinsics" and isinstance(value, str):
        from g3t_ros.io.cameras import resolve_camera

        value = resolve_camera(value).K.tolist()
    if name == "intrinsics" and np.shape(value) == (3, 3):
        return [float(value[0][0]), float(value[1][1]), float(value[0][2]), float(value[1][2])]
    if name == "checkpoint" and not isinstance(value, str):
        return str(value)
    if isinstance(value, list):
        return [float(v) if isinstance(v, np.floating) else int(v) if isinstance(v, np.integer) else v
                for v in value]
    return value


def of(cls: type, **kwargs) -> Any:
    """``cls`` (an options dataclass) from keyword arguments in Python's or the declared form;
    ValueError naming every unknown key (with the nearest known one) and every bad value."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in kwargs if k not in names]
    if unknown:
        hints = [f"{k} (did you mean {close[0]}?)" if (close := difflib.get_close_matches(k, names, 1)) else k
                 for k in unknown]
        raise ValueError(f"unknown {cls.__name__.removesuffix('Options').lower()} option(s): {', '.join(hints)}")
    return cls(**{k: _declared(k, v) for k, v in kwargs.items()})


def backend_kwargs(options: Any) -> dict[str, Any]:
    """The options as the constructor works with them: sentinels as None, ``R_cam_imu`` as a
    (3, 3) rotation, modes as booleans or "auto", lists as tuples."""
    from g3t_ros.geometry.rotations import R_from_quat_xyzw

    out = {}
    for name, value in dataclasses.asdict(options).items():
        if name == "R_cam_imu" and value == FROM_PRESET_QUATERNION or name == "intrinsics" and value == NO_INTRINSICS \
                or name == "rolling_shutter_s" and value == FROM_PRESET_SECONDS \
                or name == "distortion" and not any(value) \
                or name in ("checkpoint", "max_frames_in_memory", "frames_per_slice") and not value:
            value = None
        elif name == "R_cam_imu":
            value = R_from_quat_xyzw(np.asarray(value, dtype=np.float64) / np.linalg.norm(value))
        elif name in ("dense", "bundle_adjust"):
            value = {"auto": "auto", "true": True, "false": False}[value]
        elif isinstance(value, list):
            value = tuple(value)
        out[name] = value
    return out


def changed(options: Any) -> dict[str, Any]:
    """The declared values of ``options`` that differ from their defaults (what a user set)."""
    return {s.name: getattr(options, s.name) for s in settings_of(type(options))
            if getattr(options, s.name) != s.default}
