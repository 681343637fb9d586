"""Parameters of a synthetic sequence (scene, camera path, sensors), all in SI units."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.io.cameras import TUM_INTRINSICS

FR1_SIZE = (640, 480)  # width, height of the TUM freiburg1 calibration
MAX_BOXES = 40  # 6 room faces + 6 per box must fit the renderer's uint8 face ids


@dataclass(frozen=True)
class SynthConfig:
    """What to render.  The same config (seed included) always gives the same sequence.

    frames, fps:        number of colour/depth frames and their rate (TUM: 30 Hz).
    width, height:      image size; K is the TUM freiburg1 calibration scaled to it unless ``K`` is given.
    loop_seconds:       period of the camera path: at t = loop_seconds the camera is back at its
                        start pose (the revisit for loop closure); longer sequences loop again.
    max_speed:          m/s and max_angular_rate_deg deg/s: the path is scaled down to stay below.
    boxes:              number of furniture pieces (0 = empty room).
    texels_per_m:       texture resolution on the surfaces.
    accel_rate_hz, gt_rate_hz: rates of the accelerometer and ground-truth streams.
    accel_noise:        white noise std per accelerometer sample, m/s^2 (per axis).
    accel_bias:         constant bias (3,) added in the sensor axes, m/s^2.
    imu_misalignment_deg: rotation of the accelerometer against the camera (about a seed-chosen axis).
    accel_half_window_s: Frame.accel is the mean of the samples within +- this of the image stamp.
    image_noise:        std of the additive colour noise, 8-bit levels (0 = none).
    start_stamp_ns:     stamp of the first frame.
    """

    frames: int = 300
    seed: int = 0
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
    imu_misalignment_deg: float = 0.0
    accel_half_window_s: float = 0.05
    image_noise: float = 2.0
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
        for name in ("accel_noise", "image_noise", "imu_misalignment_deg", "accel_half_window_s", "boxes"):
            if getattr(self, name) < 0:
                raise ValueError(f"SynthConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.boxes > MAX_BOXES:
            raise ValueError(f"SynthConfig.boxes must be <= {MAX_BOXES}, got {self.boxes}")
        if len(self.accel_bias) != 3:
            raise ValueError(f"SynthConfig.accel_bias must have 3 values, got {self.accel_bias!r}")
        if self.K is not None and np.asarray(self.K).shape != (3, 3):
            raise ValueError("SynthConfig.K must be a 3x3 matrix")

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
        """(frames,) int64 image stamps, whole microseconds (as TUM files write them)."""
        offsets_us = np.round(np.arange(self.frames) * 1e6 / self.fps).astype(np.int64)
        return self.start_stamp_ns + offsets_us * 1000

    def rng(self, *stream: int) -> np.random.Generator:
        """Independent random stream ``stream`` of this seed (scene, path, imu, noise...)."""
        return stream_rng(self.seed, *stream)


def stream_rng(seed: int, *stream: int) -> np.random.Generator:
    """The random generator of stream ``stream`` of ``seed``; streams do not depend on each other."""
    return np.random.default_rng([seed, *stream])
