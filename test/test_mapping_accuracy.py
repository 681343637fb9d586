"""Section 6 on synthetic chunks: gravity-aligned (Sim_y(3)) vs Sim(3) chunk alignment and graph.

A 30-chunk walk (about 55 m) down a corridor; each chunk carries the errors of a backend: every
frame's gravity wrong by 1-2 deg (its points tilted about its camera), yaw and translation drift
along the chunk, a scale error and point noise; pixels beyond 6 m have no confidence.  Sim(3)
alignment absorbs each link's tilt error into the chunk orientation, so it accumulates and the
trajectory climbs or dives; Sim_y(3) cannot tilt, so the vertical error stays bounded.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_mapping_scenes import Scene  # noqa: E402  (test helper module)

from g3t_ros.eval.metrics import evaluate_trajectories
from g3t_ros.mapping.mapper import Mapper, MapperConfig

PERTURB = dict(noise=0.005, scale=0.01, tilt_deg=2.0, drift_yaw_deg=2.0, drift_t=0.02)
# the per-frame tilts leave residuals of up to 0.2 m at 6 m: a wider Huber band, no inlier floor
CONFIG = dict(align_stride=1, align_min_points=100, fix_scale="false", align_huber_delta=0.3,
              align_min_inlier_fraction=0.05)


@pytest.mark.slow
def test_gravity_mode_has_a_third_of_the_vertical_drift_of_sim3_and_no_worse_ape():
    scene = Scene(18 * 29 + 25, path="corridor")
    gt = scene.gt_map_trajectory()
    figures = {"ga": [], "sim3": []}
    for seed in (1, 2, 3, 4):
        chunks = scene.chunks(PERTURB, seed=seed)  # the same input for both modes
        for mode in figures:
            mapper = Mapper(MapperConfig(mode=mode, **CONFIG))
            reports = [mapper.add_chunk(c) for c in chunks]
            assert all(r.accepted and not r.rejected for r in reports)
            ev = evaluate_trajectories(mapper.trajectory(), gt, align="simy3")
            figures[mode].append((ev["APE_t"], ev["delta_y"]))
    ga, sim3 = np.mean(figures["ga"], axis=0), np.mean(figures["sim3"], axis=0)
    print(f"mean over 4 draws: ga APE_t {ga[0]:.3f} delta_y {ga[1]:.3f}; sim3 APE_t {sim3[0]:.3f} delta_y "
          f"{sim3[1]:.3f}")
    assert ga[1] <= sim3[1] / 3, (ga, sim3)
    assert ga[0] <= sim3[0], (ga, sim3)


def _rot(axis: int, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_camera_pivot_keeps_a_gravity_tilt_off_the_camera_positions():
    from g3t_ros.mapping.alignment import AlignmentLimits, align_shared_frames

    # 3 shared frames seeing a wall 2 m ahead; the new chunk's gravity disagrees with the old one's
    # by 1 deg of pitch about the first camera (x axis), plus a yaw of 10 deg and a shift
    rng = np.random.default_rng(0)
    old_pts = np.stack([np.c_[rng.uniform(-1, 1, (400, 2)), np.full(400, 2.0)] for _ in range(3)])
    old_centres = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, 0.01, 0.0]])
    R_new_old = _rot(1, 10.0) @ _rot(0, 1.0)
    t_new_old = np.array([0.3, -0.1, 0.2])
    new_pts, new_centres = old_pts @ R_new_old.T + t_new_old, old_centres @ R_new_old.T + t_new_old
    conf = np.ones(old_pts.shape[:2], np.float32)
    limits = AlignmentLimits(huber_delta=1.0, min_inlier_fraction=0.0, max_residual_rel=1.0)
    errors = {}
    for pivot, centres in (("points", {}), ("cameras", dict(new_centres=new_centres, old_centres=old_centres))):
        a = align_shared_frames(new_pts[:, :, None], conf[:, :, None], old_pts[:, :, None], conf[:, :, None],
                                "simy3", limits, **centres)
        mapped = new_centres @ a.T_old_new[:3, :3].T + a.T_old_new[:3, 3]
        errors[pivot] = np.linalg.norm(mapped.mean(axis=0) - old_centres.mean(axis=0))
        yaw = np.degrees(np.arctan2(a.T_old_new[0, 2], a.T_old_new[0, 0]))
        assert abs(yaw - 10.0) < 0.1  # the yaw comes from the points either way (_rot(1, a) is -a about y)
    assert errors["cameras"] < 1e-9
    assert abs(errors["points"] - np.radians(1.0) * 2.0) < 0.005  # tilt x depth: 3.5 cm


@pytest.mark.slow
def test_camera_pivot_reduces_the_vertical_drift_of_tilted_gravity_chunks():
    scene = Scene(18 * 29 + 25, path="corridor")
    gt = scene.gt_map_trajectory()
    delta_y = {"cameras": [], "points": []}
    for seed in (1, 2):
        chunks = scene.chunks(PERTURB, seed=seed)
        for pivot in delta_y:
            mapper = Mapper(MapperConfig(mode="ga", align_translation=pivot, **CONFIG))
            for c in chunks:
                mapper.add_chunk(c)
            delta_y[pivot].append(evaluate_trajectories(mapper.trajectory(), gt, align="simy3")["delta_y"])
    print({k: np.round(v, 3) for k, v in delta_y.items()})
    assert np.mean(delta_y["cameras"]) <= 0.5 * np.mean(delta_y["points"])
