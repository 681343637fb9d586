"""Robust alignment of two pointmap sets of the same frames (VGGT-Long's chunk alignment).

``align_pointmaps`` estimates ``T_dst_src`` with ``dst ~ T_dst_src.apply(src)`` pixel to pixel:

1. valid pixels: all coordinates and both confidences finite, and both confidences above
   ``conf_rel_threshold * min(median conf of src, median conf of dst)`` (medians of the positive
   finite confidences, from a sample of at most 2**16 values in evenly spaced runs of 32 pixels);
2. base weights ``sqrt(c_src * c_dst)``;
3. weighted Procrustes (Sim(3), Algorithm 1) or GA-Procrustes (Sim_y(3), Algorithm 2), then IRLS
   with Huber weights ``min(1, delta / |residual|)`` until the update is below the tolerances
   (or ``max_iters`` reweightings).  Large inputs run the IRLS first on a subset of about
   ``coarse_points`` pixels (evenly spaced runs of 32) and then continue on all pixels (up to
   ``max_iters`` more), so the estimate is always finished on all valid points;
4. ``refit_inliers`` (default on): a last closed-form fit with the base weights of the Huber
   inliers (residual <= delta) of the final reweighting.  Huber IRLS only down-weights gross
   outliers, and their spread still biases the rms-ratio scale (about 5e-3 relative at 5 % outliers
   of 1 m, see ``g3t bench align --no-refit``); ``refit_inliers=False`` is VGGT-Long's IRLS.

The work is float32, in one thread, over cache-sized blocks of ``_BLOCK`` pixels read straight
from the inputs (no full-size copies, one work buffer for the whole call): a block is
z = [src - c_src; dst - c_dst; 1] (7, b), so one (3, 7) matrix product gives the residuals and one
(4, b) x (b, 4) product most weighted moments (accumulated in float64 about the centre c near the
data; ``sum w |dst - c_dst|^2`` follows from the weighted squared residuals).  The validity of the
coordinates is tested through the squared residual (finite exactly where they are), and invalid
columns are zeroed.  Huber weights equal the base weights on inliers, so a reweighting pass sums
the inliers with the base weights and adds the few outlier columns with their Huber weights; the
inlier sums are then also the refit's.  (Splitting the blocks over threads was measured no faster:
the GIL is held between the ~25 numpy calls of a block.)
"""
from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from g3t_ros.geometry.errors import DegenerateInputError, GeometryError, InsufficientPointsError, ShapeMismatchError
from g3t_ros.geometry.procrustes import Moments
from g3t_ros.geometry.sim3 import Sim3, SimY3

_BLOCK = 16384               # pixels per block: its work arrays (about 1.1 MiB) and inputs stay in L2
_MEDIAN_SAMPLES = 1 << 16    # confidences sampled for each median
_CENTRE_SAMPLES = 4096       # points sampled for the centre of the moments
_RUN = 32                    # consecutive pixels per run of a sample (keeps its gathers cache friendly)
_MIN_COARSE = 1000           # below this many valid subset pixels the coarse stage is skipped


@dataclass(frozen=True)
class AlignmentDiagnostics:
    """Summary of one alignment.

    n_points: valid pixels; inlier_fraction: share of them with residual <= huber_delta at the
    last reweighting; residual_rms: rms residual (dst units) of the returned transform, weighted by
    the weights that produced it; iterations: Huber reweightings (coarse and full); converged: the
    IRLS update on all points was below the tolerances.
    """

    n_points: int
    inlier_fraction: float
    residual_rms: float
    iterations: int
    converged: bool


@dataclass(frozen=True, eq=False)
class AlignmentResult:
    """``T_dst_src`` as a Sim3 (in simy3 mode its rotation is exactly a y-rotation and
    ``T_dst_src_y`` holds the same transform as a SimY3, else None) and diagnostics."""

    T_dst_src: Sim3
    diagnostics: AlignmentDiagnostics
    T_dst_src_y: SimY3 | None = None


class _Scratch:
    """Work arrays for blocks of up to ``n`` pixels, reused block after block."""

    def __init__(self, n: int):
        self.z = np.empty((7, n), np.float32)      # [src - c_src; dst - c_dst; 1]
        self.z[6] = 1.0
        self.zw = np.empty((4, n), np.float32)     # residuals, then [w (src - c_src); w] (row 3: the weights)
        self.f = np.empty((2, n), np.float32)      # squared residuals, temp
        self.b = np.empty((3, n), bool)            # confidence test, inliers, temp


