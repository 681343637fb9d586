"""Bundle adjustment of one chunk's camera poses over its ORB landmarks with depth (GTSAM).

Landmarks: ORB keypoints linked across frames by pairwise matches (``link_tracks``: at most one
keypoint per frame each); one without a depth reading to place it is dropped.

Measurements: a keypoint with depth z is a virtual-stereo observation (uL, uR, v) with
uR = uL - fx b / z (b = ``VIRTUAL_BASELINE_M``, as RGB-D ORB-SLAM2 has it), a keypoint without
depth a projection (u, v).  Noise: ``pixel_sigma`` pixels on u and v, and a depth noise that grows
with the square of the depth, sigma_z = ``depth_noise_per_m`` z^2 (a structured-light or stereo
sensor's: constant in disparity), so uR - uL has sigma fx b depth_noise_per_m pixels.  The cost is
Cauchy-robust, so that a wrong match has next to no pull.  The keypoints are taken as a
global-shutter camera sees them (a rolling-shutter frame's moved to mid-exposure first:
``rgbd_vo.features_at_mid_exposure``).  Gauge: the first camera stays where it is, and so does
a frame with too few observations to place it.

Poses are T_c0_cam (x_c0 = T x_cam, metres), as the tracking chains them.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from g3t_ros.backends.rgbd_vo import FrameFeatures, pixel_rays

VIRTUAL_BASELINE_M = 0.075  # sets only the units of the depth residual: a Kinect-like baseline
# Cauchy scales on the whitened residual's norm: the 95 % chi-square quantiles of 3 (stereo) and
# 2 (projection) degrees of freedom (ORB-SLAM's outlier thresholds)
_ROBUST_STEREO, _ROBUST_MONO = float(np.sqrt(7.815)), float(np.sqrt(5.991))
_GAUGE_SIGMA = 1e-6  # of the priors that hold the first pose and weakly observed ones (rad, m)
MIN_FRAME_OBSERVATIONS = 15  # a frame seen in fewer is held where the tracking put it


@dataclass(frozen=True)
class Tracks:
    """Observations of the landmarks: observation m is keypoint ``keypoint[m]`` of frame
    ``frame[m]`` seeing landmark ``landmark[m]`` (0 .. n_landmarks - 1)."""

    frame: np.ndarray
    keypoint: np.ndarray
    landmark: np.ndarray

    @property
    def n_landmarks(self) -> int:
        return int(self.landmark.max()) + 1 if self.landmark.size else 0


@dataclass(frozen=True)
class BundleResult:
    """Adjusted poses (N, 4, 4) T_c0_cam and what the adjustment had: landmarks, observations,
    iterations, the frames held at their given pose for too few observations, and GTSAM's robust
    cost (the sum of its Cauchy losses of the whitened residuals) before and after."""

    T_c0_cam: np.ndarray
    landmarks: int
    observations: int
    iterations: int
    held: int
    error_before: float
    error_after: float


def link_tracks(n_keypoints: Sequence[int], matches: Iterable[tuple[int, int, np.ndarray, np.ndarray]],
                min_views: int = 2) -> Tracks:
    """Landmarks seen by at least ``min_views`` frames, from pairwise matches ``(frame i, frame j,
    keypoints of i, keypoints of j)`` with i < j between frames with ``n_keypoints[f]`` keypoints.

    Matches are taken in order of j, then i: a keypoint of i without a landmark starts one, and
    the matched keypoint of j joins it unless that keypoint already has a landmark or the
    landmark already has a keypoint in j (the first match wins).  So a wrong match adds one
    wrong observation (for the robust cost to reject) instead of merging two tracks.
    """
    landmark_of = [np.full(n, -1, np.intp) for n in n_keypoints]
    last_frame = np.zeros(0, np.intp)  # per landmark: the latest frame observing it
    for i, j, a, b in sorted(matches, key=lambda m: (m[1], m[0])):
        if not i < j:
            raise ValueError(f"matches must run from an earlier to a later frame, got {i} -> {j}")
        first = _first_occurrences(a) & _first_occurrences(b)  # a keypoint matched twice: its first match
        a, b = a[first], b[first]
        lm = landmark_of[i][a]
        new = lm < 0
        lm[new] = np.arange(last_frame.size, last_frame.size + int(new.sum()))
        landmark_of[i][a[new]] = lm[new]
        last_frame = np.concatenate([last_frame, np.full(int(new.sum()), i)])
        joins = (landmark_of[j][b] < 0) & (last_frame[lm] < j)
        landmark_of[j][b[joins]] = lm[joins]
        last_frame[lm[joins]] = j
    frame = np.concatenate([np.full(n, f, np.intp) for f, n in enumerate(n_keypoints)]) if n_keypoints else \
        np.zeros(0, np.intp)
    keypoint = np.concatenate([np.arange(n) for n in n_keypoints]) if n_keypoints else np.zeros(0, np.intp)
    landmark = np.concatenate(landmark_of) if n_keypoints else np.zeros(0, np.intp)
    seen = landmark >= 0
    views = np.bincount(landmark[seen], minlength=last_frame.size)
    keep = np.zeros(landmark.size, dtype=bool)
    keep[seen] = views[landmark[seen]] >= max(2, min_views)
    _, relabelled = np.unique(landmark[keep], return_inverse=True)
    return Tracks(frame[keep], keypoint[keep], relabelled.astype(np.intp))


def _first_occurrences(values: np.ndarray) -> np.ndarray:
    """(n,) bool: True at the first occurrence of each value."""
    first = np.zeros(values.size, dtype=bool)
    first[np.unique(values, return_index=True)[1]] = True
    return first


def adjust(features: Sequence[FrameFeatures], Ks: np.ndarray, T_c0_cam: np.ndarray, tracks: Tracks, *,
           pixel_sigma: float = 1.0, depth_noise_per_m: float = 0.06, iterations: int = 5) -> BundleResult:
    """Adjust the poses ``T_c0_cam`` (N, 4, 4) of frames with ``features`` (keypoints in pixels
    of their (N, 3, 3) intrinsics ``Ks``) over the landmarks ``tracks``.  A frame with fewer than
    ``MIN_FRAME_OBSERVATIONS`` observations is held at its given pose (the damping would let it
    drift).  Raises RuntimeError (GTSAM's) should the linear system still be singular."""
    x_cam, has_depth = _observations(features, Ks, tracks)
    keep = _placeable(tracks, has_depth)
    frame, landmark = tracks.frame[keep], np.unique(tracks.landmark[keep], return_inverse=True)[1]
    x_cam, has_depth = x_cam[keep], has_depth[keep]
    n_landmarks = int(landmark.max()) + 1 if landmark.size else 0

    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for f, T in enumerate(T_c0_cam):
        values.insert(X(f), gtsam.Pose3(T))
    observations = np.bincount(frame, minlength=len(T_c0_cam))
    held = [f for f in range(len(T_c0_cam)) if f == 0 or observations[f] < MIN_FRAME_OBSERVATIONS]
    hold = gtsam.noiseModel.Isotropic.Sigma(6, _GAUGE_SIGMA)
    for f in held:  # the gauge (frame 0) and the frames too weakly observed to move
        graph.add(gtsam.PriorFactorPose3(X(f), gtsam.Pose3(T_c0_cam[f]), hold))
    x_c0 = np.einsum("nij,nj->ni", T_c0_cam[frame, :3, :3], x_cam) + T_c0_cam[frame, :3, 3]
    sums = np.zeros((n_landmarks, 3))
    np.add.at(sums, landmark[has_depth], x_c0[has_depth])
    counts = np.bincount(landmark[has_depth], minlength=n_landmarks)
    for j, p in enumerate(sums / counts[:, None]):
        values.insert(L(j), p)

    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create
    mono_noise = gtsam.noiseModel.Robust.Create(cauchy(_ROBUST_MONO), gtsam.noiseModel.Isotropic.Sigma(2, pixel_sigma))
    stereo_noise, K_stereo, K_mono = [], [], []
    for K in Ks:
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        stereo_noise.append(gtsam.noiseModel.Robust.Create(
            cauchy(_ROBUST_STEREO), _stereo_noise(pixel_sigma, fx * VIRTUAL_BASELINE_M * depth_noise_per_m)))
        K_stereo.append(gtsam.Cal3_S2Stereo(fx, fy, 0.0, cx, cy, VIRTUAL_BASELINE_M))
        K_mono.append(gtsam.Cal3_S2(fx, fy, 0.0, cx, cy))
    K_obs = Ks[frame]
    u = K_obs[:, 0, 0] * x_cam[:, 0] / x_cam[:, 2] + K_obs[:, 0, 2]
    v = K_obs[:, 1, 1] * x_cam[:, 1] / x_cam[:, 2] + K_obs[:, 1, 2]
    u_right = u - K_obs[:, 0, 0] * VIRTUAL_BASELINE_M / x_cam[:, 2]
    for m in range(frame.size):
        f = int(frame[m])
        pose, point = X(f), L(int(landmark[m]))
        if has_depth[m]:
            graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u[m], u_right[m], v[m]), stereo_noise[f],
                                                  pose, point, K_stereo[f]))
        else:
            graph.add(gtsam.GenericProjectionFactorCal3_S2(gtsam.Point2(u[m], v[m]), mono_noise, pose, point,
                                                           K_mono[f]))

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    error_before = graph.error(values)
    result = optimizer.optimize()
    T_adjusted = np.stack([result.atPose3(X(f)).matrix() for f in range(len(T_c0_cam))])
    return BundleResult(T_adjusted, n_landmarks, int(frame.size), int(optimizer.iterations()), len(held) - 1,
                        float(error_before), float(graph.error(result)))


