"""What ``g3t view RUN_DIR`` shows of a run folder (``g3t map``, ``g3t replay``, ``save_map``,
``make demo``): ``map.ply`` (required), ``trajectory.txt`` (TUM, T_map_cam), ``groundtruth.txt``
(TUM, T_world_cam in its own world; aligned into the map frame by ``g3t_ros.eval``'s trajectory
alignment, as ``g3t eval`` and ``g3t report``), ``map.yaml`` + its image (a Nav2 occupancy grid,
``g3t_ros.io.nav2_map``).  Bad input raises ``RunFolderError`` with one line.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

from g3t_ros.eval.align import apply_similarity
from g3t_ros.eval.metrics import EvalError, ape_translation_rmse, compare_trajectories
from g3t_ros.io.errors import InputError
from g3t_ros.io.nav2_map import OccupancyGrid, read_nav2_map
from g3t_ros.io.ply import read_ply
from g3t_ros.io.trajectory import read_tum_trajectory

GREY = 160  # colour of a map without colours


class RunFolderError(InputError, ValueError):
    """A run folder that cannot be shown (missing, empty, no readable map.ply)."""


@dataclass
class RunContent:
    """xyz (M, 3) float32 and rgb (M, 3) uint8: the map in the map frame; T_map_cam (N, 4, 4);
    T_map_gtcam (K, 4, 4) the ground truth in the map frame or None; notes: one line each on
    what is shown and what is not; grid: the occupancy grid or None."""

    xyz: np.ndarray
    rgb: np.ndarray
    T_map_cam: np.ndarray
    T_map_gtcam: np.ndarray | None = None
    ground_truth_label: str = ""
    grid: OccupancyGrid | None = None
    notes: tuple[str, ...] = ()


def load_run(run_dir: str | pathlib.Path, align: str = "sim3") -> RunContent:
    """Read a run folder; ``align`` (``eval.align.ALIGN_MODES``) brings the ground truth in."""
    run = pathlib.Path(run_dir)
    if not run.is_dir():
        raise RunFolderError(f"run folder not found: {run}")
    if not any(run.iterdir()):
        raise RunFolderError(f"{run} is empty: a run folder holds map.ply and trajectory.txt (g3t map, "
                             "g3t replay, make demo)")
    if not (run / "map.ply").is_file():
        raise RunFolderError(f"{run} has no map.ply: not a run folder of g3t map, g3t replay or make demo")
    xyz, rgb = read_ply(run / "map.ply")
    if not len(xyz):
        raise RunFolderError(f"{run / 'map.ply'} holds no points")
    notes = []
    if rgb is None:
        rgb = np.full(xyz.shape, GREY, np.uint8)
        notes.append("map.ply has no colours: drawn grey")
    est = read_tum_trajectory(run / "trajectory.txt") if (run / "trajectory.txt").is_file() else None
    if est is None:
        notes.append("no trajectory.txt: no cameras")
    content = RunContent(xyz, rgb, est.T_world_cam if est is not None else np.zeros((0, 4, 4)))
    if (run / "groundtruth.txt").is_file() and est is not None:
        try:
            gt = read_tum_trajectory(run / "groundtruth.txt")
            c = compare_trajectories(est, gt, align)
        except (EvalError, ValueError) as exc:
            notes.append(f"ground truth not shown: {exc}")
        else:
            content.T_map_gtcam = apply_similarity(np.linalg.inv(c.S_gt_est), gt.T_world_cam)
            content.ground_truth_label = (f"{align}-aligned on {len(c.stamps_ns)} poses, APE_t "
                                          f"{ape_translation_rmse(c.T_gt, c.T_est_aligned):.3f} m")
    if (run / "map.yaml").is_file():
        content.grid = read_nav2_map(run / "map.yaml")
    content.notes = tuple(notes)
    return content