# Blocks are (z, w0, ok): z (7, b) float32 = [src - c_src; dst - c_dst; 1], w0 (b,) float32 base
# weights, ok (b,) bool the confidence test (both confidences above the threshold, base weight
# finite) of raw pixels whose coordinates are still to be tested (z and w0 are then scratch arrays
# that _sums may overwrite), or None for compacted valid pixels.
Block = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]


class _Pixels:
    """Flat float32 views of the inputs, the validity threshold and a centre near the data."""

    def __init__(self, src_points, src_conf, dst_points, dst_conf, conf_rel_threshold: float):
        self.P, self.c_p = _flatten(src_points, src_conf, "src")
        self.Q, self.c_q = _flatten(dst_points, dst_conf, "dst")
        if self.P.shape != self.Q.shape:
            raise ShapeMismatchError(f"src points {np.shape(src_points)} and dst points "
                                     f"{np.shape(dst_points)} differ")
        self.size = self.P.shape[0]
        if self.size == 0:
            raise InsufficientPointsError("no pixels")
        sample = _sample_runs(self.size, _MEDIAN_SAMPLES)
        medians = [_median_positive(_rows(c, sample)) for c in (self.c_p, self.c_q) if c is not None]
        self.threshold = np.float32(conf_rel_threshold * min(medians) if medians else 0.0)
        sample = _sample_runs(self.size, _CENTRE_SAMPLES)
        self.centre = (_finite_mean(_rows(self.P, sample)), _finite_mean(_rows(self.Q, sample)))
        self.centre6 = np.concatenate(self.centre)[:, None]

    def select(self, sl, scratch: _Scratch) -> Block:
        """The raw block of pixels ``sl`` (a slice or indices) in ``scratch`` (``ok`` all True
        without confidences)."""
        p, q = _rows(self.P, sl), _rows(self.Q, sl)
        n = p.shape[0]
        z, w0, ok = scratch.z[:, :n], scratch.zw[3, :n], scratch.b[0, :n]
        for rows, points in ((z[:3], p), (z[3:6], q)):
            if cv2.transpose(points, dst=rows) is not rows:     # written in place, or a new array
                raise GeometryError("cv2.transpose did not write into the block")
        np.subtract(z[:6], self.centre6, out=z[:6])
        confs = [_rows(c, sl) for c in (self.c_p, self.c_q) if c is not None]
        if not confs:
            w0.fill(1.0)
            ok.fill(True)
            return z, w0, ok
        if len(confs) == 2:                     # sqrt(c_src * c_dst), a missing confidence counts as 1
            np.multiply(*confs, out=w0)
            low = np.minimum(*confs, out=scratch.f[1, :n])
        else:
            low = confs[0]
            np.copyto(w0, low)
        np.sqrt(w0, out=w0)
        ok = np.greater(low, self.threshold, out=ok)
        ok &= np.isfinite(w0, out=scratch.b[1, :n])
        return z, w0, ok


