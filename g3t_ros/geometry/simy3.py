"""Sim_y(3), similarities that rotate about the gravity axis y only, on parameter arrays.

Every function takes arrays whose last axis holds one transform and broadcasts over the leading
axes: N transforms are (N, n), a single one is (n,).

- Parameters (the pose graph's values): ``p = [tx, ty, tz, yaw, log s]`` for
  ``T = [[s rot_y(yaw), t], [0, 1]]`` (``x_dst = s rot_y(yaw) x_src + t``); ``n = 4`` drops
  ``log s`` and holds the scale at 1.  Yaw (radians) is not wrapped.  ``p_a_b`` holds ``T_a_b``.
- Tangent vectors: ``xi = [rho (3), theta, sigma]`` (``[rho, theta]`` with the scale held), the
  exponential coordinates of :class:`~g3t_ros.geometry.sim3.Sim3` restricted to
  ``omega = (0, theta, 0)``: ``yaw = theta``, ``s = e^sigma``, ``t = V rho``.

On the xz-plane written as ``w = z + i x``, ``rot_y(yaw)`` is multiplication by ``e^(i yaw)``
and ``V`` by ``(e^a - 1) / a`` with ``a = sigma + i theta``; on y, ``V`` is ``(e^sigma - 1) / sigma``.

:func:`between` runs once per GTSAM factor callback on a single edge, where numpy's per-call cost
on single values would triple the callback: its formula takes the few elementary functions it
needs from ``_MANY`` (numpy, N edges) or ``_ONE`` (Python floats, one edge).
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from g3t_ros.geometry.errors import ShapeMismatchError

_NUDGE = 1e-150  # moves a = 0 off the removable singularities below; no effect where |a| > 1e-134
_DF_SERIES_BELOW = 1e-2  # |a| under which f'(a) is taken from its series (error < 3e-14 either side)


def rot_y(yaw) -> np.ndarray:
    """(..., 3, 3) right-handed rotations by ``yaw`` radians about the y axis."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


def yaw_of(R):
    """Yaw (radians, [-pi, pi]) of the y-rotation nearest to each (..., 3, 3) ``R`` (Frobenius
    norm); ``R`` may carry a positive scale.  Exact for pure y-rotations."""
    R = np.asarray(R, dtype=np.float64)
    return np.arctan2(R[..., 0, 2] - R[..., 2, 0], R[..., 0, 0] + R[..., 2, 2])


def _wrap(angle):
    """Angle in [-pi, pi]: exact inside, ties to even as ``math.remainder``."""
    return angle - 2.0 * np.pi * np.rint(angle / (2.0 * np.pi))


def _expm1_one(a):
    """``e^a - 1`` of a Python float or complex without cancellation near 0 (as ``np.expm1``)."""
    if isinstance(a, complex):
        return complex(math.expm1(a.real) * math.cos(a.imag) - 2.0 * math.sin(0.5 * a.imag) ** 2,
                       math.exp(a.real) * math.sin(a.imag))
    return math.expm1(a)


_MANY = SimpleNamespace(exp=np.exp, cis=lambda a: np.exp(1j * a), expm1=np.expm1, wrap=_wrap, where=np.where)
_ONE = SimpleNamespace(exp=math.exp, cis=lambda a: complex(math.cos(a), math.sin(a)), expm1=_expm1_one,
                       wrap=lambda a: math.remainder(a, math.tau), where=lambda c, a, b: a if c else b)


def exp_factor(a):
    """``(e^a - 1) / a`` for real or complex ``a``: ``V`` on the xz-plane (``a = sigma + i theta``)
    or on y (``a = sigma``); :func:`log` and :func:`between` use its inverse ``f(a)``."""
    a = a + _NUDGE
    return np.expm1(a) / a


def _log_factor(a, xp=_MANY):
    """``f(a) = a / (e^a - 1)`` (the inverse of :func:`exp_factor`) and ``f'(a)``, with ``xp``'s
    elementary functions."""
    nudged = a + _NUDGE
    em1 = xp.expm1(nudged)
    df_series = -0.5 + a / 6.0 - a ** 3 / 180.0
    df = xp.where(abs(a) < _DF_SERIES_BELOW, df_series, (em1 - nudged * (em1 + 1.0)) / (em1 * em1))
    return nudged / em1, df


