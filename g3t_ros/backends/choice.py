"""Which backend a run uses and how it is configured, as users write it: the ``backend``,
``backend_params`` and ``camera`` parameters of the inference node, each built-in backend's
options (``rgbd.*``, ``g3t.*``, ``vggt.*``, declared in ``g3t_ros.backends.options``), and the
flags of ``g3t map`` / ``g3t replay`` (one declaration, ``g3t_ros.settings``).

What a backend is built with, later winning: its declared defaults, the camera preset's
``camera_params`` (``R_cam_imu``, ``rolling_shutter_s``), the options of its group set to other
values than their defaults, then ``backend_params`` (a JSON / YAML mapping checked against the
same declarations; the only way to configure a ``module:Class`` plug-in)."""
from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass

import yaml

from g3t_ros.backends import Backend, make_backend
from g3t_ros.backends.options import G3tOptions, RgbdOptions, VggtOptions, changed
from g3t_ros.backends.options import of as options_of
from g3t_ros.io.cameras import CAMERAS, CameraPreset, resolve_camera
from g3t_ros.settings import group, non_empty, setting, validate

BACKEND_OPTIONS = {"rgbd": RgbdOptions, "g3t": G3tOptions, "vggt": VggtOptions}  # the built-in backends'


def parse_backend_params(value: str) -> dict:
    """Backend keyword arguments from a JSON object, the path of a file holding a JSON or YAML
    mapping, or such YAML text itself (``g3t calibrate-imu``'s snippet ``R_cam_imu: [x, y, z, w]``,
    from its ``--out`` file or its standard output).  Raises ValueError when it is none of these."""
    try:
        text = pathlib.Path(value).read_text()
    except (OSError, ValueError):  # not a readable file (ValueError: a NUL in it): the value is the text
        text = value
    try:
        params = json.loads(text)
    except json.JSONDecodeError:
        try:  # YAML after JSON: PyYAML reads JSON's 1e-3 as a string
            params = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ValueError(f"backend params are neither JSON nor YAML: {err}") from None
    if not isinstance(params, dict):
        raise ValueError(f"backend params must be a JSON / YAML mapping, got {type(params).__name__}")
    return params


def _backend_params_problem(value: str) -> str | None:
    try:
        parse_backend_params(value)
    except ValueError as exc:
        return str(exc)
    return None


def backend_params_problems(values: dict) -> list[str]:
    """What is wrong with ``backend_params`` for a built-in ``backend`` (unknown keys, bad
    values), checked against its declared options; a plug-in's are checked when it is built."""
    options = BACKEND_OPTIONS.get(values.get("backend"))
    if options is None or _backend_params_problem(values.get("backend_params", "{}")):
        return []
    try:
        options_of(options, **parse_backend_params(values["backend_params"]))
    except ValueError as exc:
        return [f"backend_params: {exc}"]
    return []


def _camera_problem(value: str) -> str | None:
    try:
        resolve_camera(value) if value else None
    except ValueError as exc:
        return str(exc)
    return None


@dataclass(frozen=True)
class BackendChoice:
    backend: str = setting("rgbd", "Chunk backend: rgbd (depth + accelerometer + visual odometry), g3t or vggt "
                           "(network, needs backend_params.checkpoint), or module:Class of a "
                           "g3t_ros.backends.Backend subclass.", non_empty)
    backend_params: str = setting("{}", "Keyword arguments of the backend: a JSON object, e.g. {\"checkpoint\": "
                                  "\"/path/model\", \"device\": \"cuda\"}, or the path of a JSON / YAML file "
                                  "holding one (such as the output of g3t calibrate-imu).", _backend_params_problem)
    camera: str = setting("", f"Camera preset ({', '.join(CAMERAS)}) or the path of a camera.yaml: its "
                          "intrinsics, lens distortion, accelerometer mounting and rolling shutter for the backend "
                          "(unless backend_params sets them). Empty: from the source (camera_info, or a "
                          "camera.yaml / preset name beside a recorded sequence).", _camera_problem)
    rgbd: RgbdOptions = group(RgbdOptions)
    g3t: G3tOptions = group(G3tOptions)
    vggt: VggtOptions = group(VggtOptions)

    def __post_init__(self) -> None:
        validate(self)
        found = backend_params_problems({"backend": self.backend, "backend_params": self.backend_params})
        if found:
            raise ValueError(f"invalid BackendChoice: {found[0]}")

    def camera_preset(self) -> CameraPreset | None:
        return resolve_camera(self.camera) if self.camera else None

    def params(self) -> dict:
        """The chosen backend's keyword arguments: its group's options set to other values than
        their defaults, then ``backend_params``."""
        options = changed(getattr(self, self.backend)) if self.backend in BACKEND_OPTIONS else {}
        return {**options, **parse_backend_params(self.backend_params)}

    def make(self, camera: CameraPreset | None = None) -> Backend:
        """The backend, with ``camera`` (the caller's: this choice's ``camera_preset()``, else the
        source's) supplying the camera options left unset.  Raises ValueError (an unknown option,
        a bad value) or BackendError."""
        return make_backend(self.backend, camera=camera, **self.params())
