"""Camera-to-gravity rotation by Procrustes-RANSAC between G3T and VGGT pointmaps of the same
images (the paper's supplementary).

G3T's pointmaps live in the first image's gravity frame G1, VGGT's in its camera frame C1; both
frames share the first camera centre as origin, so X^G1 ~ s R X^C1 with R = R_grav_cam of the
first camera.  Steps, as the paper describes them:
  1. joint confidence psi = log(conf_G3T) * log(conf_VGGT); keep the top 50 % of pixels;
  2. normalise each point set by its own scale = median distance of its points to their
     (coordinate-wise) median;
  3. RANSAC, 5,000 iterations: draw 50,000 distinct correspondences, solve rotation
     and scale between the vectors without translation (Procrustes, Algorithm 1 without
     centring); a correspondence is an inlier when ||q - s R p|| < 0.05;
  4. keep the rotation with most inliers (the scale is discarded).
To run in seconds on a CPU, hypotheses are ranked on a fixed random subset of at most
``eval_points`` correspondences (all of them when there are fewer); the reported inlier count of
the winner is over all kept correspondences.  With fewer than 100,000 kept correspondences a
sample holds half of them (so that hypotheses still differ).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


class GravityProcrustesError(ValueError):
    """Inputs that cannot give a rotation (mismatched shapes, too few valid points)."""


@dataclass
class GravityProcrustesResult:
    R_grav_cam: np.ndarray      # (3, 3): X^G1 ~ s R X^C1
    scale: float                # of the winning hypothesis (normalised units; informative only)
    inliers: int                # over all kept correspondences
    inlier_fraction: float
    points_used: int            # correspondences after the confidence filter
    iterations: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["R_grav_cam"] = self.R_grav_cam.tolist()
        return d


def _flatten(points, conf, name):
    points = np.asarray(points, dtype=np.float64)
    if points.ndim < 1 or points.shape[-1] != 3:
        raise GravityProcrustesError(f"{name} points must end in 3 coordinates, got {points.shape}")
    P = points.reshape(-1, 3)
    c = np.asarray(conf, dtype=np.float64).reshape(-1)
    if c.shape[0] != P.shape[0]:
        raise GravityProcrustesError(f"{name}: {P.shape[0]} points but {c.shape[0]} confidences")
    return P, c


def _normalise(X: np.ndarray) -> np.ndarray:
    scale = float(np.median(np.linalg.norm(X - np.median(X, axis=0), axis=1)))
    if not scale > 0:
        raise GravityProcrustesError("degenerate pointmap: zero median spread")
    return X / scale


def _rotations(H, torch):
    """Batched Procrustes rotation R = V U^T (reflection fixed) from H = P^T Q (B, 3, 3)."""
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    M = V @ U.transpose(1, 2)
    d = torch.sign((torch.linalg.cross(M[:, 0], M[:, 1]) * M[:, 2]).sum(-1))  # det(M)
    D = torch.diag_embed(torch.stack((torch.ones_like(d), torch.ones_like(d), d), dim=1))
    return V @ D @ U.transpose(1, 2)


def _sample_sums(moments, iterations: int, samples: int, batch: int, gen, torch, round_size: int = 1000):
    """Yield (b, 11) float64 sums of the per-correspondence moments over random samples of
    ``samples`` distinct correspondences, ``iterations`` in all.

    Each sample is a window of consecutive correspondences in a random circular order (a fresh
    order every ``round_size`` iterations), summed in O(1) from prefix sums: any window of a
    uniformly random order is a uniformly random subset, so every hypothesis sees exactly the
    sample the description asks for, at a fraction of the cost of gathering 50,000 rows.
    """
    m = moments.shape[0]
    for start in range(0, iterations, round_size):
        order = torch.randperm(m, generator=gen)
        ordered = moments.index_select(0, order).double()
        prefix = torch.cat((torch.zeros(1, ordered.shape[1], dtype=torch.float64),
                            torch.cumsum(torch.cat((ordered, ordered[:samples])), 0)))
        todo = min(round_size, iterations - start)
        for b0 in range(0, todo, batch):
            offset = torch.randint(m, (min(batch, todo - b0),), generator=gen)
            yield prefix[offset + samples] - prefix[offset]


def camera_to_gravity_procrustes(points_gravity, conf_gravity, points_camera, conf_camera, *,
                                 iterations: int = 5000, samples: int = 50_000, threshold: float = 0.05,
                                 keep_fraction: float = 0.5, eval_points: int = 20_000, batch: int = 50,
                                 seed: int = 0) -> GravityProcrustesResult:
    """R_grav_cam of the first camera from G3T (gravity-frame) and VGGT (camera-frame) pointmaps
    of the same pixels, any shape (..., 3) with confidences (...)."""
    import torch

    Q, cq = _flatten(points_gravity, conf_gravity, "gravity")
    P, cp = _flatten(points_camera, conf_camera, "camera")
    if P.shape != Q.shape:
        raise GravityProcrustesError(f"pointmaps differ in size: {Q.shape[0]} vs {P.shape[0]} points")
    valid = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Q), axis=1) & np.isfinite(cp) & np.isfinite(cq)
    psi = np.log(np.maximum(cq, 1.0)) * np.log(np.maximum(cp, 1.0))
    index = np.flatnonzero(valid)
    keep = max(1, int(round(keep_fraction * index.size)))
    if index.size < 3:
        raise GravityProcrustesError(f"only {index.size} valid correspondences")
    index = index[np.argsort(-psi[index], kind="stable")[:keep]]
    P_n = torch.from_numpy(_normalise(P[index])).float()
    Q_n = torch.from_numpy(_normalise(Q[index])).float()
    m = P_n.shape[0]
    samples = min(samples, max(3, m // 2))  # distinct correspondences per sample
    gen = torch.Generator().manual_seed(seed)
    # Per correspondence the 11 numbers a sample sums: p q^T (H = P^T Q), |p|^2, |q|^2.
    moments = torch.cat(((P_n[:, :, None] * Q_n[:, None, :]).reshape(m, 9),
                         (P_n ** 2).sum(1, keepdim=True), (Q_n ** 2).sum(1, keepdim=True)), dim=1)
    eval_idx = torch.randperm(m, generator=gen)[:eval_points] if m > eval_points else torch.arange(m)
    # ||q - s R p||^2 = |q|^2 + s^2 |p|^2 - 2 s sum_jk R_jk q_j p_k = features @ weights
    features = torch.cat(((Q_n[eval_idx, :, None] * P_n[eval_idx, None, :]).reshape(-1, 9),
                          moments[eval_idx, 9:11]), dim=1)
    thr2 = threshold ** 2
    best = (-1, None, None)
    with torch.inference_mode():
        for sums in _sample_sums(moments, iterations, samples, batch, gen, torch):
            b = sums.shape[0]
            R = _rotations(sums[:, :9].reshape(b, 3, 3), torch).float()
            s = torch.sqrt(sums[:, 10] / sums[:, 9].clamp_min(1e-12)).float()
            weights = torch.cat((-2.0 * s[:, None] * R.reshape(b, 9), (s ** 2)[:, None], torch.ones(b, 1)), dim=1)
            counts = ((features @ weights.T) < thr2).sum(0)
            k = int(torch.argmax(counts))
            if int(counts[k]) > best[0]:
                best = (int(counts[k]), R[k].double(), float(s[k]))
    _, R_best, s_best = best
    residual = torch.linalg.norm(Q_n.double() - s_best * P_n.double() @ R_best.T, dim=1)
    inliers = int((residual < threshold).sum())
    return GravityProcrustesResult(R_grav_cam=R_best.numpy(), scale=s_best, inliers=inliers,
                                   inlier_fraction=inliers / m, points_used=m, iterations=iterations)
