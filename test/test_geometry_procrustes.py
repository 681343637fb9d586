"""Procrustes (Algorithm 1) and GA-Procrustes (Algorithm 2) against known transforms."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import (
    DegenerateInputError,
    GeometryError,
    InsufficientPointsError,
    NonFiniteInputError,
    ShapeMismatchError,
    Sim3,
    SimY3,
    ga_procrustes,
    procrustes,
    rotation_error_deg,
)


def random_sim3(rng) -> Sim3:
    return Sim3(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3) * 3, math.exp(rng.normal()))


def random_simy3(rng) -> SimY3:
    return SimY3(rng.uniform(-math.pi, math.pi), rng.normal(size=3) * 3, math.exp(rng.normal()))


@pytest.mark.parametrize("weighted", [False, True])
def test_exact_recovery_noise_free(weighted):
    rng = np.random.default_rng(10)
    for _ in range(25):
        P = rng.normal(size=(rng.integers(3, 300), 3)) * rng.uniform(0.1, 10)
        w = rng.uniform(0.1, 2.0, size=len(P)) if weighted else None
        T = random_sim3(rng)
        np.testing.assert_allclose(procrustes(P, T.apply(P), w).matrix(), T.matrix(), atol=1e-9, rtol=0)
        Y = random_simy3(rng)
        E = ga_procrustes(P, Y.apply(P), w)
        np.testing.assert_allclose(E.matrix(), Y.matrix(), atol=1e-9, rtol=0)
        assert math.remainder(E.yaw - Y.yaw, 2 * math.pi) == pytest.approx(0, abs=1e-9)


def test_exact_recovery_float32():
    rng = np.random.default_rng(11)
    for _ in range(25):
        P = (rng.normal(size=(500, 3))).astype(np.float32)
        T, Y = random_sim3(rng), random_simy3(rng)
        E = procrustes(P, T.apply(P), np.ones(len(P), np.float32))
        np.testing.assert_allclose(E.matrix(), T.matrix(), atol=1e-5 * max(1.0, T.s), rtol=0)
        np.testing.assert_allclose(ga_procrustes(P, Y.apply(P)).matrix(), Y.matrix(), atol=1e-5 * max(1.0, Y.s))


def test_coplanar_points_are_fine_for_sim3():
    rng = np.random.default_rng(12)
    P = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]
    T = random_sim3(rng)
    np.testing.assert_allclose(procrustes(P, T.apply(P)).matrix(), T.matrix(), atol=1e-9)


def test_ga_procrustes_returns_pure_y_rotations_on_any_data():
    rng = np.random.default_rng(13)
    for _ in range(50):
        P = rng.normal(size=(40, 3))
        Q = random_sim3(rng).apply(P) + rng.normal(size=P.shape)       # not a Sim_y(3) relation at all
        R = ga_procrustes(P, Q).to_sim3().R
        np.testing.assert_allclose(R[1], [0, 1, 0], atol=1e-15)
        np.testing.assert_allclose(R[:, 1], [0, 1, 0], atol=1e-15)


def test_ga_procrustes_beats_procrustes_on_noisy_gravity_aligned_data():
    rng = np.random.default_rng(14)
    ga_errors, full_errors = [], []
    for _ in range(200):
        P = rng.normal(size=(20, 3))
        Y = random_simy3(rng)
        Q = Y.apply(P) + rng.normal(scale=0.05 * Y.s, size=P.shape)
        ga_errors.append(rotation_error_deg(ga_procrustes(P, Q).to_sim3().R, Y.to_sim3().R))
        full_errors.append(rotation_error_deg(procrustes(P, Q).R, Y.to_sim3().R))
    ga_errors, full_errors = np.array(ga_errors), np.array(full_errors)
    print(f"rotation error over 200 seeds: GA mean {ga_errors.mean():.3f} deg, Procrustes {full_errors.mean():.3f} deg")
    assert ga_errors.mean() < 0.8 * full_errors.mean()
    assert np.mean(ga_errors < full_errors) > 0.6


def test_zero_weights_ignore_points():
    rng = np.random.default_rng(15)
    P = rng.normal(size=(30, 3))
    T = random_sim3(rng)
    Q = T.apply(P)
    Q[:10] += 100.0                                    # garbage, weighted out below
    w = np.r_[np.zeros(10), np.ones(20)]
    np.testing.assert_allclose(procrustes(P, Q, w).matrix(), T.matrix(), atol=1e-9)


def test_scale_is_the_weighted_rms_ratio():
    rng = np.random.default_rng(16)
    P, Q = rng.normal(size=(100, 3)), rng.normal(size=(100, 3)) * 3.0
    w = rng.uniform(0, 1, 100)
    rms = lambda X: math.sqrt(np.sum(w * np.sum((X - np.average(X, 0, w)) ** 2, 1)) / w.sum())  # noqa: E731
    assert procrustes(P, Q, w).s == pytest.approx(rms(Q) / rms(P), rel=1e-12)
    assert ga_procrustes(P, Q, w).s == pytest.approx(rms(Q) / rms(P), rel=1e-12)


def test_bad_input_raises_typed_errors():
    rng = np.random.default_rng(17)
    P = rng.normal(size=(10, 3))
    with pytest.raises(InsufficientPointsError):
        procrustes(P[:2], P[:2])
    with pytest.raises(InsufficientPointsError):
        procrustes(P, P, np.zeros(10))
    with pytest.raises(InsufficientPointsError):
        ga_procrustes(P, P, np.r_[1.0, 1.0, np.zeros(8)])
    bad = P.copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteInputError):
        procrustes(bad, P)
    with pytest.raises(NonFiniteInputError):
        procrustes(P, P, np.r_[np.inf, np.ones(9)])
    with pytest.raises(GeometryError):
        procrustes(P, P, -np.ones(10))
    with pytest.raises(ShapeMismatchError):
        procrustes(P, P[:9])
    with pytest.raises(ShapeMismatchError):
        procrustes(P[:, :2], P[:, :2])
    with pytest.raises(ShapeMismatchError):
        procrustes(P, P, np.ones(9))
    line = np.outer(np.linspace(-1, 1, 10), [0.3, 0.5, 0.8]) + 1.0
    with pytest.raises(DegenerateInputError):
        procrustes(line, line * 2)
    with pytest.raises(DegenerateInputError):
        procrustes(line.astype(np.float32), (line * 2).astype(np.float32))
    with pytest.raises(DegenerateInputError):
        procrustes(np.ones((10, 3)), P)
    with pytest.raises(DegenerateInputError):
        ga_procrustes(np.outer(np.arange(10.0), [0, 1, 0]), np.outer(np.arange(10.0), [0, 2, 0]))
    assert issubclass(DegenerateInputError, ValueError)


def test_ga_procrustes_handles_a_horizontal_line():
    Y = SimY3(0.9, np.array([1.0, -2.0, 0.5]), 1.5)
    line = np.outer(np.linspace(-1, 1, 10), [0.6, 0.0, 0.8])
    np.testing.assert_allclose(ga_procrustes(line, Y.apply(line)).matrix(), Y.matrix(), atol=1e-9)


def test_ga_yaw_equals_the_2d_svd_solution_of_algorithm_2():
    rng = np.random.default_rng(18)
    for _ in range(50):
        P, Q = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
        w = rng.uniform(0, 1, 30)
        xz = [0, 2]
        Pc = (P - np.average(P, 0, w))[:, xz]
        Qc = (Q - np.average(Q, 0, w))[:, xz]
        U, _, Vt = np.linalg.svd((Pc * w[:, None]).T @ Qc)
        R2 = Vt.T @ np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T    # 2-D rotation in (x, z)
        R = ga_procrustes(P, Q, w).to_sim3().R
        np.testing.assert_allclose(R[np.ix_(xz, xz)], R2, atol=1e-12)
