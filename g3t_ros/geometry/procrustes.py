"""Weighted Procrustes (paper Algorithm 1) and GA-Procrustes (Algorithm 2): ``Q ~ s R P + t``.

Both estimators work from the weighted first and second moments of the point sets
(:class:`Moments`), so the robust aligner can accumulate those in blocks and reuse the same
closed-form solvers.  Scale is the ratio of weighted rms spreads ``rms(Q~) / rms(P~)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from g3t_ros.geometry.errors import (
    DegenerateInputError,
    GeometryError,
    InsufficientPointsError,
    NonFiniteInputError,
    ShapeMismatchError,
)
from g3t_ros.geometry.sim3 import Sim3, SimY3

# Relative size below which the second singular value of the cross-covariance (Sim(3)) or the
# xz-part of it (Sim_y(3)) means the rotation is undetermined (collinear / coincident points).
_DEGENERACY_RTOL = 1e-6


@dataclass(frozen=True)
class Moments:
    """Weighted moments of corresponding points, float64.

    ``weight = sum w``; ``mu_p``, ``mu_q`` weighted centroids; ``ss_p = sum w |p - mu_p|^2``,
    ``ss_q`` likewise; ``H = sum w (p - mu_p)(q - mu_q)^T`` (3, 3).
    """

    weight: float
    mu_p: np.ndarray
    mu_q: np.ndarray
    ss_p: float
    ss_q: float
    H: np.ndarray

    @classmethod
    def from_sums(cls, w_sum, sum_p, sum_q, sum_pp, sum_qq, sum_pq) -> "Moments":
        """From raw weighted sums ``sum w``, ``sum w p``, ``sum w q``, ``sum w|p|^2``, ``sum w|q|^2``,
        ``sum w p q^T`` (take them about points near the centroids to avoid cancellation)."""
        w_sum = float(w_sum)
        if not w_sum > 0.0:
            raise InsufficientPointsError("all weights are zero")
        mu_p = np.asarray(sum_p, np.float64) / w_sum
        mu_q = np.asarray(sum_q, np.float64) / w_sum
        return cls(w_sum, mu_p, mu_q,
                   max(float(sum_pp) - w_sum * float(mu_p @ mu_p), 0.0),
                   max(float(sum_qq) - w_sum * float(mu_q @ mu_q), 0.0),
                   np.asarray(sum_pq, np.float64) - w_sum * np.outer(mu_p, mu_q))

    @classmethod
    def of(cls, P: np.ndarray, Q: np.ndarray, w: np.ndarray | None) -> "Moments":
        """Moments of (N, 3) float arrays with optional (N,) weights (computed in their dtype)."""
        c_p, c_q = P.mean(axis=0), Q.mean(axis=0)
        X, Y = P - c_p, Q - c_q
        if w is None:
            w = np.ones(P.shape[0], dtype=P.dtype)
        m = cls.from_sums(w.sum(dtype=np.float64), w @ X, w @ Y, w @ np.einsum("ij,ij->i", X, X),
                          w @ np.einsum("ij,ij->i", Y, Y), (X * w[:, None]).T @ Y)
        return cls(m.weight, m.mu_p + c_p, m.mu_q + c_q, m.ss_p, m.ss_q, m.H)

    def scale(self) -> float:
        if self.ss_p <= 0.0 or self.ss_q <= 0.0 or self.ss_q < 1e-24 * self.ss_p or self.ss_p < 1e-24 * self.ss_q:
            raise DegenerateInputError("points are coincident: zero spread, scale undetermined")
        return math.sqrt(self.ss_q / self.ss_p)

    def solve_sim3(self) -> Sim3:
        """Algorithm 1: ``H = U S V^T``, ``R = V diag(1, 1, det(V U^T)) U^T``."""
        s = self.scale()
        U, S, Vt = np.linalg.svd(self.H)
        if S[1] <= _DEGENERACY_RTOL * S[0] or not S[0] > 0.0:
            raise DegenerateInputError("points are collinear or coincident: rotation undetermined")
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
        R = Vt.T @ D @ U.T
        return Sim3(R, self.mu_q - s * (R @ self.mu_p), s)

    def solve_simy3(self, scale: float | None = None) -> SimY3:
        """Algorithm 2: the rotation solved in the xz-plane, lifted to a rotation about y.

        The 2x2 Procrustes problem ``max_yaw tr(R_y(yaw) H)`` restricted to the x and z rows and
        columns has the closed form ``yaw = atan2(H_zx - H_xz, H_xx + H_zz)`` (what the 2-D SVD
        with reflection fix returns).  ``scale``: hold the scale at this value (e.g. 1 for metric
        point sets: the 4-DoF problem) instead of the rms ratio; the yaw does not depend on it.
        """
        s = self.scale() if scale is None else float(scale)
        H = self.H
        sin_part, cos_part = H[2, 0] - H[0, 2], H[0, 0] + H[2, 2]
        if math.hypot(sin_part, cos_part) <= _DEGENERACY_RTOL * math.sqrt(self.ss_p * self.ss_q):
            raise DegenerateInputError("points have no spread in the xz-plane: yaw undetermined")
        yaw = math.atan2(sin_part, cos_part)
        T = SimY3(yaw, np.zeros(3), s)
        return SimY3(yaw, self.mu_q - s * (T.R @ self.mu_p), s)


def as_point_array(points, name: str) -> np.ndarray:
    """(N, 3) float32/float64 array (other dtypes -> float64); raises on bad shape or NaN/inf."""
    points = np.asarray(points)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ShapeMismatchError(f"{name} must be (N, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise NonFiniteInputError(f"{name} holds NaN or inf")
    return points


def _validated(P, Q, weights) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    P, Q = as_point_array(P, "P"), as_point_array(Q, "Q")
    if P.shape != Q.shape:
        raise ShapeMismatchError(f"P {P.shape} and Q {Q.shape} differ")
    dtype = np.result_type(P, Q)
    P, Q = P.astype(dtype, copy=False), Q.astype(dtype, copy=False)
    w = None
    if weights is not None:
        w = np.asarray(weights, dtype=dtype)
        if w.shape != (P.shape[0],):
            raise ShapeMismatchError(f"weights must be ({P.shape[0]},), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise NonFiniteInputError("weights hold NaN or inf")
        if np.any(w < 0):
            raise GeometryError("weights must be non-negative")
    n_used = P.shape[0] if w is None else int(np.count_nonzero(w))
    if n_used < 3:
        raise InsufficientPointsError(f"need at least 3 points with positive weight, got {n_used}")
    return P, Q, w


def procrustes(P, Q, weights=None) -> Sim3:
    """Sim(3) ``T`` with ``Q ~ T.apply(P) = s R P + t`` from (N, 3) correspondences (Algorithm 1).

    ``weights`` (N,) non-negative.  Raises :class:`~g3t_ros.geometry.errors.GeometryError`
    subclasses on bad shapes, NaN/inf, fewer than 3 weighted points, or degenerate geometry.
    """
    P, Q, w = _validated(P, Q, weights)
    return Moments.of(P, Q, w).solve_sim3()


def ga_procrustes(P, Q, weights=None, scale: float | None = None) -> SimY3:
    """Gravity-aligned Procrustes (Algorithm 2): ``Q ~ s rot_y(yaw) P + t``, a :class:`SimY3`.

    Both point sets must be expressed in gravity-aligned frames (y along gravity).  Unlike
    :func:`procrustes`, collinear points are fine unless the line is vertical.  ``scale``: hold
    ``s`` at this value (1 for metric point sets, 4 DoF) instead of estimating it.
    """
    P, Q, w = _validated(P, Q, weights)
    return Moments.of(P, Q, w).solve_simy3(scale)