def _sample_runs(size: int, count: int) -> slice | np.ndarray:
    """About ``count`` of ``size`` pixel indices: evenly spaced runs of ``_RUN`` consecutive pixels
    (all pixels when ``count`` is not below ``size``)."""
    if count >= size:
        return slice(None)
    run = max(1, min(_RUN, count))
    starts = np.linspace(0, size - run, max(1, count // run)).astype(np.intp)
    return (starts[:, None] + np.arange(run)).reshape(-1)


def _rows(a: np.ndarray, sl) -> np.ndarray:
    """``a[sl]`` along the first axis: a view for a slice, a gathered copy for indices."""
    return a[sl] if isinstance(sl, slice) else np.take(a, sl, axis=0)


def _flatten(points, conf, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    points = np.asarray(points)
    if points.ndim < 2 or points.shape[-1] != 3:
        raise ShapeMismatchError(f"{name} points must be (..., 3), got {points.shape}")
    if conf is not None:
        conf = np.asarray(conf)
        if conf.shape != points.shape[:-1]:
            raise ShapeMismatchError(f"{name} conf {conf.shape} does not match points {points.shape}")
        conf = conf.reshape(-1).astype(np.float32, copy=False)
    return np.ascontiguousarray(points.reshape(-1, 3), dtype=np.float32), conf


def _finite_mean(points: np.ndarray) -> np.ndarray:
    points = points[np.all(np.isfinite(points), axis=1)]
    return points.mean(0, dtype=np.float64).astype(np.float32) if points.size else np.zeros(3, np.float32)


def _median_positive(sample: np.ndarray) -> float:
    sample = sample[(sample > 0) & (sample < np.inf)]
    if sample.size == 0:
        raise InsufficientPointsError("no positive finite confidence")
    k = sample.size // 2
    return float(np.partition(sample, k)[k])


class _CompactLevel:
    """The valid pixels among a selection (a slice or indices), compacted block by block."""

    def __init__(self, pixels: _Pixels, sl, scratch: _Scratch):
        rows = range(*sl.indices(pixels.size)) if isinstance(sl, slice) else sl
        self._blocks: list[tuple[np.ndarray, np.ndarray]] = []
        for s in range(0, len(rows), _BLOCK):
            part = rows[s:s + _BLOCK]
            z, w0, ok = pixels.select(slice(part.start, part.stop, part.step) if isinstance(part, range) else part,
                                      scratch)
            probe = np.add.reduce(z[:6], axis=0, out=scratch.f[1, :w0.size])   # finite where the coordinates are
            valid = np.isfinite(probe, out=scratch.b[2, :w0.size])
            valid &= ok
            if valid.any():
                self._blocks.append((np.compress(valid, z, axis=1), w0[valid]))
        self.size = sum(w0.size for _, w0 in self._blocks)

    def blocks(self, scratch: _Scratch) -> Iterator[Block]:
        for z, w0 in self._blocks:
            yield z, w0, None


class _StreamLevel:
    """All pixels, read block by block from the inputs into scratch arrays."""

    def __init__(self, pixels: _Pixels):
        self.pixels, self.size = pixels, pixels.size

    def blocks(self, scratch: _Scratch) -> Iterator[Block]:
        for s in range(0, self.size, _BLOCK):
            yield self.pixels.select(slice(s, s + _BLOCK), scratch)


@dataclass
class _Pass:
    """One pass: moments with the Huber weights and with the base weights of the Huber inliers
    (residual <= delta; None before the first reweighting), valid points and inliers counted."""

    huber: Moments
    inliers: Moments | None
    n_points: int
    n_inliers: int


@dataclass
class _Sums:
    """Weighted sums about the centre, float64: ``G = sum w [x; 1] [y; 1]^T`` (4, 4) of the centred
    src and dst points x, y, and ``xx = sum w |x|^2``, ``yy = sum w |y|^2``."""

    G: np.ndarray
    xx: float
    yy: float

    @classmethod
    def of_outer(cls, S: np.ndarray) -> "_Sums":
        """From ``S = sum w z z^T`` (7, 7) of z = [x; y; 1]."""
        return cls(S[np.ix_([0, 1, 2, 6], [3, 4, 5, 6])], float(np.trace(S[:3, :3])), float(np.trace(S[3:6, 3:6])))

    def __add__(self, other: "_Sums") -> "_Sums":
        return _Sums(self.G + other.G, self.xx + other.xx, self.yy + other.yy)

    def moments(self, centre) -> Moments | None:
        G = self.G
        if not G[3, 3] > 0:
            return None
        m = Moments.from_sums(G[3, 3], G[:3, 3], G[3, :3], self.xx, self.yy, G[:3, :3])
        return Moments(m.weight, m.mu_p + centre[0], m.mu_q + centre[1], m.ss_p, m.ss_q, m.H)


@np.errstate(invalid="ignore", over="ignore")     # raw non-finite pixels, rejected by the validity test
def _sums(level, residual_map: np.ndarray, delta: float, scratch: _Scratch) -> tuple[_Sums, _Sums, int, int]:
    """Accumulate over the blocks of ``level`` with the residuals ``r = residual_map z``: the inlier
    sums (base weights of the valid pixels with |r| <= delta) and the outlier sums (Huber weights
    w0 delta / |r|), with the valid and inlier counts.

    Huber weights are w0 on inliers and w0 delta / |r| on outliers, so the Huber sums are the two
    added, and the outlier sums only need the (few) other columns, gathered first; zeroing their
    weights then leaves the inlier weights.  Raw blocks are tested for validity among those columns,
    with the squared residual as probe (finite exactly where the coordinates are), and their invalid
    columns zeroed.  The inlier sums come from one (4, b) x (b, 4) product, ``xx`` from a dot
    product and ``yy`` from ``sum w |r|^2``: with ``residual_map = [-A | I | -t]`` and A = s R
    (s^2 = |A|_F^2 / 3), ``|y|^2 = |r|^2 + 2 y.(A x) + 2 y.t - s^2 |x|^2 - 2 t.(A x) - |t|^2``.
    """
    G, xx, rr = np.zeros((4, 4)), 0.0, 0.0
    S_out = np.zeros((7, 7))
    n_points = n_inliers = 0
    d2, delta32 = np.float32(delta * delta), np.float32(delta)
    for z, w0, ok in level.blocks(scratch):
        n = w0.size
        zw, r2, w = scratch.zw[:, :n], scratch.f[0, :n], scratch.zw[3, :n]
        if ok is None:                          # compacted pixels: weights into scratch (zeroed below)
            np.copyto(w, w0)
        r = np.matmul(residual_map, z, out=zw[:3])
        np.add.reduce(np.square(r, out=r), axis=0, out=r2)
        inliers = np.less_equal(r2, d2, out=scratch.b[1, :n])      # False where r2 is NaN
        if ok is not None:
            inliers &= ok
        rest = np.flatnonzero(np.logical_not(inliers, out=scratch.b[2, :n]))    # outliers and invalid
        n_valid = n
        if rest.size:
            r2_rest = r2[rest]
            outliers = rest
            if ok is not None:
                valid = np.isfinite(r2_rest)
                valid &= ok[rest]
                if not valid.all():
                    invalid = rest[~valid]
                    z[:6, invalid] = 0          # non-finite coordinates would spoil the products
                    r2[invalid] = 0
                    n_valid -= invalid.size
                    outliers, r2_rest = rest[valid], r2_rest[valid]
            if outliers.size:
                z_out = np.take(z, outliers, axis=1)
                S_out += (z_out * (w[outliers] * (delta32 / np.sqrt(r2_rest)))) @ z_out.T
            w[rest] = 0                         # now the base weights of the inliers
        n_points += n_valid
        n_inliers += n - rest.size
        rr += float(np.dot(w, r2))
        np.multiply(z[:3], w, out=zw[:3])
        G += zw @ z[3:7].T
        xx += float(np.vdot(zw[:3], z[:3]))
    A, t = -residual_map[:, :3].astype(np.float64), -residual_map[:, 6].astype(np.float64)
    yy = (rr + 2.0 * float(np.sum(A * G[:3, :3].T)) + 2.0 * float(t @ G[3, :3]) - float(np.sum(A * A)) / 3.0 * xx
          - 2.0 * float(t @ (A @ G[:3, 3])) - float(t @ t) * G[3, 3])
    return _Sums(G, xx, yy), _Sums.of_outer(S_out), n_points, n_inliers


def _pass(level, centre, T: Sim3 | None, delta: float, scratch: _Scratch) -> _Pass:
    """Reweight at ``T`` (None: base weights only) and accumulate the weighted moments."""
    if T is None:                               # r = y: all points are inliers, yy = sum w |r|^2
        residual_map, delta = np.hstack([np.zeros((3, 3)), np.eye(3), np.zeros((3, 1))]), math.inf
    else:
        # r = y - (s R x + t_c) = [-s R | I | -t_c] z in the centred coordinates
        t_c = T.t + T.s * (T.R @ centre[0]) - centre[1]
        residual_map = np.hstack([-T.s * T.R, np.eye(3), -t_c[:, None]])
    inliers, outliers, n_points, n_inliers = _sums(level, residual_map.astype(np.float32), delta, scratch)
    if n_points == 0:
        raise InsufficientPointsError("no valid pixel")
    huber = (inliers + outliers).moments(centre)
    if huber is None:
        raise InsufficientPointsError("all weights are zero")
    if T is None:
        return _Pass(huber, None, n_points, n_points)
    return _Pass(huber, inliers.moments(centre), n_points, n_inliers)


def _weighted_rms(m: Moments, T: Sim3) -> float:
    """sqrt(sum w |q - T p|^2 / sum w) from the moments (exact for any T)."""
    sR = T.s * T.R
    offset = m.mu_q - sR @ m.mu_p - T.t
    sq = m.ss_q - 2.0 * float(np.sum(sR * m.H.T)) + T.s ** 2 * m.ss_p + m.weight * float(offset @ offset)
    return math.sqrt(max(sq, 0.0) / m.weight)


def _update_small(T_old: Sim3, T_new: Sim3, rot_tol_deg: float, trans_tol: float, scale_tol: float) -> bool:
    cos_angle = 0.5 * (float(np.sum(T_old.R * T_new.R)) - 1.0)
    angle_deg = math.degrees(math.acos(min(1.0, max(-1.0, cos_angle))))
    return (angle_deg < rot_tol_deg and float(np.linalg.norm(T_new.t - T_old.t)) < trans_tol
            and abs(T_new.s / T_old.s - 1.0) < scale_tol)


def align_pointmaps(src_points, src_conf, dst_points, dst_conf, mode: Literal["sim3", "simy3"] = "sim3", *,
                    conf_rel_threshold: float = 0.1, huber_delta: float = 0.1, max_iters: int = 5,
                    rot_tol_deg: float = 0.1, trans_tol: float = 1e-3, scale_tol: float = 1e-4,
                    min_points: int = 3, coarse_points: int | None = 50_000,
                    refit_inliers: bool = True) -> AlignmentResult:
    """Robust ``T_dst_src`` between pointmaps of the same pixels (see the module docstring).

    src_points, dst_points: (..., 3), e.g. (N, H, W, 3) or (M, 3); src_conf, dst_conf: (...)
    confidences (0 or NaN = invalid; None = all 1).  mode "simy3" needs both sets in gravity frames
    (y along gravity).  Convergence: rotation update < rot_tol_deg, translation update < trans_tol
    times the rms spread of the dst points, relative scale update < scale_tol.  Raises
    ShapeMismatchError, InsufficientPointsError (fewer than max(3, min_points) valid pixels) or
    DegenerateInputError (collinear or coincident points).
    """
    if mode not in ("sim3", "simy3"):
        raise GeometryError(f"mode must be 'sim3' or 'simy3', got {mode!r}")
    pixels = _Pixels(src_points, src_conf, dst_points, dst_conf, conf_rel_threshold)
    centre = tuple(c.astype(np.float64) for c in pixels.centre)
    need = max(3, min_points)
    scratch = _Scratch(min(_BLOCK, pixels.size))

    def solve(m: Moments) -> Sim3:
        return m.solve_sim3() if mode == "sim3" else m.solve_simy3().to_sim3()  # exact y-rotation

    levels: list = []
    if coarse_points and pixels.size > 2 * coarse_points:
        subset = _CompactLevel(pixels, _sample_runs(pixels.size, coarse_points), scratch)
        if subset.size >= max(_MIN_COARSE, need):
            levels = [subset, _StreamLevel(pixels)]
    if not levels:
        levels = [_CompactLevel(pixels, slice(None), scratch)]
        if levels[0].size < need:
            raise InsufficientPointsError(f"{levels[0].size} valid pixels, need at least {need}")

    current = _pass(levels[0], centre, None, huber_delta, scratch)
    T = solve(current.huber)
    iterations, converged = 0, False
    for level in levels:
        trans_tol_abs = trans_tol * math.sqrt(current.huber.ss_q / current.huber.weight)
        converged = False
        for _ in range(max(1, max_iters)):
            current = _pass(level, centre, T, huber_delta, scratch)
            T_new = solve(current.huber)
            iterations += 1
            converged = _update_small(T, T_new, rot_tol_deg, trans_tol_abs, scale_tol)
            T = T_new
            if converged:
                break
    if current.n_points < need:
        raise InsufficientPointsError(f"{current.n_points} valid pixels, need at least {need}")
    used = current.huber
    if refit_inliers and current.inliers is not None and current.n_inliers >= need:
        try:
            T, used = solve(current.inliers), current.inliers
        except DegenerateInputError:
            pass                      # degenerate inlier set: keep the Huber estimate
    diagnostics = AlignmentDiagnostics(current.n_points, current.n_inliers / current.n_points,
                                       _weighted_rms(used, T), iterations, converged)
    return AlignmentResult(T, diagnostics, SimY3.nearest(T) if mode == "simy3" else None)
