"""Camera presets: what is known of a camera beyond its images.

A ``CameraPreset`` holds the colour camera's pinhole intrinsics (at 640x480 for the Kinects), its
lens distortion (OpenCV plumb-bob k1, k2, p1, p2, k3; the Kinect's depth is registered to the
distorted colour image), the accelerometer's mounting ``R_cam_imu`` (xyzw, applied after the TUM
axis mapping; None = identity) and the colour readout time ``rolling_shutter_s`` (0 = global
shutter).  Sources pick theirs without a flag: a ``camera.yaml`` in the sequence folder (or beside
the bag) written by ``g3t synth`` or by hand, else the camera a name names (``freiburg1`` /
``fr1``, ..., ``g3t_synth``).

The Kinects (TUM RGB-D, Sturm et al. 2012): intrinsics and distortion as TUM publishes them for
the colour cameras (the official bags' camera_info holds the ROS default, f = 525, not these);
a Kinect v1 reads its colour rows over about 30 ms.  freiburg1's accelerometer mounting was
calibrated with ``g3t calibrate-imu`` on the first half of freiburg1_rpy (4.1 deg before, 1.7
after); freiburg2's and freiburg3's are not known here (identity).
"""
from __future__ import annotations

import logging
import pathlib
import re
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

CAMERA_FILE = "camera.yaml"


def pinhole_K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 pinhole matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")  # camera_info models OpenCV's coefficients follow


def opencv_distortion(coefficients, model: str = "plumb_bob") -> np.ndarray | None:
    """OpenCV distortion (5,) k1, k2, p1, p2, k3 or (8,) rational of a camera description or a
    camera_info's ``d`` and ``distortion_model``: 4 coefficients get k3 = 0; none or all zero
    give None.  ValueError for another model or count, or a non-finite coefficient."""
    d = np.asarray(coefficients, dtype=np.float64).ravel()
    if d.size == 0 or (np.all(np.isfinite(d)) and not np.any(d)):
        return None
    if model not in DISTORTION_MODELS or d.size not in (4, 5, 8) or not np.all(np.isfinite(d)):
        raise ValueError(f"distortion model {model!r} with {d.size} coefficients is not supported "
                         f"({' or '.join(DISTORTION_MODELS)}: 4, 5 or 8 finite coefficients)")
    return np.append(d, 0.0) if d.size == 4 else d


@dataclass(frozen=True)
class CameraPreset:
    name: str
    K: np.ndarray
    distortion: tuple[float, ...] | None = None
    R_cam_imu: tuple[float, float, float, float] | None = None
    rolling_shutter_s: float = 0.0

    def backend_params(self) -> dict:
        """The backend keyword arguments this camera implies (see ``Backend.camera_params``)."""
        return {"R_cam_imu": None if self.R_cam_imu is None else list(self.R_cam_imu),
                "rolling_shutter_s": self.rolling_shutter_s}

    @property
    def distortion_array(self) -> np.ndarray | None:
        return None if self.distortion is None else np.asarray(self.distortion, dtype=np.float64)

    def to_dict(self) -> dict:
        return {"name": self.name, "intrinsics": [float(self.K[0, 0]), float(self.K[1, 1]), float(self.K[0, 2]),
                                                  float(self.K[1, 2])],
                "distortion": None if self.distortion is None else [float(d) + 0.0 for d in self.distortion],
                "R_cam_imu": None if self.R_cam_imu is None else [float(q) + 0.0 for q in self.R_cam_imu],
                "rolling_shutter_s": float(self.rolling_shutter_s)}

    @classmethod
    def from_dict(cls, values: dict) -> "CameraPreset":
        """The inverse of ``to_dict``; ValueError naming what is wrong."""
        try:
            fx, fy, cx, cy = (float(v) for v in values["intrinsics"])
            distortion = values.get("distortion")
            R_cam_imu = values.get("R_cam_imu")
            distortion = None if distortion is None else opencv_distortion(distortion)
            preset = cls(str(values.get("name", "camera")), pinhole_K(fx, fy, cx, cy),
                         None if distortion is None else tuple(float(d) for d in distortion),
                         None if R_cam_imu is None else tuple(float(q) for q in R_cam_imu),
                         float(values.get("rolling_shutter_s", 0.0)))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"camera description needs intrinsics [fx, fy, cx, cy] and optional distortion, "
                             f"R_cam_imu [x, y, z, w], rolling_shutter_s: {err}") from None
        if preset.R_cam_imu is not None and len(preset.R_cam_imu) != 4:
            raise ValueError(f"R_cam_imu must be a quaternion [x, y, z, w], got {list(preset.R_cam_imu)}")
        if preset.rolling_shutter_s < 0 or fx <= 0 or fy <= 0:
            raise ValueError("rolling_shutter_s must be >= 0 and fx, fy > 0")
        return preset


