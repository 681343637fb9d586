"""The input contract: one time-stamped camera frame, as every source (TUM folder, bag,
ROS topic, synthetic scene) yields it and every backend consumes it.

Conventions: camera frame is OpenCV optical (x right, y down, z forward); stamps are int
nanoseconds of the source image; depth in metres with NaN where there is no reading.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from g3t_ros.features import OrbExtractor, OrbFeatures


@dataclass
class Frame:
    """One colour image with whatever else arrived with it.

    stamp_ns:   source image stamp, int nanoseconds.
    rgb:        (H, W, 3) uint8, RGB order.
    depth:      (H, W) float32 metres registered to ``rgb``, NaN = no reading; None if absent.
    accel:      (3,) float64 m/s^2, mean specific force over a short window around the stamp,
                in the accelerometer's own axes (not yet mapped to the camera); None if absent.
    accel_samples: (M, 3) float64 the raw samples of that window (same axes), for backends that
                filter themselves; None if absent.
    K:          (3, 3) float64 pinhole intrinsics at the resolution of ``rgb``; None if unknown.
    distortion: (5,) float64 lens distortion of ``rgb`` (OpenCV plumb-bob k1, k2, p1, p2, k3; the
                depth is registered to the distorted image); None when the images are pinhole.
    T_world_cam_gt: (4, 4) float64 ground-truth camera-to-world pose (optical centre), if known.
    orb_features: not an input: the keyframe's ORB features (``g3t_ros.features``) once extracted,
                shared by its consumers; ``dataclasses.replace`` drops them.
    """

    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray | None = None
    accel: np.ndarray | None = None
    accel_samples: np.ndarray | None = None
    K: np.ndarray | None = None
    distortion: np.ndarray | None = None
    T_world_cam_gt: np.ndarray | None = None
    orb_features: OrbFeatures | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def size_hw(self) -> tuple[int, int]:
        return int(self.rgb.shape[0]), int(self.rgb.shape[1])

    def orb(self, extractor: OrbExtractor) -> OrbFeatures:
        """The ORB features this frame carries (a backend's ``prepare`` may have extracted them from
        the image it tracks), else those of ``rgb`` as delivered, extracted now and kept."""
        if self.orb_features is None:
            self.orb_features = extractor.of_rgb(self.rgb)
        return self.orb_features
