"""``g3t gravity-procrustes G3T.npz VGGT.npz``: camera-to-gravity rotation by Procrustes-RANSAC."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from g3t_ros.model.gravity_ransac import GravityProcrustesError, camera_to_gravity_procrustes

# array names: ``g3t infer``'s (the published outputs), then plain ones
POINT_NAMES = (("world_points", "world_points_conf"), ("points", "conf"))


def _load_npz(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        with np.load(path) as data:
            for points, conf in POINT_NAMES:
                if points in data and conf in data:
                    return data[points], data[conf]
    except (OSError, ValueError) as exc:
        raise GravityProcrustesError(f"cannot read {path}: {exc}") from exc
    raise GravityProcrustesError(f"cannot read {path}: need arrays 'world_points' (..., 3) and 'world_points_conf' "
                                 "(as `g3t infer` writes them), or 'points' and 'conf'")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("g3t_npz", help="G3T prediction (`g3t infer` output): world_points (N, H, W, 3) in the "
                                        "gravity frame, world_points_conf")
    parser.add_argument("vggt_npz", help="VGGT prediction of the same images (`g3t infer --model vggt`): points in "
                                         "the camera frame")
    parser.add_argument("--iterations", type=int, default=5000)
    parser.add_argument("--samples", type=int, default=50_000, help="correspondences drawn per iteration")
    parser.add_argument("--threshold", type=float, default=0.05, help="inlier distance (normalised units)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    try:
        Q, cq = _load_npz(args.g3t_npz)
        P, cp = _load_npz(args.vggt_npz)
        result = camera_to_gravity_procrustes(Q, cq, P, cp, iterations=args.iterations, samples=args.samples,
                                              threshold=args.threshold, seed=args.seed)
    except GravityProcrustesError as exc:
        print(f"g3t gravity-procrustes: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        from g3t_ros.geometry import roll_pitch_of

        roll, pitch = np.degrees(roll_pitch_of(result.R_grav_cam))
        print("R_grav_cam =\n" + np.array2string(result.R_grav_cam, precision=6, suppress_small=True))
        print(f"roll {roll:.2f} deg, pitch {pitch:.2f} deg; inliers {result.inliers}/{result.points_used} "
              f"({100 * result.inlier_fraction:.1f} %)")
    return 0
