"""Parameters of a synthetic sequence (scene, camera path, sensors), all in SI units."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.io.cameras import TUM_INTRINSICS
from g3t_ros.synth.scene import ROOMS
from g3t_ros.synth.sensor import EXACT, SENSORS, SensorModel

FR1_SIZE = (640, 480)  # width, height of the TUM freiburg1 calibration
MAX_BOXES = 40  # 6 room faces + 6 per box must fit the renderer's uint8 face ids


@dataclass(frozen=True)
class SynthConfig:
    """What to render.  The same config (seed included) always gives the same sequence.

    frames, fps:        number of colour/depth frames and their rate (TUM: 30 Hz).
    seed:               the scene's (room, furniture, textures) and, unless path_seed is given,
                        the camera path's; the sensors' noise streams are drawn from it too.
    path_seed:          seed of the camera path alone (None: ``seed``), so that two robots walk
                        different paths through the same room.
    start:              None, or (x, y) metres or (x, y, yaw_deg): the path moved rigidly (turned
                        about world z, shifted) so that it starts with its camera centre at x, y
                        and, when given, its optical axis at azimuth yaw_deg (degrees from world
                        +x towards +y); it must then keep within the room's free area (a ValueError
                        says how far it leaves it).
    room:               a room size of ``scene.ROOMS``: "standard"; "large" leaves space for paths
                        started 1 m and more apart; "small" has surfaces at freiburg1_rpy's depths for
                        a path that keeps near the centre (FAST_PATH).  Outside the standard room the
                        path must keep within the free area.
    width, height:      image size; K is the TUM freiburg1 calibration scaled to it unless ``K`` is given.
    loop_seconds:       period of the camera path: at t = loop_seconds the camera is back at its
                        start pose (the revisit for loop closure); longer sequences loop again.
    max_speed:          m/s and max_angular_rate_deg deg/s: the path is scaled down to stay below.
    boxes:              number of furniture pieces (0 = empty room).
    texels_per_m:       texture resolution on the surfaces.
    accel_rate_hz, gt_rate_hz: rates of the accelerometer and ground-truth streams.
    accel_noise:        white noise std per accelerometer sample, m/s^2 (per axis).
    accel_bias:         constant bias (3,) added in the sensor axes, m/s^2.
    accel_quantum:      readings are multiples of this, m/s^2 (the Kinect's: g / 819; 0 = none).
    imu_misalignment_deg: rotation of the accelerometer against the camera (about a seed-chosen axis).
    imu_calibration_error_deg: the mounting written into camera.yaml is off the true one by this
                        rotation (about another seed-chosen axis): what a calibration leaves.
    accel_half_window_s: Frame.accel is the mean of the samples within +- this of the image stamp.
    image_noise:        std of the additive colour noise, 8-bit levels (0 = none).
    sensor:             the camera's effects (``sensor.SensorModel``; EXACT: none).
    start_stamp_ns:     true time of the first frame (its stamp, unless the sensor offsets it).
    """

    frames: int = 300
    seed: int = 0
    path_seed: int | None = None
    start: tuple | None = None
    room: str = "standard"
    fps: float = 30.0
    width: int = FR1_SIZE[0]
    height: int = FR1_SIZE[1]
    K: tuple | None = None
    loop_seconds: float = 10.0
    max_speed: float = 0.45
    max_angular_rate_deg: float = 35.0
    boxes: int = 12
    texels_per_m: float = 200.0
    accel_rate_hz: float = 100.0
    gt_rate_hz: float = 100.0
    accel_noise: float = 0.03
    accel_bias: tuple = (0.0, 0.0, 0.0)
    accel_quantum: float = 0.0
    imu_misalignment_deg: float = 0.0
    imu_calibration_error_deg: float = 0.0
    accel_half_window_s: float = 0.05
    image_noise: float = 2.0
    sensor: SensorModel = EXACT
    start_stamp_ns: int = 1_600_000_000_000_000_000
    gravity: float = 9.81

    def __post_init__(self) -> None:
        positive = {"frames": self.frames, "fps": self.fps, "width": self.width, "height": self.height,
                    "loop_seconds": self.loop_seconds, "max_speed": self.max_speed,
                    "max_angular_rate_deg": self.max_angular_rate_deg, "texels_per_m": self.texels_per_m,
                    "accel_rate_hz": self.accel_rate_hz, "gt_rate_hz": self.gt_rate_hz}
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"SynthConfig.{name} must be > 0, got {value!r}")
        for name in ("accel_noise", "accel_quantum", "image_noise", "imu_misalignment_deg",
                     "imu_calibration_error_deg", "accel_half_window_s", "boxes"):
            if getattr(self, name) < 0:
                raise ValueError(f"SynthConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.boxes > MAX_BOXES:
            raise ValueError(f"SynthConfig.boxes must be <= {MAX_BOXES}, got {self.boxes}")
        if len(self.accel_bias) != 3:
            raise ValueError(f"SynthConfig.accel_bias must have 3 values, got {self.accel_bias!r}")
        if self.K is not None and np.asarray(self.K).shape != (3, 3):
            raise ValueError("SynthConfig.K must be a 3x3 matrix")
        for name in ("seed", "path_seed"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, np.integer)) and value >= 0):
                raise ValueError(f"SynthConfig.{name} must be a whole number >= 0, got {value!r}")
        if self.start is not None and (len(self.start) not in (2, 3) or not np.all(np.isfinite(self.start))):
            raise ValueError(f"SynthConfig.start must be (x, y) or (x, y, yaw_deg), finite, got {self.start!r}")
        if self.room not in ROOMS:
            raise ValueError(f"SynthConfig.room must be one of {', '.join(ROOMS)}, got {self.room!r}")
        if not isinstance(self.sensor, SensorModel):
            raise ValueError(f"SynthConfig.sensor must be a SensorModel, got {type(self.sensor).__name__}")

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) float64 pinhole K at width x height."""
        if self.K is not None:
            return np.asarray(self.K, dtype=np.float64)
        K = TUM_INTRINSICS["freiburg1"].copy()
        K[0] *= self.width / FR1_SIZE[0]
        K[1] *= self.height / FR1_SIZE[1]
        return K

    def frame_stamps_ns(self) -> np.ndarray:
        """(frames,) int64 true times of the colour frames, whole microseconds (as TUM files write
        stamps); the written stamps add the sensor's colour offset."""
        offsets_us = np.round(np.arange(self.frames) * 1e6 / self.fps).astype(np.int64)
        return self.start_stamp_ns + offsets_us * 1000

    def rng(self, *stream: int) -> np.random.Generator:
        """Independent random stream ``stream`` of this seed (scene, imu, noise...)."""
        return stream_rng(self.seed, *stream)

    def path_rng(self, stream: int) -> np.random.Generator:
        """The camera path's random stream: of ``path_seed``, else of ``seed``."""
        return stream_rng(self.seed if self.path_seed is None else self.path_seed, stream)


# The SynthConfig fields of a Kinect beside its camera (``sensor.KINECT``): its accelerometer, in
# steps of g / 819 (freiburg1_rpy's 0.01197 m/s^2), mounted 4 deg off the camera and calibrated to
# 0.5 deg, with the noise and bias of a MEMS part; and its colour noise.
KINECT_FIELDS = dict(accel_noise=0.1, accel_bias=(0.04, -0.03, 0.05), accel_quantum=9.80665 / 819,
                     imu_misalignment_deg=4.0, imu_calibration_error_deg=0.5, image_noise=3.0)
# A path as fast as freiburg1_rpy's (angular rate median 65, p90 108 deg/s; speed median 0.094, p90
# 0.156 m/s): a 4 s loop, at most 100 deg/s and 0.15 m/s (speed median 0.10, p90 0.13 m/s, seeds 0-3).
FAST_PATH = dict(loop_seconds=4.0, max_angular_rate_deg=100.0, max_speed=0.15)
# freiburg1_rpy's conditions: its motion, surfaces at its depths (median 1.3 m: the small room),
# the 10 Hz of its folder (every 3rd frame)
RPY_LIKE = dict(fps=10.0, room="small", **FAST_PATH)


def sensor_config(sensor: str = "exact", **fields) -> SynthConfig:
    """The SynthConfig of a named sensor (``sensor.SENSORS``): "exact" (the defaults) or "kinect"
    (``sensor.KINECT`` and ``KINECT_FIELDS``); ``fields`` override."""
    if sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}: one of {', '.join(SENSORS)}")
    preset = {"sensor": SENSORS[sensor], **(KINECT_FIELDS if sensor == "kinect" else {})}
    return SynthConfig(**{**preset, **fields})


def stream_rng(seed: int, *stream: int) -> np.random.Generator:
    """The random generator of stream ``stream`` of ``seed``; streams do not depend on each other."""
    return np.random.default_rng([seed, *stream])
