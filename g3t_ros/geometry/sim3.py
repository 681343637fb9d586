"""Similarity transforms Sim(3) and Sim_y(3) (rotation about the gravity axis y only).

Convention: a transform named ``T_dst_src`` maps points of frame ``src`` to frame ``dst`` as
``x_dst = s * R @ x_src + t``.  Composition ``T_a_c = T_a_b @ T_b_c`` applies ``T_b_c`` first.

Lie algebra coordinates (tangent vectors), both with the exact group exponential:
- Sim(3):   ``xi = [rho (3), omega (3), sigma]`` with ``R = Exp_SO3(omega)``, ``s = e^sigma``,
  ``t = V(omega, sigma) @ rho`` where ``V = int_0^1 e^(sigma u) Exp_SO3(u omega) du``.
- Sim_y(3): ``xi = [rho (3), theta, sigma]``, the Sim(3) coordinates restricted to
  ``omega = (0, theta, 0)``; ``theta`` (yaw) is returned in [-pi, pi].  :class:`SimY3` is the
  value type over :mod:`g3t_ros.geometry.simy3`, which holds the group's math.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import simy3
from g3t_ros.geometry.errors import GeometryError, NonFiniteInputError, ShapeMismatchError
from g3t_ros.geometry.simy3 import exp_factor, rot_y, yaw_of


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _sim3_V(omega: np.ndarray, sigma: float) -> np.ndarray:
    """``V = int_0^1 e^(sigma u) Exp(u omega) du`` in closed form (translation Jacobian of Exp).

    With ``K`` the unit-axis skew matrix and ``I(z) = (e^z - 1) / z`` (:func:`simy3.exp_factor`)
    for ``z = sigma + i theta``: ``V = a0 I + Im(I) K + (a0 - Re(I)) K^2`` where ``a0 = I(sigma)``.
    """
    theta = float(np.linalg.norm(omega))
    a0 = float(exp_factor(sigma))
    if theta < 1e-9:  # first order in omega: int_0^1 e^(sigma u) u du
        a1 = ((sigma - 1.0) * math.exp(sigma) + 1.0) / sigma**2 if abs(sigma) > 1e-4 else 0.5 + sigma / 3.0
        return a0 * np.eye(3) + a1 * skew(omega)
    Iz = complex(exp_factor(complex(sigma, theta)))
    K = skew(omega / theta)
    return a0 * np.eye(3) + Iz.imag * K + (a0 - Iz.real) * (K @ K)


def _as_rotation(R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ShapeMismatchError(f"rotation must be (3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise NonFiniteInputError("rotation holds NaN or inf")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
        raise GeometryError("matrix is not a rotation (R R^T != I or det < 0)")
    return R


def _as_translation(t) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.shape != (3,):
        raise ShapeMismatchError(f"translation must have 3 elements, got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise NonFiniteInputError("translation holds NaN or inf")
    return t


def _as_scale(s) -> float:
    s = float(s)
    if not math.isfinite(s) or s <= 0.0:
        raise GeometryError(f"scale must be finite and positive, got {s}")
    return s


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def _apply(A: np.ndarray, t: np.ndarray, points) -> np.ndarray:
    """``points @ A.T + t`` for (..., 3) points; float32 stays float32, anything else -> float64."""
    points = np.asarray(points)
    if points.shape[-1:] != (3,):
        raise ShapeMismatchError(f"points must be (..., 3), got {points.shape}")
    dtype = np.float32 if points.dtype == np.float32 else np.float64
    out = points.astype(dtype, copy=False) @ A.T.astype(dtype)
    out += t.astype(dtype)
    return out


@dataclass(frozen=True, eq=False)
class Sim3:
    """Similarity ``x_dst = s * R @ x_src + t``: R (3, 3) rotation, t (3,), s > 0 (float64, read-only)."""

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", _readonly(_as_rotation(self.R)))
        object.__setattr__(self, "t", _readonly(_as_translation(self.t)))
        object.__setattr__(self, "s", _as_scale(self.s))

    @classmethod
    def identity(cls) -> "Sim3":
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_matrix(cls, M) -> "Sim3":
        """From a 4x4 matrix ``[[s R, t], [0, 1]]``."""
        M = np.asarray(M, dtype=np.float64)
        if M.shape != (4, 4):
            raise ShapeMismatchError(f"similarity matrix must be (4, 4), got {M.shape}")
        if not np.all(np.isfinite(M)):
            raise NonFiniteInputError("similarity matrix holds NaN or inf")
        sR = M[:3, :3]
        s = float(np.cbrt(np.linalg.det(sR)))
        if s <= 0.0:
            raise GeometryError("upper-left 3x3 block has non-positive determinant")
        return cls(sR / s, M[:3, 3], s)

    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous matrix ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def __matmul__(self, other: "Sim3 | SimY3") -> "Sim3":
        """``(a @ b).apply(x) == a.apply(b.apply(x))``."""
        if isinstance(other, SimY3):
            other = other.to_sim3()
        if not isinstance(other, Sim3):
            return NotImplemented
        return Sim3(self.R @ other.R, self.s * (self.R @ other.t) + self.t, self.s * other.s)

    def inverse(self) -> "Sim3":
        """``T_src_dst`` for ``T_dst_src``."""
        return Sim3(self.R.T, -(self.R.T @ self.t) / self.s, 1.0 / self.s)

    def apply(self, points) -> np.ndarray:
        """Transform (..., 3) points; float32 input gives float32 output."""
        return _apply(self.s * self.R, self.t, points)

    def log(self) -> np.ndarray:
        """(7,) tangent vector ``[rho (3), omega (3), sigma]`` (see module docstring)."""
        omega = Rotation.from_matrix(self.R).as_rotvec()
        sigma = math.log(self.s)
        rho = np.linalg.solve(_sim3_V(omega, sigma), self.t)
        return np.concatenate([rho, omega, [sigma]])

    @classmethod
    def exp(cls, xi) -> "Sim3":
        """Inverse of :meth:`log` for ``xi = [rho (3), omega (3), sigma]``."""
        xi = np.asarray(xi, dtype=np.float64)
        if xi.shape != (7,):
            raise ShapeMismatchError(f"Sim(3) tangent vector must be (7,), got {xi.shape}")
        if not np.all(np.isfinite(xi)):
            raise NonFiniteInputError("tangent vector holds NaN or inf")
        rho, omega, sigma = xi[:3], xi[3:6], float(xi[6])
        return cls(Rotation.from_rotvec(omega).as_matrix(), _sim3_V(omega, sigma) @ rho, math.exp(sigma))

    @property
    def rotation_angle_deg(self) -> float:
        """Rotation angle of R in degrees, [0, 180]."""
        return float(np.degrees(np.linalg.norm(Rotation.from_matrix(self.R).as_rotvec())))

    def __repr__(self) -> str:
        return f"Sim3(R={self.R.tolist()}, t={self.t.tolist()}, s={self.s})"


@dataclass(frozen=True, eq=False)
class SimY3:
    """Gravity-preserving similarity ``x_dst = s * rot_y(yaw) @ x_src + t`` (5 DoF)."""

    yaw: float
    t: np.ndarray
    s: float = 1.0

    def __post_init__(self) -> None:
        yaw = float(self.yaw)
        if not math.isfinite(yaw):
            raise NonFiniteInputError("yaw is NaN or inf")
        object.__setattr__(self, "yaw", yaw)
        object.__setattr__(self, "t", _readonly(_as_translation(self.t)))
        object.__setattr__(self, "s", _as_scale(self.s))

    @classmethod
    def identity(cls) -> "SimY3":
        return cls(0.0, np.zeros(3), 1.0)

    @classmethod
    def nearest(cls, T: Sim3) -> "SimY3":
        """Nearest Sim_y(3): rotation projected to the closest y-rotation, t and s kept."""
        return cls(yaw_of(T.R), T.t, T.s)

    @classmethod
    def from_matrix(cls, M) -> "SimY3":
        """From a 4x4 matrix whose rotation is (nearly) a y-rotation; projected onto Sim_y(3)."""
        return cls.nearest(Sim3.from_matrix(M))

    @classmethod
    def from_params(cls, p) -> "SimY3":
        """From :mod:`~g3t_ros.geometry.simy3` parameters ``[tx, ty, tz, yaw, log s]``."""
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (5,):
            raise ShapeMismatchError(f"Sim_y(3) parameters must be (5,), got {p.shape}")
        return cls(p[3], p[:3], math.exp(p[4]))

    @property
    def params(self) -> np.ndarray:
        """(5,) :mod:`~g3t_ros.geometry.simy3` parameters ``[tx, ty, tz, yaw, log s]``."""
        return np.array([*self.t, self.yaw, math.log(self.s)])

    @property
    def R(self) -> np.ndarray:
        return rot_y(self.yaw)

    def to_sim3(self) -> Sim3:
        return Sim3(self.R, self.t, self.s)

    def matrix(self) -> np.ndarray:
        return simy3.matrix(self.params)

    def __matmul__(self, other: "SimY3 | Sim3") -> "SimY3 | Sim3":
        """Sim_y(3) @ Sim_y(3) -> SimY3; Sim_y(3) @ Sim(3) -> Sim3."""
        if isinstance(other, Sim3):
            return self.to_sim3() @ other
        if not isinstance(other, SimY3):
            return NotImplemented
        return SimY3.from_params(simy3.compose(self.params, other.params))

    def inverse(self) -> "SimY3":
        return SimY3.from_params(simy3.inverse(self.params))

    def apply(self, points) -> np.ndarray:
        """Transform (..., 3) points; float32 input gives float32 output."""
        return _apply(self.s * self.R, self.t, points)

    def log(self) -> np.ndarray:
        """(5,) tangent vector ``[rho (3), theta, sigma]``, theta wrapped to [-pi, pi]."""
        return simy3.log(self.params)

    @classmethod
    def exp(cls, xi) -> "SimY3":
        """Inverse of :meth:`log` for ``xi = [rho (3), theta, sigma]``."""
        xi = np.asarray(xi, dtype=np.float64)
        if xi.shape != (5,):
            raise ShapeMismatchError(f"Sim_y(3) tangent vector must be (5,), got {xi.shape}")
        if not np.all(np.isfinite(xi)):
            raise NonFiniteInputError("tangent vector holds NaN or inf")
        return cls.from_params(simy3.exp(xi))

    @property
    def rotation_angle_deg(self) -> float:
        return abs(math.degrees(math.atan2(math.sin(self.yaw), math.cos(self.yaw))))

    def __repr__(self) -> str:
        return f"SimY3(yaw={self.yaw}, t={self.t.tolist()}, s={self.s})"