KINECT_READOUT_S = 0.03
CAMERAS: dict[str, CameraPreset] = {
    "freiburg1": CameraPreset("freiburg1", pinhole_K(517.3, 516.5, 318.6, 255.3),
                              (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), (-0.0216, -0.0250, 0.0142, 0.9994),
                              KINECT_READOUT_S),
    "freiburg2": CameraPreset("freiburg2", pinhole_K(520.9, 521.0, 325.1, 249.7),
                              (0.2312, -0.7849, -0.0033, -0.0001, 0.9172), None, KINECT_READOUT_S),
    "freiburg3": CameraPreset("freiburg3", pinhole_K(535.4, 539.2, 320.1, 247.6), None, None, KINECT_READOUT_S),
    # g3t synth's renderer: freiburg1's pinhole intrinsics, no lens, an exact accelerometer, a global shutter
    "g3t_synth": CameraPreset("g3t_synth", pinhole_K(517.3, 516.5, 318.6, 255.3)),
}
TUM_INTRINSICS: dict[str, np.ndarray] = {name: CAMERAS[name].K for name in ("freiburg1", "freiburg2", "freiburg3")}
ROS_DEFAULT_K = pinhole_K(525.0, 525.0, 319.5, 239.5)  # what the official bags' camera_info holds
DEFAULT_CAMERA = "freiburg1"

_KINECT_RE = re.compile(r"(?:freiburg|fr)([123])(?![0-9])", re.IGNORECASE)


def camera_named(name_or_path: str | pathlib.Path) -> CameraPreset | None:
    """The preset a sequence name or path names ('g3t_synth' anywhere; else the last freiburg1/2/3
    or fr1/2/3), or None."""
    text = str(name_or_path)
    if "g3t_synth" in text:
        return CAMERAS["g3t_synth"]
    matches = _KINECT_RE.findall(text)
    return CAMERAS[f"freiburg{matches[-1]}"] if matches else None


def camera_file_for(source: str | pathlib.Path) -> pathlib.Path:
    """Where a source's ``camera.yaml`` lies: in the folder itself, or beside a bag file."""
    source = pathlib.Path(source)
    return (source if source.is_dir() else source.parent) / CAMERA_FILE


def load_camera_file(path: str | pathlib.Path) -> CameraPreset:
    """A ``camera.yaml``; ValueError when it is unreadable or incomplete."""
    import yaml

    try:
        values = yaml.safe_load(pathlib.Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f"{path}: cannot read the camera description ({err})") from None
    if not isinstance(values, dict):
        raise ValueError(f"{path}: a camera description must be a mapping")
    try:
        return CameraPreset.from_dict(values)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def write_camera_file(path: str | pathlib.Path, camera: CameraPreset) -> None:
    import yaml

    pathlib.Path(path).write_text("# camera of this sequence (g3t_ros.io.cameras)\n"
                                  + yaml.safe_dump(camera.to_dict(), sort_keys=False))


def camera_spec_of_source(source: str | pathlib.Path) -> str | None:
    """How to name a sequence's camera to ``resolve_camera``: its ``camera.yaml``'s path when there
    is one, else the preset its name names, else None."""
    path = camera_file_for(source)
    if path.is_file():
        return str(path)
    camera = camera_named(source)
    return None if camera is None else camera.name


def camera_of_source(source: str | pathlib.Path) -> CameraPreset | None:
    """The camera of a sequence: its ``camera.yaml`` when there is one, else the preset its name
    names, else None."""
    spec = camera_spec_of_source(source)
    return None if spec is None else resolve_camera(spec)


def camera_or_default(source: str | pathlib.Path) -> CameraPreset:
    """``camera_of_source``, falling back to freiburg1 with a warning (most TUM sequences and this
    project's test data are freiburg1)."""
    camera = camera_of_source(source)
    if camera is None:
        log.warning("no camera.yaml and no camera (freiburg1/2/3, fr1/2/3, g3t_synth) named in %r: using %s",
                    str(source), DEFAULT_CAMERA)
        camera = CAMERAS[DEFAULT_CAMERA]
    return camera


def resolve_camera(spec) -> CameraPreset:
    """A preset name or the path of a ``camera.yaml``; ValueError otherwise."""
    if isinstance(spec, str) and spec in CAMERAS:
        return CAMERAS[spec]
    if isinstance(spec, (str, pathlib.Path)) and pathlib.Path(spec).is_file():
        return load_camera_file(spec)
    raise ValueError(f"unknown camera {spec!r}: a preset ({', '.join(CAMERAS)}) or the path of a {CAMERA_FILE}")


def resolve_calibration(spec, source: str | pathlib.Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, distortion) from ``spec``: a (3, 3) array (no distortion), a preset name
    ('freiburg1'...) or camera.yaml path, or None (the source's camera)."""
    if spec is None or isinstance(spec, str):
        camera = camera_or_default(source) if spec is None else resolve_camera(spec)
        return camera.K.copy(), camera.distortion_array
    K = np.asarray(spec, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics must be a (3, 3) matrix, got shape {K.shape}")
    return K, None


def resolve_intrinsics(spec, source: str | pathlib.Path) -> np.ndarray:
    """K of ``resolve_calibration``."""
    return resolve_calibration(spec, source)[0]
