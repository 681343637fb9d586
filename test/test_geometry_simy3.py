"""Sim_y(3) on parameter arrays (``g3t_ros.geometry.simy3``): the group against 4x4 matrices and
the matrix exponential, the between residual against Sim(3)'s log and its Jacobians against
finite differences, one edge against its row of a batch."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from g3t_ros.geometry import ShapeMismatchError, Sim3, simy3, skew


def random_params(rng, count: int, n: int) -> np.ndarray:
    """(count, n) parameters [t, yaw(, log s)], yaws beyond +-pi, the first two at (nearly) zero."""
    p = rng.normal(size=(count, n))
    p[:, 3] = rng.uniform(-4.0, 4.0, count)
    p[0, 3:] = 0.0
    p[1, 3:] = 1e-9
    return p


def edges(rng, count: int, n: int):
    """Poses and measurements; three errors T_i_j^-1 T_i_world T_world_j have yaw and log-scale
    near zero (1e-12, 3e-7, 2e-3: log_factor's series branch and beyond)."""
    p_world_i, p_world_j = random_params(rng, count, n), random_params(rng, count, n)
    p_i_j = 0.5 * random_params(rng, count, n)
    close = slice(count // 2, count // 2 + 3)
    p_i_j[close] = simy3.compose(simy3.inverse(p_world_i[close]), p_world_j[close])
    p_i_j[close, :3] += 0.1
    p_i_j[close, 3:] += np.array([1e-12, 3e-7, 2e-3])[:, None]
    return p_world_i, p_world_j, p_i_j


def algebra_matrix(xi: np.ndarray) -> np.ndarray:
    """4x4 element of sim(3) for a Sim_y(3) tangent vector [rho, theta(, sigma)]."""
    X = np.zeros((4, 4))
    X[:3, :3] = skew([0.0, xi[3], 0.0]) + (xi[4] if len(xi) == 5 else 0.0) * np.eye(3)
    X[:3, 3] = xi[:3]
    return X


@pytest.mark.parametrize("n", [5, 4])
def test_matrix_compose_inverse_and_from_matrix_agree(n):
    rng = np.random.default_rng(1)
    a, b = random_params(rng, 20, n), random_params(rng, 20, n)
    Ta, Tb = simy3.matrix(a), simy3.matrix(b)
    assert Ta.shape == (20, 4, 4)
    np.testing.assert_allclose(simy3.matrix(simy3.compose(a, b)), Ta @ Tb, atol=1e-12)
    np.testing.assert_allclose(simy3.matrix(simy3.inverse(a)), np.linalg.inv(Ta), atol=1e-12)
    np.testing.assert_allclose(simy3.compose(a[3], b), simy3.compose(np.repeat(a[3:4], 20, 0), b), atol=0)
    back = simy3.from_matrix(Ta, with_scale=n == 5)
    not_yaw = [0, 1, 2, 4][: n - 1]
    np.testing.assert_allclose(back[:, not_yaw], a[:, not_yaw], atol=1e-12)
    np.testing.assert_allclose(np.cos(back[:, 3] - a[:, 3]), 1.0, atol=1e-15)  # yaw up to 2 pi
    for k in range(20):  # the same transforms as Sim(3) values
        S = Sim3.from_matrix(Ta[k])
        np.testing.assert_allclose(simy3.matrix(simy3.inverse(a[k])), S.inverse().matrix(), atol=1e-12)


@pytest.mark.parametrize("n", [5, 4])
def test_exp_matches_the_matrix_exponential_and_log_inverts_it(n):
    rng = np.random.default_rng(2)
    xi = rng.normal(size=(30, n))
    xi[:, 3] = rng.uniform(-3.1, 3.1, 30)
    xi[0, 3:], xi[1, 3:] = 0.0, 1e-13
    p = simy3.exp(xi)
    for k in range(30):
        np.testing.assert_allclose(simy3.matrix(p[k]), expm(algebra_matrix(xi[k])), atol=1e-10)
    np.testing.assert_allclose(simy3.log(p), xi, atol=1e-10)
    p[:, 3] += 2 * np.pi  # log wraps yaw
    np.testing.assert_allclose(simy3.log(p), xi, atol=1e-10)


@pytest.mark.parametrize("n", [5, 4])
def test_between_is_the_group_log_of_the_error(n):
    """r = Log(T_i_j^-1 T_world_i^-1 T_world_j), against Sim(3)'s log of the same matrix."""
    rng = np.random.default_rng(3)
    p_world_i, p_world_j, p_i_j = edges(rng, 20, n)
    r, _, _ = simy3.between(p_world_i, p_world_j, p_i_j, jacobians=False)
    Ti, Tj, Z = simy3.matrix(p_world_i), simy3.matrix(p_world_j), simy3.matrix(p_i_j)
    for k in range(20):
        xi = Sim3.from_matrix(np.linalg.inv(Z[k]) @ np.linalg.inv(Ti[k]) @ Tj[k]).log()
        np.testing.assert_allclose(r[k], xi[[0, 1, 2, 4, 6][:n]], atol=1e-10)
    exact = simy3.compose(p_world_i, p_i_j)
    exact[:, 3] += 2 * np.pi
    np.testing.assert_allclose(simy3.between(p_world_i, exact, p_i_j, jacobians=False)[0], 0.0, atol=1e-12)


@pytest.mark.parametrize("n", [5, 4])
def test_between_jacobians_match_finite_differences(n):
    rng = np.random.default_rng(4)
    p_world_i, p_world_j, p_i_j = edges(rng, 30, n)
    r, J_i, J_j = simy3.between(p_world_i, p_world_j, p_i_j)
    assert r.shape == (30, n) and J_i.shape == J_j.shape == (30, n, n)

    def residual(p_i, p_j):
        return simy3.between(p_i, p_j, p_i_j, jacobians=False)[0]

    eps = 1e-6
    for k in range(n):
        d = np.zeros(n)
        d[k] = eps
        numeric_i = (residual(p_world_i + d, p_world_j) - residual(p_world_i - d, p_world_j)) / (2 * eps)
        numeric_j = (residual(p_world_i, p_world_j + d) - residual(p_world_i, p_world_j - d)) / (2 * eps)
        np.testing.assert_allclose(J_i[:, :, k], numeric_i, atol=1e-7)
        np.testing.assert_allclose(J_j[:, :, k], numeric_j, atol=1e-7)


@pytest.mark.parametrize("n", [5, 4])
def test_one_edge_equals_its_row_of_the_batch(n):
    """The single-edge path (Python floats, the GTSAM callback's) and the batch path (numpy)."""
    rng = np.random.default_rng(5)
    p_world_i, p_world_j, p_i_j = edges(rng, 40, n)
    batch = simy3.between(p_world_i, p_world_j, p_i_j)
    for k in range(40):
        one = simy3.between(p_world_i[k], p_world_j[k], p_i_j[k])
        for a, b in zip(one, batch):
            assert a.shape == b.shape[1:]
            np.testing.assert_allclose(a, b[k], rtol=1e-12, atol=1e-12 * np.abs(b[k]).max())


def test_bad_shapes_raise_typed_errors():
    with pytest.raises(ShapeMismatchError):
        simy3.matrix(np.zeros(6))
    with pytest.raises(ShapeMismatchError):
        simy3.from_matrix(np.eye(3))
    with pytest.raises(ShapeMismatchError):
        simy3.between(np.zeros(3), np.zeros(3), np.zeros(3))
