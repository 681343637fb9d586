"""The synthetic sensor model (g3t_ros.synth.sensor, depth_sensor, camera): each effect against
a known answer, and the exact sensor unchanged."""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
import yaml

from g3t_ros.backends.unproject import kinect_sigma
from g3t_ros.io.cameras import camera_of_source
from g3t_ros.io.trajectory import seconds_to_ns
from g3t_ros.synth import EXACT, KINECT, SensorModel, SynthConfig, render_sequence, sensor_config, write_tum_folder
from g3t_ros.synth.camera import SensorCamera, auto_exposure_gains
from g3t_ros.synth.depth_sensor import border_mask, depth_sigma, edge_holes, quantise_depth, record_depth
from g3t_ros.synth.imu import accelerometer

SMALL = dict(width=160, height=120, texels_per_m=80.0, image_noise=0.0)
REFERENCE = pathlib.Path(__file__).parent / "data" / "synth_exact_seed3_80x60.npz"
GREY_TOL = 1  # 8-bit levels: renders of the same rows by different code paths (float32 on AVX2 / AVX-512)


def _flat(value: float, shape=(60, 80)) -> np.ndarray:
    return np.full(shape, value, np.float32)


def _record(depth, sensor, rgb=None, face=None, normals=None, seed=0):
    """``record_depth`` seen by a narrow camera (f = 1000 px) looking along a face's normal."""
    h, w = depth.shape
    normals = np.array([[0.0, 0.0, -1.0]]) if normals is None else normals
    K = np.array([[1000.0, 0, (w - 1) / 2], [0, 1000.0, (h - 1) / 2], [0, 0, 1]])
    rgb = np.full((h, w, 3), 128, np.uint8) if rgb is None else rgb
    face = np.zeros((h, w), np.uint8) if face is None else face
    return record_depth(depth, face, rgb, np.eye(3), K, normals, sensor, np.random.default_rng(seed))


