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
from g3t_ros.synth.camera import SensorCamera, auto_exposure_gains
from g3t_ros.synth.config import SynthConfig, stream_rng
from g3t_ros.synth.imu import accelerometer, misalignment
from g3t_ros.synth.path import CameraPath
from g3t_ros.synth.render import Renderer
from g3t_ros.synth.scene import Scene, make_scene

# independent random streams of one seed (new streams go at the end: the others stay as they were)
_SCENE, _PATH, _IMU, _MISALIGN, _IMAGE_NOISE, _DEPTH_NOISE, _CALIBRATION = range(7)
_NOISE_BANK = 8  # precomputed colour-noise images, picked per frame
_MARGIN_S = 0.1  # the 100 Hz streams start before the first and end after the last frame
_PREVIEW_SCALE = 8  # auto-exposure meters brightness on renders this many times smaller
START_CLEARANCE_M = 0.3  # a checked path keeps this far inside the room's furniture-free area


@dataclass
class SyntheticSequence:
    """Iterable of ``Frame`` (rendered lazily, ``seq[i]`` renders frame i) with exact ground truth.

    stamps_ns (N,) colour stamps as written; T_world_cam (N, 4, 4) exact poses at the frames' true
    times (mid-exposure of the middle row); depth_stamps_ns (N,) depth stamps as written;
    accel_stamps_ns (M,) and accel (M, 3) the accelerometer stream (stamps as written, TUM Kinect
    axes, m/s^2); gt_stamps_ns (G,) and gt_T_world_cam (G, 4, 4) the ground-truth stream (true
    times); R_cam_imu (3, 3) the accelerometer's true orientation (identity unless misaligned) and
    R_cam_imu_stated the one camera.yaml states; gains (N,) the colour gain of each frame; times_s
    (N,) the frames' true times, seconds since the first; K (3, 3).
    camera is None for the exact sensor (frames are the renderer's own).  World: z up, metres.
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
    depth_stamps_ns: np.ndarray
    R_cam_imu_stated: np.ndarray
    gains: np.ndarray
    times_s: np.ndarray
    camera: SensorCamera | None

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
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, NaN = no reading) of frame i, noise included."""
        noise = None if self.noise_bank is None else self.noise_bank[(i * 5 + 3) % _NOISE_BANK]
        if self.camera is not None:
            return self.camera.record(float(self.times_s[i]), float(self.gains[i]), noise,
                                      self.config.rng(_DEPTH_NOISE, i))
        rgb, depth, _ = self.renderer.render(self.T_world_cam[i])
        if noise is not None:
            noisy = rgb.astype(np.int16)
            noisy += noise
            rgb = np.clip(noisy, 0, 255).astype(np.uint8)
        return rgb, depth

    def seconds(self, stamps_ns) -> np.ndarray:
        """Path time (s since the first frame) of int-nanosecond stamps on the true clock."""
        return _seconds(self.config, stamps_ns)


def _seconds(config: SynthConfig, stamps_ns) -> np.ndarray:
    return (np.asarray(stamps_ns, dtype=np.int64) - config.start_stamp_ns) * 1e-9


@functools.lru_cache(maxsize=2)
def _scene(seed: int, boxes: int, texels_per_m: float, room: str) -> Scene:
    """The scene of a seed, built once per process (its atlas is read-only, so sharing is safe)."""
    scene = make_scene(stream_rng(seed, _SCENE), boxes, texels_per_m, room)
    scene.atlas.flags.writeable = False
    return scene


def _check_inside(path: CameraPath, scene: Scene, config: SynthConfig) -> None:
    """ValueError unless the path keeps START_CLEARANCE_M inside the furniture-free area (checked
    for started paths and rooms other than the standard one, whose centred paths always fit)."""
    lo, hi = path.horizontal_extent()
    bound = scene.free_half - START_CLEARANCE_M
    if np.any(lo < -bound) or np.any(hi > bound):
        where = "" if config.start is None else f"started at {tuple(config.start)}, "
        raise ValueError(
            f"the path ({where}room {config.room!r}) spans x {lo[0]:.2f}..{hi[0]:.2f}, y {lo[1]:.2f}..{hi[1]:.2f} m, "
            f"outside |x| <= {bound[0]:.2f}, |y| <= {bound[1]:.2f} m ({START_CLEARANCE_M} m inside the "
            f"furniture-free area): start it nearer the centre, slow it down (max_speed), take another path seed "
            f"or a larger room")