def _stereo_noise(pixel_sigma: float, disparity_sigma: float):
    """Covariance of (uL, uR, v) when uL and v carry pixel noise and uR = uL - disparity adds the
    disparity's own noise."""
    p, d = pixel_sigma ** 2, disparity_sigma ** 2
    return gtsam.noiseModel.Gaussian.Covariance(np.array([[p, p, 0.0], [p, p + d, 0.0], [0.0, 0.0, p]]))


def _observations(features, Ks, tracks) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) each observation's camera-frame point (its depth reading) or ray (no reading), and
    (M,) whether it has depth."""
    x_cam = np.empty((tracks.frame.size, 3))
    has_depth = np.empty(tracks.frame.size, dtype=bool)
    for f, feats in enumerate(features):
        at = np.flatnonzero(tracks.frame == f)
        k = tracks.keypoint[at]
        depth = feats.has_depth[k]
        x_cam[at] = np.where(depth[:, None], feats.xyz[k], pixel_rays(Ks[f], feats.uv[k].astype(np.float64)))
        has_depth[at] = depth
    return x_cam, has_depth


def _placeable(tracks: Tracks, has_depth: np.ndarray) -> np.ndarray:
    """Observations of landmarks that at least one depth reading places."""
    placed = np.zeros(tracks.n_landmarks, dtype=bool)
    placed[tracks.landmark[has_depth]] = True
    return placed[tracks.landmark]