def test_the_exact_sensor_renders_as_before():
    """Frames, poses and the accelerometer of the exact sensor match those rendered before the
    sensor model existed (commit 6bee426, test/data/synth_exact_seed3_80x60.npz)."""
    ref = np.load(REFERENCE)
    seq = render_sequence(SynthConfig(frames=6, seed=3, width=80, height=60, texels_per_m=80.0))
    assert seq.camera is None and seq.config.sensor.is_exact
    np.testing.assert_array_equal(seq.stamps_ns, ref["stamps_ns"])
    np.testing.assert_array_equal(seq.depth_stamps_ns, ref["stamps_ns"])
    np.testing.assert_array_equal(seq.accel_stamps_ns, ref["accel_stamps_ns"])
    np.testing.assert_allclose(seq.T_world_cam, ref["T_world_cam"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(seq.accel, ref["accel"], rtol=0, atol=1e-9)
    for k, i in enumerate((0, 5)):
        frame = seq[i]
        # the same renderer on another CPU: float32 texture coordinates move, and the bilinear
        # lookup's 1/32 fixed-point weights flip for some pixels (on this AVX2 machine at AVX
        # level: 3 % of pixels by 1-2 levels); a change of the renderer moves far more
        diff = np.abs(frame.rgb.astype(int) - ref["rgb"][k])
        assert diff.max() <= 3 and np.mean(diff > 0) < 0.1 and diff.mean() < 0.1
        np.testing.assert_allclose(frame.depth, ref["depth"][k], rtol=1e-6)


def test_depth_levels_are_the_disparity_steps_at_a_known_depth():
    """c = 0.0029 / m: at 1 m the levels are 1 / (c n), n = 345, 2.89 mm apart (c z^2 = 2.9 mm)."""
    sensor = SensorModel(disparity_step_per_m=0.0029)
    ramp = np.linspace(0.95, 1.05, 80 * 60, dtype=np.float32).reshape(60, 80)
    z = _record(ramp, sensor)
    levels = np.unique(z)
    n = np.rint(1 / (0.0029 * levels))
    np.testing.assert_allclose(levels, 1 / (0.0029 * n), rtol=1e-6)  # every reading on the grid
    steps = np.diff(levels)
    np.testing.assert_allclose(steps, 1 / (0.0029 * n[1:] * (n[1:] + 1)), rtol=1e-4)  # level n to n + 1
    assert steps[np.argmin(np.abs(levels[:-1] - 1.0))] == pytest.approx(0.0029 * 1.0**2, rel=0.01)
    assert np.abs(z - ramp).max() <= steps.max() / 2 + 1e-6  # the nearest level


def test_depth_noise_is_the_confidence_model_of_the_backend():
    """sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 (g3t_ros.backends.unproject): 6.06 mm at 2 m."""
    z = np.linspace(0.2, 5.0, 49)
    np.testing.assert_allclose(depth_sigma(z, KINECT), kinect_sigma(z.copy()), rtol=1e-12)
    noisy = _record(_flat(2.0, (400, 400)), SensorModel(depth_noise_m=KINECT.depth_noise_m))
    assert np.std(noisy - 2.0) == pytest.approx(0.0012 + 0.0019 * 1.6**2, rel=0.02)
    assert abs(np.mean(noisy - 2.0)) < 1e-4


def test_holes_at_depth_discontinuities_dark_and_grazing_surfaces_and_borders():
    step = _flat(1.0)
    step[:, 40:] = 2.0
    holes = edge_holes(step, jump=0.05, width_px=2)
    assert np.array_equal(np.flatnonzero(holes.any(axis=0)), [38, 39, 40, 41]) and holes[:, 38:42].all()
    assert not edge_holes(_flat(1.0) + np.linspace(0, 0.01, 80, dtype=np.float32), 0.05, 2).any()  # a slope
    rgb = np.full((60, 80, 3), 128, np.uint8)
    rgb[10:20, 10:20] = 10
    dark = np.isnan(_record(_flat(1.0), SensorModel(dark_hole_level=25.0), rgb=rgb))
    assert dark[10:20, 10:20].all() and dark.sum() == 100
    # a narrow camera looking along its z: face 0 at 70 deg incidence, face 1 at 85 deg
    tilt = np.deg2rad([70.0, 85.0])
    normals = np.stack([np.zeros(2), -np.sin(tilt), -np.cos(tilt)], axis=1)
    face = np.zeros((60, 80), np.uint8)
    face[:, 40:] = 1
    grazing = np.isnan(_record(_flat(1.0), SensorModel(grazing_hole_deg=78.0), face=face, normals=normals))
    assert grazing[:, 40:].all() and not grazing[:, :40].any()
    border = border_mask((480, 640), KINECT.border_holes)
    assert border.sum(axis=0)[320] == 36 + 3 and border.sum(axis=1)[240] == 10 + 35


def test_readings_outside_the_range_are_holes_and_noise_comes_before_quantisation():
    z = _flat(1.0)
    z[:, :10], z[:, 70:] = 0.3, 6.0
    read = _record(z, KINECT)
    assert np.isnan(read[:, :10]).all() and np.isnan(read[:, 70:]).all()
    valid = read[np.isfinite(read)]
    n = np.rint(1 / (KINECT.disparity_step_per_m * valid))
    np.testing.assert_allclose(valid, 1 / (KINECT.disparity_step_per_m * n), rtol=1e-6)
    assert np.unique(valid).size > 1  # the noise spreads 1 m over several levels


def _moving(sensor: SensorModel, frames: int = 8) -> SynthConfig:
    return SynthConfig(frames=frames, seed=1, fps=10.0, loop_seconds=4.0, max_angular_rate_deg=100.0, max_speed=0.25,
                       sensor=sensor, **SMALL)


def test_a_rolling_shutter_band_is_a_global_shutter_render_at_its_time():
    sensor = dataclasses.replace(EXACT, name="rs", rolling_shutter_s=0.03, shutter_bands=8)
    seq = render_sequence(_moving(sensor))
    rgb, depth = seq.render(4)
    edges, delays = seq.camera.band_edges, seq.camera.band_delays_s
    assert edges.tolist() == [0, 15, 30, 45, 60, 75, 90, 105, 120]
    np.testing.assert_allclose(delays, ((edges[:-1] + edges[1:] - 1) / 2 - 60) / 120 * 0.03)  # backend convention
    differs = 0
    for k in range(8):
        rows = slice(edges[k], edges[k + 1])
        band_rgb, band_depth, _ = seq.renderer.render(seq.path.T_world_cam(seq.times_s[4] + delays[k])[0])
        assert np.abs(rgb[rows].astype(int) - band_rgb[rows]).max() <= GREY_TOL
        np.testing.assert_allclose(depth[rows], band_depth[rows], rtol=1e-6)
        still_rgb = seq.renderer.render(seq.T_world_cam[4])[0]
        differs += np.abs(rgb[rows].astype(int) - still_rgb[rows]).mean() > 2
    assert differs >= 6  # all bands but the middle ones moved against the global shutter's image


class _Still:
    def __init__(self, T):
        self.T = T

    def __call__(self, t):
        return np.repeat(self.T[None], np.size(t), axis=0)


def test_blur_of_a_static_camera_changes_nothing_and_of_a_moving_one_is_the_exposure_mean():
    seq = render_sequence(_moving(EXACT))
    blur = dataclasses.replace(EXACT, name="blur", exposure_s=0.03, blur_samples=3)
    still = [SensorCamera(seq.renderer, _Still(seq.T_world_cam[3]), s, seq.scene.normals) for s in (EXACT, blur)]
    sharp, blurred = (c.record(0.3, 1.0, None, np.random.default_rng(0)) for c in still)
    np.testing.assert_array_equal(blurred[0], sharp[0])
    np.testing.assert_array_equal(blurred[1], sharp[1])
    moving = SensorCamera(seq.renderer, seq.path.T_world_cam, blur, seq.scene.normals)
    rgb, depth = moving.record(0.3, 1.0, None, np.random.default_rng(0))
    subs = [seq.renderer.render(seq.path.T_world_cam(0.3 + dt)[0]) for dt in (-0.01, 0.0, 0.01)]
    mean = np.mean([s[0].astype(np.float64) for s in subs], axis=0)
    assert np.abs(rgb - mean).max() <= 0.5 + GREY_TOL
    assert np.abs(rgb.astype(int) - subs[1][0]).mean() > 2  # blurred against the mid-exposure image
    np.testing.assert_allclose(depth, subs[1][1], rtol=1e-6)  # depth is read at mid-exposure


def test_auto_exposure_follows_the_brightness_one_frame_late_in_gain_steps():
    sensor = SensorModel(auto_exposure_rate=0.5, target_brightness=120.0, gain_step=1 / 16, gain_range=(0.5, 3.0))
    brightness = np.array([100.0] * 5 + [50.0] * 25)
    gains = auto_exposure_gains(brightness, sensor)
    assert np.all(gains[:6] == 19 / 16)  # 1.2 rounded to 1/16, held: frame 5 sees frame 4
    assert gains[6] == pytest.approx(round(16 * 19 / 16 * (120 / (19 / 16 * 50)) ** 0.5) / 16)
    assert np.all(np.diff(gains[5:]) >= 0) and abs(gains[-1] * 50 - 120) <= 50 / 16
    assert np.all(auto_exposure_gains(brightness, EXACT) == 1.0)
    ae = dataclasses.replace(EXACT, name="ae", auto_exposure_rate=0.3, target_brightness=180.0, gain_step=1 / 16)
    seq = render_sequence(_moving(ae))
    assert np.all(seq.gains > 1.0)
    rgb, _ = seq.render(2)
    exact = seq.renderer.render(seq.T_world_cam[2])[0]
    assert np.abs(rgb.astype(float) - np.clip(np.rint(exact * np.float32(seq.gains[2])), 0, 255)).max() <= GREY_TOL


def test_clock_offsets_and_the_depth_delay_appear_in_the_written_stamps_exactly(tmp_path):
    sensor = dataclasses.replace(EXACT, name="clocks", stamp_offsets_s=(0.002, -0.003, 0.005), depth_delay_s=0.007)
    config = dataclasses.replace(_moving(sensor, frames=4), accel_noise=0.0)
    seq = render_sequence(config)
    folder = write_tum_folder(seq, tmp_path / "seq")

    def stamps(name):
        return np.array([seconds_to_ns(line.split()[0]) for line in (folder / name).read_text().splitlines()
                         if not line.startswith("#")])

    true = config.frame_stamps_ns()
    assert (stamps("rgb.txt") - true).tolist() == [2_000_000] * 4
    assert (stamps("depth.txt") - true).tolist() == [4_000_000] * 4  # 7 ms later, stamped 3 ms early
    gt, acc = stamps("groundtruth.txt"), stamps("accelerometer.txt")
    assert (acc - gt).tolist() == [5_000_000] * len(gt)  # both 100 Hz on one true grid
    readings = np.loadtxt(folder / "accelerometer.txt")[:, 1:]
    exact = accelerometer(seq.path, seq.seconds(gt), seq.R_cam_imu.T, 9.81, np.zeros(3), 0.0, None)
    np.testing.assert_allclose(readings, exact, atol=1e-6)  # read at true times, stamped 5 ms late
    depth = seq.render(1)[1]
    np.testing.assert_allclose(depth, seq.renderer.render(seq.path.T_world_cam(seq.times_s[1] + 0.007)[0])[1],
                               rtol=1e-6)


def test_the_kinect_sequence_says_its_rolling_shutter_and_a_calibrated_mounting(tmp_path):
    seq = render_sequence(sensor_config("kinect", frames=3, seed=2, **SMALL))
    folder = write_tum_folder(seq, tmp_path / "kinect")
    camera = camera_of_source(folder)
    assert camera.name == "g3t_synth_kinect" and camera.rolling_shutter_s == 0.03
    assert yaml.safe_load((folder / "camera.yaml").read_text())["rolling_shutter_s"] == 0.03
    R_true_stated = seq.R_cam_imu.T @ seq.R_cam_imu_stated
    angle = np.degrees(np.arccos(np.clip((np.trace(R_true_stated) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(0.5, abs=1e-6)
    q = seq.config.accel_quantum
    np.testing.assert_allclose(seq.accel / q, np.rint(seq.accel / q), atol=1e-9)
    frame = seq[1]
    assert 0.05 < np.isnan(frame.depth).mean() < 0.6 and frame.rgb.dtype == np.uint8


def test_bad_sensor_parameters_are_clear_errors():
    for bad, match in ((dict(blur_samples=4), "blur_samples"), (dict(exposure_s=-0.01), "exposure_s"),
                       (dict(stamp_offsets_s=(0.0, 1.5e-7, 0.0)), "stamp_offsets_s"),
                       (dict(grazing_hole_deg=0.0), "grazing_hole_deg"), (dict(border_holes=(0.6, 0, 0, 0)), "border"),
                       (dict(depth_range_m=(2.0, 1.0)), "depth_range_m"), (dict(shutter_bands=0), "shutter_bands")):
        with pytest.raises(ValueError, match=match):
            SensorModel(**bad)
    with pytest.raises(ValueError, match="unknown sensor"):
        sensor_config("kinect2")
    with pytest.raises(ValueError, match="accel_quantum"):
        SynthConfig(accel_quantum=-1.0)
    with pytest.raises(ValueError, match="path_seed"):
        SynthConfig(path_seed=-2)
    assert quantise_depth(np.array([1.0], np.float32), 0.0029).dtype == np.float32
