"""Geometric verification of a place candidate: gravity-aware RANSAC on 2-point minimal sets.

Two places in gravity frames differ by Sim_y(3) ``x_a = s rot_y(yaw) x_b + t``: 4 DoF when both are
metric (scale held at 1), 5 otherwise; never a tilt.  Putative matches are mutual-nearest ORB
descriptors at most ``max_hamming`` bits apart (``g3t_ros.features.mutual_nearest``).  Each RANSAC
hypothesis is solved from two of them (``g3t_ros.geometry.minimal``, all hypotheses at once); a
match is an inlier when its 3-D distance after the transform is below ``inlier_rel`` x the spread
of place a's matched points (median distance from their centroid).  Hypotheses are scored
preemptively: all of them on ``PREEMPTIVE_POINTS`` random matches, the best ``PREEMPTIVE_KEEP`` on
every match (a tenth of the work for 750 matches).  The best hypothesis is refit
on its inliers with GA-Procrustes (``g3t_ros.geometry.ga_procrustes``, scale held for metric
places), the inliers taken again and refit once more.  Hypotheses are drawn from a generator
seeded by the caller (the mapper seeds it with the two stamps), so a verification repeats exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.features import mutual_nearest
from g3t_ros.geometry import GeometryError, ga_procrustes
from g3t_ros.geometry.minimal import apply_params, simy3_from_two_points
from g3t_ros.places.config import PlaceMatchConfig
from g3t_ros.places.place import Place
from g3t_ros.places.words import hamming

REFITS = 2
PREEMPTIVE_POINTS, PREEMPTIVE_KEEP = 64, 8


class PlaceRejected(Exception):
    """A candidate that does not verify; ``reason`` is a counter name (few_matches, few_inliers,
    low_inlier_fraction, degenerate)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class PlaceMatch:
    """A verified match: ``T_a_b`` (4, 4) Sim_y(3) from place b's chunk frame into place a's;
    inliers of ``matches`` putative ones; ``rms`` the inliers' residual and ``spread`` the
    threshold's reference, both in place a's units."""

    T_a_b: np.ndarray
    inliers: int
    matches: int
    rms: float
    spread: float


def putative_matches(a: Place, b: Place, max_hamming: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into a, into b) of mutual-nearest descriptors at most ``max_hamming`` bits apart."""
    ia, ib = mutual_nearest(a.desc, b.desc)
    close = hamming(a.desc[ia], b.desc[ib]) <= max_hamming
    return ia[close], ib[close]


def _inliers(params: np.ndarray, src: np.ndarray, dst: np.ndarray, tau: float) -> np.ndarray:
    """(H, M) bool: match m an inlier of hypothesis h (3-D distance below ``tau``)."""
    return np.sum((apply_params(params, src) - dst[None]) ** 2, axis=2) < tau * tau


def verify_places(a: Place, b: Place, config: PlaceMatchConfig, with_scale: bool,
                  rng: np.random.Generator) -> PlaceMatch:
    """Verify that places ``a`` and ``b`` see the same place; raises PlaceRejected otherwise."""
    ia, ib = putative_matches(a, b, config.max_hamming)
    n = ia.size
    if n < config.min_inliers:
        raise PlaceRejected("few_matches", f"{n} putative matches")
    xyz_a = a.xyz_chunk[ia].astype(np.float64)
    xyz_b = b.xyz_chunk[ib].astype(np.float64)
    spread = float(np.median(np.linalg.norm(xyz_a - xyz_a.mean(axis=0), axis=1)))
    if not spread > 0:
        raise PlaceRejected("degenerate", "the matched points coincide")
    tau = config.inlier_rel * spread
    first = rng.integers(0, n, config.ransac_iters)
    second = (first + rng.integers(1, n, config.ransac_iters)) % n  # another match of the same set
    pairs = np.stack([first, second], axis=1)
    params, valid = simy3_from_two_points(xyz_b[pairs], xyz_a[pairs], with_scale)
    if not valid.any():
        raise PlaceRejected("degenerate", "every minimal set lies on a vertical line")
    params = params[valid]
    sample = rng.choice(n, min(n, PREEMPTIVE_POINTS), replace=False)
    best = np.argsort(-_inliers(params, xyz_b[sample], xyz_a[sample], tau).sum(axis=1), kind="stable")
    hits = _inliers(params[best[:PREEMPTIVE_KEEP]], xyz_b, xyz_a, tau)
    inliers = hits[int(np.argmax(hits.sum(axis=1)))]
    T = None
    for _ in range(REFITS):
        if inliers.sum() < 3:
            break
        try:
            T = ga_procrustes(xyz_b[inliers], xyz_a[inliers], scale=None if with_scale else 1.0)
        except GeometryError as err:
            raise PlaceRejected("degenerate", str(err)) from None
        residual = np.linalg.norm(T.apply(xyz_b) - xyz_a, axis=1)
        inliers = residual < tau
    count = int(inliers.sum())
    if T is None or count < config.min_inliers:
        raise PlaceRejected("few_inliers", f"{count} of {n}")
    if count < config.min_inlier_fraction * n:
        raise PlaceRejected("low_inlier_fraction", f"{count} of {n}")
    rms = float(np.sqrt(np.mean(residual[inliers] ** 2)))
    return PlaceMatch(T.matrix(), count, n, rms, spread)