def _as_params(p) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.shape[-1:] not in ((4,), (5,)):
        raise ShapeMismatchError(f"Sim_y(3) parameters must be (..., 4) or (..., 5), got {p.shape}")
    return p


def _parts(p: np.ndarray):
    """(t on the xz-plane as z + i x, t_y, yaw, log s) of parameters (log s = 0 without scale);
    Python floats for a single transform, arrays over the leading axes otherwise."""
    x, y, z, yaw, *log_s = p.tolist() if p.ndim == 1 else _leading_to_last(p, p.ndim - 1)
    return z + 1j * x, y, yaw, (log_s[0] if log_s else 0.0)


def _leading_to_last(a: np.ndarray, k: int) -> np.ndarray:
    """View of ``a`` with its first k axes moved to the end."""
    return a.transpose(tuple(range(k, a.ndim)) + tuple(range(k)))


def _join(t_w, t_y, yaw, log_s, scaled: bool) -> np.ndarray:
    """Parameters (or tangent vectors) from parts of one common shape."""
    parts = [t_w.imag, t_y, t_w.real, yaw] + ([log_s] if scaled else [])
    return _leading_to_last(np.array(parts), 1)


def from_matrix(T, with_scale: bool = True) -> np.ndarray:
    """(..., n) parameters of the nearest Sim_y(3) to each (..., 4, 4) similarity
    ``[[s R, t], [0, 1]]``: t and s kept, R projected onto the nearest y-rotation."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ShapeMismatchError(f"similarity matrices must be (..., 4, 4), got {T.shape}")
    parts = [T[..., :3, 3], yaw_of(T[..., :3, :3])[..., None]]
    if with_scale:
        parts.append(np.log(np.cbrt(np.linalg.det(T[..., :3, :3])))[..., None])
    return np.concatenate(parts, axis=-1)


def matrix(p) -> np.ndarray:
    """(..., 4, 4) similarity matrices ``[[s rot_y(yaw), t], [0, 1]]`` of parameters."""
    p = _as_params(p)
    scale = np.exp(p[..., 4]) if p.shape[-1] == 5 else np.ones(p.shape[:-1])
    T = np.zeros(p.shape[:-1] + (4, 4))
    T[..., :3, :3] = scale[..., None, None] * rot_y(p[..., 3])
    T[..., :3, 3] = p[..., :3]
    T[..., 3, 3] = 1.0
    return T


def compose(p_a_b, p_b_c) -> np.ndarray:
    """Parameters of ``T_a_c = T_a_b T_b_c`` (yaws add, unwrapped)."""
    p_a_b, p_b_c = _as_params(p_a_b), _as_params(p_b_c)
    w_ab, y_ab, yaw_ab, log_s_ab = _parts(p_a_b)
    w_bc, y_bc, yaw_bc, log_s_bc = _parts(p_b_c)
    s_ab = np.exp(log_s_ab)
    return _join(s_ab * np.exp(1j * yaw_ab) * w_bc + w_ab, s_ab * y_bc + y_ab, yaw_ab + yaw_bc,
                 log_s_ab + log_s_bc, p_a_b.shape[-1] == 5)


def inverse(p_a_b) -> np.ndarray:
    """Parameters of ``T_b_a = T_a_b^-1``."""
    p_a_b = _as_params(p_a_b)
    w, y, yaw, log_s = _parts(p_a_b)
    s_inv = np.exp(-log_s)
    return _join(-s_inv * np.exp(-1j * yaw) * w, -s_inv * y, -yaw, -log_s, p_a_b.shape[-1] == 5)


def exp(xi) -> np.ndarray:
    """Parameters of ``Exp(xi)`` for tangent vectors ``[rho, theta(, sigma)]``."""
    xi = _as_params(xi)
    rho_w, rho_y, theta, sigma = _parts(xi)
    return _join(exp_factor(sigma + 1j * theta) * rho_w, exp_factor(sigma) * rho_y, theta, sigma,
                 xi.shape[-1] == 5)


def log(p) -> np.ndarray:
    """Tangent vectors ``[rho, theta(, sigma)]`` of parameters, theta wrapped to [-pi, pi]."""
    p = _as_params(p)
    w, y, yaw, log_s = _parts(p)
    theta = _wrap(yaw)
    f_w, _ = _log_factor(log_s + 1j * theta)
    f_y, _ = _log_factor(log_s)
    return _join(f_w * w, f_y * y, theta, log_s, p.shape[-1] == 5)


def between(p_world_i, p_world_j, p_i_j, jacobians: bool = True):
    """Between residual ``r = Log(T_i_j^-1 T_world_i^-1 T_world_j)`` and its Jacobians.

    ``p_world_i``, ``p_world_j``: parameters of the two poses; ``p_i_j``: the measured ``T_i_j``;
    all (..., n) with the same n.  Returns ``(r, J_i, J_j)``: r (..., n) a tangent vector
    ``[rho, theta(, sigma)]``, ``J_i = dr / dp_world_i`` and ``J_j = dr / dp_world_j`` (..., n, n)
    (rows in tangent order, columns in parameter order), or ``(r, None, None)``.
    """
    p_world_i, p_world_j, p_i_j = _as_params(p_world_i), _as_params(p_world_j), _as_params(p_i_j)
    n = p_world_i.shape[-1]
    xp = _ONE if p_world_i.ndim == p_world_j.ndim == p_i_j.ndim == 1 else _MANY
    w_i, y_i, yaw_i, log_s_i = _parts(p_world_i)
    w_j, y_j, yaw_j, log_s_j = _parts(p_world_j)
    w_z, y_z, yaw_z, log_s_z = _parts(p_i_j)
    s_i_inv, s_z_inv = xp.exp(-log_s_i), xp.exp(-log_s_z)
    rot_i_inv = s_i_inv * xp.cis(-yaw_i)  # s_i^-1 rot_y(-yaw_i) on the xz-plane
    rot_z_inv = s_z_inv * xp.cis(-yaw_z)
    # translations of T_i_world T_world_j (q) and of the error T_i_j^-1 T_i_world T_world_j (e)
    q_w, q_y = rot_i_inv * (w_j - w_i), s_i_inv * (y_j - y_i)
    e_w, e_y = rot_z_inv * (q_w - w_z), s_z_inv * (q_y - y_z)
    theta = xp.wrap(yaw_j - yaw_i - yaw_z)
    sigma = log_s_j - log_s_i - log_s_z
    zero = 0.0 * theta  # constants of the edges' common shape, for the Jacobians' entries
    one = zero + 1.0
    f_w, df_w = _log_factor(sigma + 1j * theta, xp)
    f_y, df_y = _log_factor(sigma, xp) if n == 5 else (one, zero)
    r = _join(f_w * e_w, f_y * e_y, theta, sigma, n == 5)
    if not jacobians:
        return r, None, None
    m = rot_z_inv * rot_i_inv * f_w  # d rho_w / d w_j; on (x, z) the 2x2 [[Re m, Im m], [-Im m, Re m]]
    m_y = s_z_inv * s_i_inv * f_y
    d_theta, d_sigma = 1j * e_w * df_w, e_w * df_w  # d rho_w / d theta and / d sigma through f
    d_yaw_i = -1j * rot_z_inv * q_w * f_w - d_theta
    d_log_s_i = -rot_z_inv * q_w * f_w - d_sigma
    d_y_sigma = e_y * df_y
    d_y_log_s_i = -s_z_inv * q_y * f_y - d_y_sigma
    J_i = [[-m.real, zero, -m.imag, d_yaw_i.imag, d_log_s_i.imag],
           [zero, -m_y, zero, zero, d_y_log_s_i],
           [m.imag, zero, -m.real, d_yaw_i.real, d_log_s_i.real],
           [zero, zero, zero, -one, zero],
           [zero, zero, zero, zero, -one]]
    J_j = [[m.real, zero, m.imag, d_theta.imag, d_sigma.imag],
           [zero, m_y, zero, zero, d_y_sigma],
           [-m.imag, zero, m.real, d_theta.real, d_sigma.real],
           [zero, zero, zero, one, zero],
           [zero, zero, zero, zero, one]]
    return (r, _leading_to_last(np.array([row[:n] for row in J_i[:n]]), 2),
            _leading_to_last(np.array([row[:n] for row in J_j[:n]]), 2))
