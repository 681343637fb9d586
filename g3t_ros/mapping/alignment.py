"""Aligning a new chunk to a stored chunk through the frames they share, with rejection.

The pointmaps of the shared frames (same pixels, matched by source stamp) give
``T_old_new`` (new chunk frame -> old chunk frame) by Procrustes IRLS (``"sim3"``) or
GA-Procrustes IRLS (``"simy3"``, gravity chunks).  Given the shared cameras' centres in both
chunks, the translation is then re-solved (for the points' rotation and scale) to map the
centroid of those centres rather than of the points: two gravity estimates that disagree by a
small tilt cannot be reconciled by a rotation about y, and the points' fit then pivots the
residual tilt about the scene centroid, shifting the cameras by tilt x scene depth (1 deg at 2 m
is 3.5 cm); pivoting about the cameras keeps the chunk poses (the trajectory) consistent and
leaves that residual on the far points.  An alignment is rejected, with a reason, when
it has too few points, too small an inlier fraction, or a residual too large against the spread
of the points.  Its noise model follows from the diagnostics (see ``edge_sigmas``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from g3t_ros.geometry import GeometryError, align_pointmaps


@dataclass(frozen=True)
class AlignmentLimits:
    """Rejection thresholds and IRLS options (units of the old chunk's frame)."""

    min_points: int = 200
    min_inlier_fraction: float = 0.3
    max_residual_rel: float = 0.1      # residual rms / rms spread of the old chunk's points
    conf_rel_threshold: float = 0.1
    huber_delta: float = 0.1


@dataclass(frozen=True)
class ChunkAlignment:
    """An accepted alignment: ``T_old_new`` (4, 4) similarity and its diagnostics."""

    T_old_new: np.ndarray
    n_points: int
    inlier_fraction: float
    residual_rms: float
    spread: float
    converged: bool

    def diagnostics(self) -> dict:
        return {"n_points": self.n_points, "inlier_fraction": self.inlier_fraction,
                "residual_rms": self.residual_rms, "spread": self.spread, "converged": self.converged}


class AlignmentRejected(Exception):
    """An alignment that failed or whose diagnostics are bad; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def align_shared_frames(new_points, new_conf, old_points, old_conf, mode: str, limits: AlignmentLimits,
                        new_centres=None, old_centres=None) -> ChunkAlignment:
    """Align the new chunk's pointmaps of the shared frames onto the old chunk's (same frames,
    same pixels); raise AlignmentRejected with the reason.

    ``new_centres`` / ``old_centres`` (K, 3): the centres of the cameras both chunks hold, in
    each chunk's frame; when given, the translation maps their centroid (see the module
    docstring).  The diagnostics are those of the points' fit."""
    try:
        result = align_pointmaps(new_points, new_conf, old_points, old_conf, mode=mode,
                                 conf_rel_threshold=limits.conf_rel_threshold,
                                 huber_delta=limits.huber_delta, min_points=limits.min_points)
    except GeometryError as err:
        raise AlignmentRejected(f"alignment failed: {err}") from err
    d = result.diagnostics
    valid = (old_conf > 0) & np.all(np.isfinite(old_points), axis=-1)
    pts = old_points[valid].astype(np.float64)
    spread = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))) if len(pts) else 0.0
    if d.n_points < limits.min_points:
        raise AlignmentRejected(f"too few points ({d.n_points} < {limits.min_points})")
    if d.inlier_fraction < limits.min_inlier_fraction:
        raise AlignmentRejected(f"inlier fraction {d.inlier_fraction:.2f} < {limits.min_inlier_fraction}")
    if not spread > 0 or d.residual_rms > limits.max_residual_rel * spread:
        raise AlignmentRejected(f"residual rms {d.residual_rms:.4g} > {limits.max_residual_rel} x spread {spread:.4g}")
    T_old_new = result.T_dst_src.matrix()
    if new_centres is not None:
        sR = T_old_new[:3, :3]
        T_old_new[:3, 3] = np.mean(old_centres, axis=0) - sR @ np.mean(new_centres, axis=0)
    return ChunkAlignment(T_old_new, int(d.n_points), float(d.inlier_fraction),
                          float(d.residual_rms), spread, bool(d.converged))


def edge_sigmas(alignment: ChunkAlignment, group: str, fix_scale: bool, floor: float = 1e-3,
                reference_points: int = 1000) -> np.ndarray:
    """Per-DoF sigmas of an edge, in the graph's tangent order.

    Translation sigma = max(residual rms, floor x spread), inflated by sqrt(reference_points / n)
    when fewer points than ``reference_points`` support it (pixel errors are strongly
    correlated, so more points do not shrink it further); rotation and log-scale sigmas are the
    translation sigma over the spread (radians, log units).
    """
    a = alignment
    sigma_t = max(a.residual_rms, floor * a.spread) * math.sqrt(max(1.0, reference_points / max(a.n_points, 1)))
    sigma_r = sigma_t / a.spread
    if group == "simy3":
        sig = [sigma_t] * 3 + [sigma_r] + ([] if fix_scale else [sigma_r])
    else:
        sig = [sigma_r] * 3 + [sigma_t] * 3 + ([] if fix_scale else [sigma_r])
    return np.array(sig)