def _brightness(scene: Scene, K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray) -> np.ndarray:
    """(N,) mean grey level of each pose's exact view, metered on a render _PREVIEW_SCALE times smaller."""
    K_small = K.copy()
    K_small[:2] /= _PREVIEW_SCALE
    preview = Renderer(scene, K_small, max(1, width // _PREVIEW_SCALE), max(1, height // _PREVIEW_SCALE), threads=1)
    grey = np.array([0.299, 0.587, 0.114])
    return np.array([float((preview.render(T)[0].reshape(-1, 3) @ grey).mean()) for T in T_world_cam])


def render_sequence(config: SynthConfig | None = None) -> SyntheticSequence:
    """Build the scene, path and sensor streams of ``config``; frames render when accessed.
    Raises ValueError when a started path leaves the room's free area."""
    config = config or SynthConfig()
    sensor = config.sensor
    scene = _scene(config.seed, config.boxes, config.texels_per_m, config.room)
    path = CameraPath(config.path_rng(_PATH), config.loop_seconds, config.max_speed, config.max_angular_rate_deg,
                      config.start)
    if config.start is not None or config.room != "standard":
        _check_inside(path, scene, config)
    K = config.intrinsics
    true_stamps = config.frame_stamps_ns()
    t0, t1 = -_MARGIN_S, (true_stamps[-1] - config.start_stamp_ns) * 1e-9 + _MARGIN_S

    def stream(rate_hz: float) -> np.ndarray:
        n = int(np.floor((t1 - t0) * rate_hz)) + 1
        return config.start_stamp_ns + np.round((t0 + np.arange(n) / rate_hz) * 1e6).astype(np.int64) * 1000

    accel_true, gt_stamps = stream(config.accel_rate_hz), stream(config.gt_rate_hz)
    R_imu_cam = misalignment(config.rng(_MISALIGN), config.imu_misalignment_deg)
    accel = accelerometer(path, _seconds(config, accel_true), R_imu_cam, config.gravity,
                          np.asarray(config.accel_bias), config.accel_noise, config.rng(_IMU), config.accel_quantum)
    noise_bank = None
    if config.image_noise > 0:
        rng = config.rng(_IMAGE_NOISE)
        noise_bank = np.round(rng.normal(scale=config.image_noise, size=(_NOISE_BANK, config.height, config.width, 3))
                              ).astype(np.int16)
    times_s = _seconds(config, true_stamps)
    T_world_cam = path.T_world_cam(times_s)
    renderer = Renderer(scene, K, config.width, config.height)
    camera, gains = None, np.ones(config.frames)
    if not sensor.is_exact:
        camera = SensorCamera(renderer, path.T_world_cam, sensor, scene.normals)
        if sensor.auto_exposure_rate > 0:
            gains = auto_exposure_gains(_brightness(scene, K, config.width, config.height, T_world_cam), sensor)
    delay_ns = int(round(sensor.depth_delay_s * 1e6)) * 1000
    R_cam_imu_stated = misalignment(config.rng(_CALIBRATION), config.imu_calibration_error_deg) @ R_imu_cam.T
    return SyntheticSequence(
        config=config, scene=scene, path=path, renderer=renderer, K=K,
        stamps_ns=true_stamps + sensor.stamp_offset_us(0) * 1000, T_world_cam=T_world_cam,
        accel_stamps_ns=accel_true + sensor.stamp_offset_us(2) * 1000, accel=accel,
        gt_stamps_ns=gt_stamps, gt_T_world_cam=path.T_world_cam(_seconds(config, gt_stamps)), R_cam_imu=R_imu_cam.T,
        noise_bank=noise_bank, depth_stamps_ns=true_stamps + delay_ns + sensor.stamp_offset_us(1) * 1000,
        R_cam_imu_stated=R_cam_imu_stated, gains=gains, times_s=times_s, camera=camera)


def benchmark_render(config: SynthConfig | None = None, frames: int = 60) -> dict:
    """Render-only speed (no noise, no PNG writing) over ``frames`` frames of the path: the
    renderer's for the exact sensor, else the sensor camera's (bands, blur, depth effects)."""
    config = config or SynthConfig()
    seq = render_sequence(dataclasses.replace(config, frames=max(frames, 1), image_noise=0.0))
    seq.render(0)  # warm-up
    start = time.perf_counter()
    for i in range(len(seq)):
        seq.render(i)
    elapsed = time.perf_counter() - start
    return {"frames": len(seq), "width": config.width, "height": config.height, "boxes": len(seq.scene.boxes),
            "sensor": config.sensor.name, "ms_per_frame": 1e3 * elapsed / len(seq), "fps": len(seq) / elapsed}
