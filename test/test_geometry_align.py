"""Robust pointmap alignment (VGGT-Long style IRLS) on synthetic pointmaps with exact truth."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import (
    InsufficientPointsError,
    ShapeMismatchError,
    Sim3,
    SimY3,
    align_pointmaps,
    procrustes,
    rotation_error_deg,
)

T_SIM3 = Sim3(Rotation.from_rotvec([0.3, -0.4, 0.2]).as_matrix(), np.array([0.5, -0.3, 1.2]), 1.6)
T_SIMY3 = SimY3(0.8, np.array([-0.4, 0.2, 0.6]), 0.7).to_sim3()


def pointmaps(rng, T_dst_src: Sim3, shape=(3, 48, 64), noise=0.002, outliers=0.0):
    """dst pointmaps (a wavy surface, ~1 m spread) and src = T^-1 dst + noise, gross outliers in src."""
    n, h, w = shape
    v, u = np.mgrid[0:h, 0:w] / max(h, w)
    dst = np.stack([np.stack([u * 2 - 1 + 0.2 * i, v * 1.5 - 0.7, 2 + 0.3 * np.sin(5 * u + i) * np.cos(4 * v)], -1)
                    for i in range(n)])
    src = T_dst_src.inverse().apply(dst) + rng.normal(scale=noise / T_dst_src.s, size=dst.shape)
    bad = rng.random(shape) < outliers
    src[bad] += rng.normal(scale=1.0, size=(int(bad.sum()), 3))
    conf_src = 1 + rng.exponential(3.0, size=shape)
    conf_dst = 1 + rng.exponential(3.0, size=shape)
    return src.astype(np.float32), conf_src.astype(np.float32), dst.astype(np.float32), conf_dst.astype(np.float32)


def errors(T: Sim3, T_true: Sim3) -> tuple[float, float, float]:
    return rotation_error_deg(T.R, T_true.R), abs(T.s / T_true.s - 1), float(np.linalg.norm(T.t - T_true.t))


@pytest.mark.parametrize("mode,T_true", [("sim3", T_SIM3), ("simy3", T_SIMY3)])
def test_irls_recovers_truth_with_20_percent_outliers_where_procrustes_fails(mode, T_true):
    rng = np.random.default_rng(20)
    src, c_src, dst, c_dst = pointmaps(rng, T_true, outliers=0.2)
    result = align_pointmaps(src, c_src, dst, c_dst, mode=mode)
    rot, scale, trans = errors(result.T_dst_src, T_true)
    plain = procrustes(src.reshape(-1, 3), dst.reshape(-1, 3), np.sqrt(c_src * c_dst).reshape(-1))
    rot_p, scale_p, trans_p = errors(plain, T_true)
    print(f"{mode}: IRLS rot {rot:.4f} deg scale {scale:.2e} trans {trans:.2e} | "
          f"Procrustes rot {rot_p:.3f} deg scale {scale_p:.2e} trans {trans_p:.2e} | {result.diagnostics}")
    assert rot < 0.05 and scale < 1e-3 and trans < 2e-3
    assert scale_p > 0.05 and (rot_p > 1.0 or trans_p > 0.05)
    d = result.diagnostics
    assert d.n_points == src.size // 3 and 1 <= d.iterations <= 5     # one level: at most max_iters
    assert d.inlier_fraction == pytest.approx(0.8, abs=0.02)
    assert d.residual_rms == pytest.approx(0.002 * math.sqrt(3), rel=0.2)   # inlier noise, dst units
    if mode == "simy3":
        np.testing.assert_allclose(result.T_dst_src.R[1], [0, 1, 0], atol=1e-15)
        np.testing.assert_allclose(result.T_dst_src_y.matrix(), result.T_dst_src.matrix(), atol=1e-12)
    else:
        assert result.T_dst_src_y is None


def test_without_outliers_it_is_the_confidence_weighted_procrustes():
    rng = np.random.default_rng(21)
    src, c_src, dst, c_dst = pointmaps(rng, T_SIM3, noise=0.01)       # all residuals << delta
    result = align_pointmaps(src, c_src, dst, c_dst, refit_inliers=False)
    closed_form = procrustes(src.reshape(-1, 3).astype(np.float64), dst.reshape(-1, 3).astype(np.float64),
                             np.sqrt(c_src.astype(np.float64) * c_dst).reshape(-1))
    np.testing.assert_allclose(result.T_dst_src.matrix(), closed_form.matrix(), atol=2e-5)
    assert result.diagnostics.inlier_fraction == 1.0 and result.diagnostics.iterations == 1


def test_noise_free_pointmaps_are_recovered_exactly():
    rng = np.random.default_rng(22)
    for mode, T_true in (("sim3", T_SIM3), ("simy3", T_SIMY3)):
        src, c_src, dst, c_dst = pointmaps(rng, T_true, noise=0.0)
        np.testing.assert_allclose(align_pointmaps(src, c_src, dst, c_dst, mode=mode).T_dst_src.matrix(),
                                   T_true.matrix(), atol=2e-5)


def test_invalid_pixels_and_relative_confidence_threshold():
    rng = np.random.default_rng(23)
    src, c_src, dst, c_dst = pointmaps(rng, T_SIM3)
    src[0, :5] = np.nan                           # 5 * 64 pixels with NaN points
    dst[1, 0, :7] = np.inf                        # 7 pixels with inf points
    src[2, 5, :4, 1] = -np.inf                    # 4 pixels with one -inf coordinate
    c_src[2, :2] = 0.0                            # 2 * 64 pixels marked invalid by zero confidence
    c_dst[2, 10, :3] = np.nan                     # 3 pixels with NaN confidence
    median = min(np.median(c_src[c_src > 0]), np.median(c_dst[np.isfinite(c_dst)]))
    c_dst[1, 20, :11] = 0.09 * median             # 11 pixels just below 0.1 x median
    c_dst[1, 21, :13] = 0.11 * median             # 13 pixels just above: kept
    n_valid = src.size // 3 - 5 * 64 - 7 - 4 - 2 * 64 - 3 - 11
    for coarse_points in (None, 2000):            # compacted pixels / a subset, then raw blocks of all
        result = align_pointmaps(src, c_src, dst, c_dst, coarse_points=coarse_points)
        assert result.diagnostics.n_points == n_valid
        assert rotation_error_deg(result.T_dst_src.R, T_SIM3.R) < 0.05


def test_coarse_to_fine_matches_full_resolution_irls():
    rng = np.random.default_rng(24)
    src, c_src, dst, c_dst = pointmaps(rng, T_SIM3, shape=(4, 96, 128), outliers=0.05)
    src[1, 40:43] = np.nan                        # invalid pixels in several blocks of the full pass
    c_dst[3, 90:, :77] = 0.0
    fine = align_pointmaps(src, c_src, dst, c_dst, coarse_points=None)
    coarse = align_pointmaps(src, c_src, dst, c_dst, coarse_points=5000)
    assert coarse.diagnostics.iterations > fine.diagnostics.iterations - 1   # coarse levels add iterations
    assert coarse.diagnostics.n_points == fine.diagnostics.n_points == src.size // 3 - 3 * 128 - 6 * 77
    np.testing.assert_allclose(coarse.T_dst_src.matrix(), fine.T_dst_src.matrix(), atol=2e-5)


def test_inlier_refit_removes_the_outlier_bias_of_the_huber_scale():
    rng = np.random.default_rng(25)
    src, c_src, dst, c_dst = pointmaps(rng, T_SIM3, outliers=0.1)
    huber_only = align_pointmaps(src, c_src, dst, c_dst, refit_inliers=False)     # VGGT-Long exactly
    refit = align_pointmaps(src, c_src, dst, c_dst)
    assert errors(refit.T_dst_src, T_SIM3)[1] < 0.2 * errors(huber_only.T_dst_src, T_SIM3)[1]


def test_flat_inputs_and_missing_confidences():
    rng = np.random.default_rng(26)
    src, _, dst, _ = pointmaps(rng, T_SIMY3)
    result = align_pointmaps(src.reshape(-1, 3), None, dst.reshape(-1, 3), None, mode="simy3")
    assert rotation_error_deg(result.T_dst_src.R, T_SIMY3.R) < 0.05


def test_bad_input_raises_typed_errors():
    rng = np.random.default_rng(27)
    src, c_src, dst, c_dst = pointmaps(rng, T_SIM3, shape=(1, 8, 8))
    with pytest.raises(ShapeMismatchError):
        align_pointmaps(src, c_src, dst[:, :4], c_dst[:, :4])
    with pytest.raises(ShapeMismatchError):
        align_pointmaps(src, c_src[:, :4], dst, c_dst)
    with pytest.raises(ShapeMismatchError):
        align_pointmaps(src[..., :2], c_src, dst[..., :2], c_dst)
    with pytest.raises(InsufficientPointsError):
        align_pointmaps(src, np.zeros_like(c_src), dst, c_dst)
    nan_src = src.copy()
    nan_src.reshape(-1, 3)[2:] = np.nan                # only 2 valid pixels
    with pytest.raises(InsufficientPointsError):
        align_pointmaps(nan_src, c_src, dst, c_dst)
    with pytest.raises(InsufficientPointsError):
        align_pointmaps(src, c_src, dst, c_dst, min_points=100)
    with pytest.raises(InsufficientPointsError):
        align_pointmaps(src.reshape(-1, 3)[:0], None, dst.reshape(-1, 3)[:0], None)
    with pytest.raises(ValueError):
        align_pointmaps(src, c_src, dst, c_dst, mode="se3")
