"""The camera side of a synthetic sensor: what turns exact renders into what a camera records.

Times are seconds on the ground truth's clock ("true time").  A colour frame's true time is the
middle of its exposure at the image's middle row; with a rolling shutter, row v is read
``(v - H/2) / H * rolling_shutter_s`` later (the rgbd backend's convention, ``backends/rgbd_vo.py``),
and its exposure spans ``exposure_s`` around that.  Every field's default is the exact sensor
(``EXACT``: a global shutter, no blur, no gain, exact depth, every stamp the true time), which
renders exactly as the renderer does; ``KINECT`` is a Kinect v1 (TUM freiburg1) as measured on
freiburg1_rpy where noted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

KINECT_DISPARITY_STEP_PER_M = 0.0029  # freiburg1_rpy's depth levels: 3.0 mm at 1 m, 11.5 at 2, 26 at 3 (c z^2)


@dataclass(frozen=True)
class SensorModel:
    """What a synthetic camera does to exact images (metres, seconds, 8-bit grey levels).

    rolling_shutter_s:  colour (and depth) readout time, top to bottom row (0: global shutter).
    shutter_bands:      with a rolling shutter, the image is rendered in this many bands of rows,
                        each at the pose of its middle row's time.
    exposure_s:         motion blur: the colour image is the mean of ``blur_samples`` renders at
                        times spread evenly over this window (centres of equal sub-intervals).
    blur_samples:       odd, so that the middle render is at mid-exposure (1: no blur).
    auto_exposure_rate: each frame the gain corrects this fraction of the previous frame's
                        brightness error (in log; 0: gain 1 always); see ``auto_exposure_gains``.
    target_brightness:  mean grey level the auto-exposure aims at.
    gain_step:          gains are multiples of this (0: continuous); gain_range bounds them.
    depth_noise_m:      (sigma0, k, z0): axial noise sigma(z) = sigma0 + k (max(z, z0) - z0)^2 m,
                        drawn per pixel before quantisation ((0, 0, z0): none).
    disparity_step_per_m: c of the disparity quantisation: depths are 1 / (c n) for whole n, so
                        neighbouring levels at depth z are about c z^2 apart (0: none).
    depth_range_m:      (min, max) depth read; nearer or farther is a hole.
    edge_hole_px:       holes within this many pixels of a depth discontinuity (a jump of more
                        than ``edge_jump`` x depth between 4-neighbours; 0: none).
    dark_hole_level:    holes where the exact grey level (albedo x light) is below this.
    grazing_hole_deg:   holes where the ray meets the surface at more than this from its normal.
    border_holes:       (left, top, right, bottom) fractions of the width / height without depth
                        at each border (the Kinect's registration of depth to colour leaves them).
    depth_delay_s:      a depth frame is captured this long after its colour frame, at its own
                        poses (a Kinect v1 does not synchronise its two cameras).
    stamp_offsets_s:    (colour, depth, accelerometer): written stamp minus true capture time,
                        whole microseconds.
    """

    name: str = "exact"
    rolling_shutter_s: float = 0.0
    shutter_bands: int = 1
    exposure_s: float = 0.0
    blur_samples: int = 1
    auto_exposure_rate: float = 0.0
    target_brightness: float = 128.0
    gain_step: float = 0.0
    gain_range: tuple = (0.25, 4.0)
    depth_noise_m: tuple = (0.0, 0.0, 0.4)
    disparity_step_per_m: float = 0.0
    depth_range_m: tuple = (0.0, math.inf)
    edge_hole_px: int = 0
    edge_jump: float = 0.05
    dark_hole_level: float = 0.0
    grazing_hole_deg: float = 90.0
    border_holes: tuple = (0.0, 0.0, 0.0, 0.0)
    depth_delay_s: float = 0.0
    stamp_offsets_s: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        problems = []
        for name in ("rolling_shutter_s", "exposure_s", "auto_exposure_rate", "gain_step", "disparity_step_per_m",
                     "edge_hole_px", "edge_jump", "dark_hole_level"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not (isinstance(self.shutter_bands, int) and self.shutter_bands >= 1):
            problems.append(f"shutter_bands must be a whole number >= 1, got {self.shutter_bands!r}")
        if not (isinstance(self.blur_samples, int) and self.blur_samples >= 1 and self.blur_samples % 2 == 1):
            problems.append(f"blur_samples must be an odd whole number >= 1, got {self.blur_samples!r}")
        if self.auto_exposure_rate > 1:
            problems.append(f"auto_exposure_rate must be <= 1, got {self.auto_exposure_rate!r}")
        if not 0 < self.target_brightness < 255:
            problems.append(f"target_brightness must be in (0, 255), got {self.target_brightness!r}")
        if len(self.gain_range) != 2 or not 0 < self.gain_range[0] <= self.gain_range[1]:
            problems.append(f"gain_range must be (low, high) with 0 < low <= high, got {self.gain_range!r}")
        if len(self.depth_noise_m) != 3 or min(self.depth_noise_m) < 0:
            problems.append(f"depth_noise_m must be (sigma0, k, z0) >= 0, got {self.depth_noise_m!r}")
        if len(self.depth_range_m) != 2 or not 0 <= self.depth_range_m[0] < self.depth_range_m[1]:
            problems.append(f"depth_range_m must be (min, max) with 0 <= min < max, got {self.depth_range_m!r}")
        if not 0 < self.grazing_hole_deg <= 90:
            problems.append(f"grazing_hole_deg must be in (0, 90], got {self.grazing_hole_deg!r}")
        if len(self.border_holes) != 4 or min(self.border_holes) < 0 or max(self.border_holes) >= 0.5:
            problems.append(f"border_holes must be 4 fractions in [0, 0.5), got {self.border_holes!r}")
        if len(self.stamp_offsets_s) != 3 or any(abs(o * 1e6 - round(o * 1e6)) > 1e-6 for o in self.stamp_offsets_s):
            problems.append(f"stamp_offsets_s must be 3 whole microseconds (s), got {self.stamp_offsets_s!r}")
        if abs(self.depth_delay_s * 1e6 - round(self.depth_delay_s * 1e6)) > 1e-6:
            problems.append(f"depth_delay_s must be whole microseconds, got {self.depth_delay_s!r}")
        if problems:
            raise ValueError("SensorModel: " + "; ".join(problems))

    @property
    def blurs(self) -> bool:
        return self.blur_samples > 1 and self.exposure_s > 0

    @property
    def is_exact(self) -> bool:
        """True when every field is the exact sensor's (frames render as the renderer's, bit for bit)."""
        return all(getattr(self, f.name) == f.default for f in fields(self) if f.name != "name")

    def stamp_offset_us(self, stream: int) -> int:
        """Stamp offset of stream 0 (colour), 1 (depth) or 2 (accelerometer), microseconds."""
        return int(round(self.stamp_offsets_s[stream] * 1e6))


EXACT = SensorModel()

# A Kinect v1 as on TUM freiburg1: 30 ms readout, 32 bands (0.94 ms, under a pixel at 100 deg/s);
# exposure and gain as an indoor auto-exposure runs; depth noise as g3t_ros.backends.unproject
# assumes; holes at edges, dark and grazing surfaces, its registration border (freiburg1_rpy: the
# first 36 rows, the last 35 columns, about 10 columns on the left and 3 rows at the bottom read
# nothing) and outside its range; depth 7 ms after colour
# (freiburg1_rpy's associated pairs: typically +7 ms, -20..+16 ms); the accelerometer stamped
# 5 ms late.
KINECT = SensorModel(
    name="kinect", rolling_shutter_s=0.03, shutter_bands=32, exposure_s=0.015, blur_samples=5,
    auto_exposure_rate=0.3, target_brightness=120.0, gain_step=1 / 16, gain_range=(0.5, 3.0),
    depth_noise_m=(0.0012, 0.0019, 0.4), disparity_step_per_m=KINECT_DISPARITY_STEP_PER_M, depth_range_m=(0.5, 5.0),
    edge_hole_px=2, edge_jump=0.05, dark_hole_level=25.0, grazing_hole_deg=78.0,
    border_holes=(10 / 640, 36 / 480, 35 / 640, 3 / 480),
    depth_delay_s=0.007, stamp_offsets_s=(0.0, 0.0, 0.005))

SENSORS = {"exact": EXACT, "kinect": KINECT}
