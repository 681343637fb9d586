"""A synthetic camera: the renderer's exact images made into what a ``SensorModel`` records.

Colour at true time t (seconds): row band k (``band_edges``) is rendered from the pose at its
middle row's read time t + (v_k - H/2) / H * rolling_shutter_s; with motion blur it is the mean of
renders at ``blur_samples`` times spread over the exposure around that; then scaled by the
frame's gain, noise added, rounded to 8 bits.  Depth: the same bands at t + depth_delay_s, read
at mid-exposure (structured light is not averaged over the exposure), then
``depth_sensor.record_depth``.  Poses are camera-to-world T_world_cam, world z up.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from g3t_ros.synth.depth_sensor import record_depth
from g3t_ros.synth.render import Renderer
from g3t_ros.synth.sensor import SensorModel


def auto_exposure_gains(brightness: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """(N,) gain of each frame, of the frames' (N,) mean grey levels at gain 1.

    The controller is converged on frame 0 (g_0 = target / b_0) and then sees each frame one
    frame late: g_i = g_(i-1) (target / (g_(i-1) b_(i-1)))^rate, bounded to ``gain_range`` and
    rounded to a multiple of ``gain_step``.  Rate 0 gives gain 1 throughout."""
    b = np.maximum(np.asarray(brightness, dtype=np.float64), 1e-3)
    if sensor.auto_exposure_rate == 0 or b.size == 0:
        return np.ones(b.size)

    def applied(g: float) -> float:
        g = float(np.clip(g, *sensor.gain_range))
        return max(sensor.gain_step * round(g / sensor.gain_step), sensor.gain_step) if sensor.gain_step else g

    gains = np.empty(b.size)
    gains[0] = applied(sensor.target_brightness / b[0])
    for i in range(1, b.size):
        error = sensor.target_brightness / (gains[i - 1] * b[i - 1])
        gains[i] = applied(gains[i - 1] * error ** sensor.auto_exposure_rate)
    return gains


class SensorCamera:
    """Renders what ``sensor`` records along a path (``T_world_cam_at``: (N,) true times in
    seconds -> (N, 4, 4) poses); ``normals_world`` (F, 3) are the scene's face normals."""

    def __init__(self, renderer: Renderer, T_world_cam_at: Callable[[np.ndarray], np.ndarray], sensor: SensorModel,
                 normals_world: np.ndarray):
        self.renderer, self.T_world_cam_at, self.sensor = renderer, T_world_cam_at, sensor
        self.normals_world = np.asarray(normals_world, dtype=np.float64)
        h = renderer.height
        bands = sensor.shutter_bands if sensor.rolling_shutter_s > 0 else 1
        self.band_edges = np.linspace(0, h, min(bands, h) + 1).astype(int)
        middle_rows = (self.band_edges[:-1] + self.band_edges[1:] - 1) / 2.0
        self.band_delays_s = (middle_rows - h / 2.0) / h * sensor.rolling_shutter_s
        s = sensor.blur_samples if sensor.blurs else 1
        self.exposure_offsets_s = ((np.arange(s) + 0.5) / s - 0.5) * sensor.exposure_s

    def render_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8, depth float32, face uint8) exact, each row band at its read time for a frame at t_s."""
        return self.renderer.render_rows(self.T_world_cam_at(t_s + self.band_delays_s), self.band_edges)

    def exposure(self, t_s: float) -> tuple[np.ndarray, tuple]:
        """The colour frame at t_s as float32 (H, W, 3) mean over the exposure, and the exact
        render at mid-exposure (rgb, depth, face)."""
        total, middle = None, None
        for k, offset in enumerate(self.exposure_offsets_s):
            rendered = self.render_at(t_s + offset)
            total = rendered[0].astype(np.float32) if total is None else total + rendered[0]
            if k == len(self.exposure_offsets_s) // 2:
                middle = rendered
        return total / np.float32(len(self.exposure_offsets_s)), middle

    def record(self, t_s: float, gain: float, noise: np.ndarray | None,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, NaN = no reading) of the frame whose
        colour is read at t_s, with its ``gain``, additive colour ``noise`` (int16 (H, W, 3) or None)
        and the depth noise drawn from ``rng``."""
        mean, middle = self.exposure(t_s)
        mean *= np.float32(gain)
        if noise is not None:
            mean += noise
        rgb = np.clip(np.rint(mean), 0, 255).astype(np.uint8)
        t_depth = t_s + self.sensor.depth_delay_s
        exact_rgb, depth, face = middle if self.sensor.depth_delay_s == 0 else self.render_at(t_depth)
        R_world_cam = self.T_world_cam_at(np.array([t_depth]))[0, :3, :3]
        return rgb, record_depth(depth, face, exact_rgb, R_world_cam, self.renderer.K, self.normals_world,
                                 self.sensor, rng)
