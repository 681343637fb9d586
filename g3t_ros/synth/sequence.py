"""A synthetic TUM-style sequence: frames rendered on demand plus the 100 Hz streams."""
from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from g3t_ros.frame import Frame
from g3t_ros.io.association import accel_window
from g3t_ros.synth.config import SynthConfig, stream_rng
from g3t_ros.synth.imu import accelerometer, misalignment
from g3t_ros.synth.path import CameraPath
from g3t_ros.synth.render import Renderer
from g3t_ros.synth.scene import Scene, make_scene

# independent random streams of one seed
_SCENE, _PATH, _IMU, _MISALIGN, _IMAGE_NOISE = range(5)
_NOISE_BANK = 8  # precomputed colour-noise images, picked per frame
_MARGIN_S = 0.1  # the 100 Hz streams start before the first and end after the last frame


@dataclass
class SyntheticSequence:
    """Iterable of ``Frame`` (rendered lazily, ``seq[i]`` renders frame i) with exact ground truth.

    stamps_ns (N,) image stamps; T_world_cam (N, 4, 4) exact poses at them; accel_stamps_ns (M,)
    and accel (M, 3) the accelerometer stream (TUM Kinect axes, m/s^2); gt_stamps_ns (G,) and
    gt_T_world_cam (G, 4, 4) the ground-truth stream; R_cam_imu (3, 3) the accelerometer's true
    orientation (identity unless misaligned); K (3, 3).  World: z up, metres.
    """

    config: SynthConfig
    scene: Scene
    path: CameraPath
    renderer: Renderer
    K: np.ndarray
    stamps_ns: np.ndarray
    T_world_cam: np.ndarray
    accel_stamps_ns: np.ndarray
    accel: np.ndarray
    gt_stamps_ns: np.ndarray
    gt_T_world_cam: np.ndarray
    R_cam_imu: np.ndarray
    noise_bank: np.ndarray | None

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for {len(self)} frames")
        i %= len(self)
        rgb, depth = self.render(i)
        stamp = int(self.stamps_ns[i])
        half = int(round(self.config.accel_half_window_s * 1e9))
        mean, samples = accel_window(self.accel_stamps_ns, self.accel, stamp, half)
        return Frame(stamp_ns=stamp, rgb=rgb, depth=depth, accel=mean, accel_samples=samples,
                     K=self.K.copy(), T_world_cam_gt=self.T_world_cam[i].copy())

    def __iter__(self) -> Iterator[Frame]:
        return (self[i] for i in range(len(self)))

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres) of frame i, noise included."""
        rgb, depth, _ = self.renderer.render(self.T_world_cam[i])
        if self.noise_bank is not None:
            noisy = rgb.astype(np.int16)
            noisy += self.noise_bank[(i * 5 + 3) % _NOISE_BANK]
            rgb = np.clip(noisy, 0, 255).astype(np.uint8)
        return rgb, depth

    def seconds(self, stamps_ns) -> np.ndarray:
        """Path time (s since the first frame) of int-nanosecond stamps."""
        return _seconds(self.config, stamps_ns)


def _seconds(config: SynthConfig, stamps_ns) -> np.ndarray:
    return (np.asarray(stamps_ns, dtype=np.int64) - config.start_stamp_ns) * 1e-9


@functools.lru_cache(maxsize=2)
def _scene(seed: int, boxes: int, texels_per_m: float) -> Scene:
    """The scene of a seed, built once per process (its atlas is read-only, so sharing is safe)."""
    scene = make_scene(stream_rng(seed, _SCENE), boxes, texels_per_m)
    scene.atlas.flags.writeable = False
    return scene


def render_sequence(config: SynthConfig | None = None) -> SyntheticSequence:
    """Build the scene, path and sensor streams of ``config``; frames render when accessed."""
    config = config or SynthConfig()
    scene = _scene(config.seed, config.boxes, config.texels_per_m)
    path = CameraPath(config.rng(_PATH), config.loop_seconds, config.max_speed, config.max_angular_rate_deg)
    K = config.intrinsics
    stamps = config.frame_stamps_ns()
    t0, t1 = -_MARGIN_S, (stamps[-1] - config.start_stamp_ns) * 1e-9 + _MARGIN_S

    def stream(rate_hz: float) -> np.ndarray:
        n = int(np.floor((t1 - t0) * rate_hz)) + 1
        return config.start_stamp_ns + np.round((t0 + np.arange(n) / rate_hz) * 1e6).astype(np.int64) * 1000

    accel_stamps, gt_stamps = stream(config.accel_rate_hz), stream(config.gt_rate_hz)
    R_imu_cam = misalignment(config.rng(_MISALIGN), config.imu_misalignment_deg)
    accel = accelerometer(path, _seconds(config, accel_stamps), R_imu_cam, config.gravity,
                          np.asarray(config.accel_bias),
                          config.accel_noise, config.rng(_IMU))
    noise_bank = None
    if config.image_noise > 0:
        rng = config.rng(_IMAGE_NOISE)
        noise_bank = np.round(rng.normal(scale=config.image_noise, size=(_NOISE_BANK, config.height, config.width, 3))
                              ).astype(np.int16)
    return SyntheticSequence(
        config=config, scene=scene, path=path, renderer=Renderer(scene, K, config.width, config.height), K=K,
        stamps_ns=stamps, T_world_cam=path.T_world_cam(_seconds(config, stamps)), accel_stamps_ns=accel_stamps,
                             accel=accel,
        gt_stamps_ns=gt_stamps, gt_T_world_cam=path.T_world_cam(_seconds(config, gt_stamps)), R_cam_imu=R_imu_cam.T,
        noise_bank=noise_bank)


def benchmark_render(config: SynthConfig | None = None, frames: int = 60) -> dict:
    """Render-only speed (no noise, no PNG writing) over ``frames`` frames of the path."""
    config = config or SynthConfig()
    seq = render_sequence(dataclasses.replace(config, frames=max(frames, 1)))
    seq.renderer.render(seq.T_world_cam[0])  # warm-up
    start = time.perf_counter()
    for i in range(len(seq)):
        seq.renderer.render(seq.T_world_cam[i])
    elapsed = time.perf_counter() - start
    return {"frames": len(seq), "width": config.width, "height": config.height, "boxes": len(seq.scene.boxes),
            "ms_per_frame": 1e3 * elapsed / len(seq), "fps": len(seq) / elapsed}
