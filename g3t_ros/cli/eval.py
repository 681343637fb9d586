"""``g3t eval EST GT [--align sim3|se3|simy3|none] [--json] [--vertical-axis z] [--max-diff 0.02]
[--map MAP.ply (--gt-cloud GT.ply | --gt-source FOLDER_OR_BAG) [--voxel 0.02]]``

EST and GT are TUM trajectories (``stamp tx ty tz qx qy qz qw``).  With ``--map`` the estimated
cloud is moved by the trajectory alignment and scored (ACC, COMP, NC) against a ground-truth
cloud, read from a PLY or built from a source's depth and ground-truth poses.
Exit codes: 0 ok, 1 nothing to evaluate (no associated pairs, degenerate alignment), 2 unreadable input.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys

from g3t_ros.eval.align import ALIGN_MODES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("est", help="estimated trajectory, TUM format")
    parser.add_argument("gt", help="ground-truth trajectory, TUM format")
    parser.add_argument("--align", choices=ALIGN_MODES, default="sim3",
                        help="alignment of the estimate to ground truth before scoring (default: sim3)")
    parser.add_argument("--vertical-axis", choices=("x", "y", "z"), default="z",
                        help="the ground-truth world's up axis, for delta_y and simy3 (default: z, as TUM)")
    parser.add_argument("--max-diff", type=float, default=0.02, metavar="SECONDS",
                        help="largest stamp difference of an associated pair (default: 0.02)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    cloud = parser.add_argument_group("map metrics (ACC, COMP, NC)")
    cloud.add_argument("--map", metavar="PLY", help="estimated map in the estimate's world frame")
    ground = cloud.add_mutually_exclusive_group()
    ground.add_argument("--gt-cloud", metavar="PLY", help="ground-truth cloud in the ground-truth world")
    ground.add_argument("--gt-source", metavar="PATH",
                        help="TUM folder or bag: ground-truth cloud from its depth + ground-truth poses")
    cloud.add_argument("--gt-stride", type=int, default=5, help="use every Nth frame of --gt-source (default: 5)")
    cloud.add_argument("--max-depth", type=float, default=4.0, help="ignore depth beyond this, metres (default: 4)")
    cloud.add_argument("--voxel", type=float, default=0.02, help="voxel size of both clouds, metres (default: 0.02)")
    cloud.add_argument("--save-gt-cloud", metavar="PLY", help="write the ground-truth cloud built from --gt-source")


def format_table(result: dict) -> str:
    """Readable summary of ``evaluate_trajectories``'s dict (plus cloud metrics when present)."""
    rows = [
        ("APE_t (RMSE)", f"{result['APE_t']:.6f} m"),
        ("APE_t mean / median / max",
         f"{result['APE_t_mean']:.6f} / {result['APE_t_median']:.6f} / {result['APE_t_max']:.6f} m"),
        ("APE_R (RMSE)", f"{result['APE_R']:.4f} deg"),
        (f"delta_y (median |{result['vertical_axis']}| error)", f"{result['delta_y']:.6f} m"),
        ("alignment", f"{result['align']} (scale {result['scale']:.6f})"),
        ("pairs", f"{result['pairs']} of {result['est_poses']} estimated / {result['gt_poses']} ground-truth poses"),
        ("skipped lines", f"{result['skipped_lines_est']} estimate, {result['skipped_lines_gt']} ground truth"),
    ]
    if "ACC" in result:
        rows += [("ACC / COMP", f"{result['ACC']:.4f} / {result['COMP']:.4f} m (voxel {result['voxel']} m)"),
                 ("NC", f"{result['NC']:.4f}"),
                 ("cloud points", f"{result['est_points']} estimated, {result['gt_points']} ground truth")]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _ground_truth_cloud(args):
    import numpy as np

    from g3t_ros.eval.pointcloud import gt_cloud_from_depth
    from g3t_ros.io.ply import read_ply, write_ply
    from g3t_ros.io.sources import open_sequence

    if args.gt_cloud:
        return read_ply(args.gt_cloud)[0]
    if args.gt_stride < 1:
        raise ValueError(f"--gt-stride must be >= 1, got {args.gt_stride}")
    frames = itertools.islice(open_sequence(args.gt_source), 0, None, args.gt_stride)
    xyz, rgb, used, skipped = gt_cloud_from_depth(frames, args.voxel, args.max_depth)
    if used == 0:
        raise ValueError(f"{args.gt_source}: no frame with depth, intrinsics and ground-truth pose "
                         f"({skipped} frame(s) skipped)")
    if args.save_gt_cloud:
        write_ply(args.save_gt_cloud, xyz, rgb)
    return np.asarray(xyz)


def _map_metrics(args, S_gt_est) -> dict:
    import numpy as np

    from g3t_ros.eval.pointcloud import cloud_metrics
    from g3t_ros.io.ply import read_ply

    est = read_ply(args.map)[0].astype(np.float64)
    est_in_gt = est @ S_gt_est[:3, :3].T + S_gt_est[:3, 3]
    return cloud_metrics(est_in_gt, _ground_truth_cloud(args), voxel=args.voxel)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from g3t_ros.eval.metrics import EvalError, evaluate_trajectories
    from g3t_ros.io.errors import InputError
    from g3t_ros.io.trajectory import read_tum_trajectory

    if args.map and not (args.gt_cloud or args.gt_source):
        print("g3t eval: error: --map needs --gt-cloud or --gt-source", file=sys.stderr)
        return 2
    try:
        est, gt = read_tum_trajectory(args.est), read_tum_trajectory(args.gt)
    except (OSError, UnicodeDecodeError) as err:
        print(f"g3t eval: error: {err}", file=sys.stderr)
        return 2
    try:
        result = evaluate_trajectories(est, gt, args.align, args.vertical_axis, int(round(args.max_diff * 1e9)))
    except EvalError as err:
        print(f"g3t eval: error: {err}", file=sys.stderr)
        return 1
    if args.map:
        try:
            result.update(_map_metrics(args, np.array(result["S_gt_est"])))
        except (OSError, InputError, ValueError) as err:
            print(f"g3t eval: error: {err}", file=sys.stderr)
            return 2
    result.update(est_file=str(args.est), gt_file=str(args.gt))
    print(json.dumps(result) if args.json else format_table(result))
    return 0
