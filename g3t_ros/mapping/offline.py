"""``g3t map SEQUENCE --out DIR``: backend + mapper over a TUM folder or bag, without ROS.

Writes into DIR: ``trajectory.txt`` (TUM, every keyframe's T_map_cam with its source stamp),
``map.ply`` (binary xyz + rgb, z-up map frame), ``chunks.json`` (per-chunk poses, edges, stats
of mapper and pipeline), ``state/`` (the mapper state, loadable with ``Mapper.load``) and, when
the source has ground truth, ``groundtruth.txt`` and ``metrics.json`` (``g3t eval``'s metrics,
Sim(3) alignment by default): over every keyframe's camera pose, and under ``chunk_poses`` the
paper's protocol, every sequential chunk's optimised pose in its ambient frame (see
``g3t_ros.eval.metrics``).
"""
from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys
import time

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", help="TUM RGB-D folder or bag (ROS 1 .bag / ROS 2 folder or .mcap)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--backend", default="rgbd", help="backend name (rgbd, g3t, vggt)")
    parser.add_argument("--backend-params", default="{}", metavar="JSON|FILE",
                        help="backend keyword arguments: a JSON object, or a JSON / YAML file holding one "
                             "(e.g. the output of `g3t calibrate-imu SEQ --out imu.yaml`)")
    parser.add_argument("--mode", choices=("ga", "sim3", "auto"), default="auto",
                        help="pose graph / alignment: ga = Sim_y(3), sim3 = Sim(3), auto = by chunk frame")
    parser.add_argument("--no-loops", action="store_true", help="disable loop detection")
    parser.add_argument("--chunk-size", type=int, default=25)
    parser.add_argument("--overlap", type=int, default=7)
    parser.add_argument("--keyframe-every", type=int, default=5)
    parser.add_argument("--voxel-size", type=float, default=0.02, help="map voxel size (m)")
    parser.add_argument("--align-translation", choices=("points", "cameras"), default="points",
                        help="chunk alignment translation: points (the paper's) or cameras (for cameras that "
                             "mostly rotate in place)")
    parser.add_argument("--fix-scale", choices=("auto", "yes", "no"), default="auto",
                        help="hold chunk scale at 1 (auto: for metric backends)")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--align", default="sim3", help="trajectory alignment for metrics.json (sim3, se3, simy3, none)")


def parse_backend_params(value: str) -> dict:
    """Backend keyword arguments from ``--backend-params``: a JSON object, the path of a file
    holding a JSON or YAML mapping, or such YAML text itself (``g3t calibrate-imu``'s snippet
    ``R_cam_imu: [x, y, z, w]``, from its ``--out`` file or its standard output).  Raises
    ValueError when it is none of these."""
    import yaml

    def mapping(text: str) -> dict:
        try:
            params = json.loads(text)
        except json.JSONDecodeError:
            try:  # YAML after JSON: PyYAML reads JSON's 1e-3 as a string
                params = yaml.safe_load(text)
            except yaml.YAMLError as err:
                raise ValueError(f"--backend-params is neither JSON nor YAML: {err}") from None
        if not isinstance(params, dict):
            raise ValueError(f"--backend-params must be a JSON / YAML mapping, got {type(params).__name__}")
        return params

    try:
        text = pathlib.Path(value).read_text()
    except (OSError, ValueError):  # not a readable file (ValueError: a NUL in it): the value is the text
        text = value
    return mapping(text)


def _ground_truth(frames_gt: list):
    """Trajectory of the (stamp, T_world_cam) ground-truth pairs seen, or None."""
    import numpy as np

    from g3t_ros.io.trajectory import Trajectory

    if not frames_gt:
        return None
    stamps = np.array([s for s, _ in frames_gt], dtype=np.int64)
    return Trajectory(stamps, np.array([T for _, T in frames_gt]))


def chunk_pose_metrics(mapper, gt_by_stamp: dict, align: str) -> dict:
    """The paper's ambient-frame figures: each sequential chunk's optimised pose of the frame of
    its first camera (gravity frame G1 for gravity chunks, the camera's frame otherwise) against
    the ground-truth pose of that frame.  ``gt_by_stamp``: source stamp -> T_world_cam.  Raises
    EvalError when fewer than two chunks can be compared."""
    import numpy as np

    from g3t_ros.eval.metrics import EvalError, T_world_grav, evaluate_trajectories
    from g3t_ros.io.trajectory import Trajectory
    from g3t_ros.mapping.frames import rigid_from_similarity

    poses = mapper.chunk_poses()
    stamps, T_est, T_gt = [], [], []
    for cid in sorted(poses):
        chunk = mapper.store.chunks[cid]
        first = int(chunk.stamps[0])
        if chunk.kind != "sequential" or first not in gt_by_stamp:
            continue
        T_chunk_amb = chunk.T_chunk_cam[0].copy()  # the first camera's (ambient) frame in the chunk frame
        T_world_amb = gt_by_stamp[first]
        if chunk.frame == "gravity":
            T_chunk_amb[:3, :3] = T_chunk_amb[:3, :3] @ chunk.R_grav_cam[0].T
            T_world_amb = T_world_grav(T_world_amb)[0]
        stamps.append(first)
        T_est.append(poses[cid] @ T_chunk_amb)
        T_gt.append(T_world_amb)
    if not stamps:
        raise EvalError("no sequential chunk has ground truth at its first frame")
    stamps = np.array(stamps, dtype=np.int64)
    metrics = evaluate_trajectories(Trajectory(stamps, rigid_from_similarity(np.array(T_est))),
                                    Trajectory(stamps, np.array(T_gt)), align=align)
    return {k: metrics[k] for k in ("APE_t", "APE_R", "delta_y", "pairs", "align", "scale")}


def run(args: argparse.Namespace) -> int:
    from g3t_ros.backends import make_backend
    from g3t_ros.io.sources import open_sequence
    from g3t_ros.io.trajectory import write_tum_trajectory
    from g3t_ros.mapping.mapper import Mapper, MapperConfig
    from g3t_ros.pipeline import InferencePipeline, PipelineConfig

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = pathlib.Path(args.out)
    fix_scale = {"auto": None, "yes": True, "no": False}[args.fix_scale]
    try:
        frames = open_sequence(args.sequence)
        backend = make_backend(args.backend, **parse_backend_params(args.backend_params))
        pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=args.chunk_size, overlap=args.overlap,
                                                             keyframe_every=args.keyframe_every,
                                                             loops=not args.no_loops))
        mapper = Mapper(MapperConfig(mode=args.mode, fix_scale=fix_scale, voxel_size=args.voxel_size,
                                     align_translation=args.align_translation))
    except (ValueError, TypeError, OSError) as err:  # TypeError: a keyword the backend does not take
        print(f"g3t map: {err}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    gt, reports = [], []
    for n, frame in enumerate(frames):
        if args.max_frames is not None and n >= args.max_frames:
            break
        if frame.T_world_cam_gt is not None:
            gt.append((frame.stamp_ns, frame.T_world_cam_gt))
        for pred in pipeline.push(frame):
            reports.append(mapper.add_chunk(pred))
    for pred in pipeline.flush():
        reports.append(mapper.add_chunk(pred))
    mapper.optimize()
    seconds = time.perf_counter() - t0
    if not len(mapper.store):
        print("g3t map: no chunk was mapped (too few frames?)", file=sys.stderr)
        return 1
    paths = mapper.export(out)
    mapper.save(out / "state")
    summary = json.loads(paths["chunks"].read_text())
    summary.update(pipeline=pipeline.stats, seconds=seconds,
                   reports=[{"chunk_id": r.chunk_id, "accepted": r.accepted, "edges": r.edges,
                             "rejected": r.rejected, "new_segment": r.new_segment, "optimized": r.optimized}
                            for r in reports])
    paths["chunks"].write_text(json.dumps(summary, indent=1, default=str))
    gt_traj = _ground_truth(gt)
    if gt_traj is not None:
        from g3t_ros.eval.metrics import EvalError, evaluate_trajectories

        write_tum_trajectory(out / "groundtruth.txt", gt_traj.stamps_ns, gt_traj.T_world_cam, header="ground truth")
        metrics = evaluate_trajectories(mapper.trajectory(), gt_traj, align=args.align)
        metrics = {k: v for k, v in metrics.items() if k not in ("est_poses", "gt_poses")}
        try:
            metrics["chunk_poses"] = chunk_pose_metrics(mapper, dict(gt), args.align)
        except EvalError as err:  # e.g. fewer than two chunks with ground truth
            metrics["chunk_poses"] = {"error": str(err)}
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1, default=str))
        print(f"APE_t {metrics['APE_t']:.4f} m  APE_R {metrics['APE_R']:.3f} deg  delta_y {metrics['delta_y']:.4f} m "
              f"({metrics['pairs']} poses, {args.align} alignment)")
        if "APE_t" in metrics["chunk_poses"]:
            c = metrics["chunk_poses"]
            print(f"chunk poses (ambient frame): APE_t {c['APE_t']:.4f} m  APE_R {c['APE_R']:.3f} deg  "
                  f"delta_y {c['delta_y']:.4f} m ({c['pairs']} chunks)")
    stats = mapper.stats
    print(f"mapped {stats['chunks']} chunks ({stats['loop_edges']} loop edges, {stats['segments']} segment(s)) "
          f"in {seconds:.1f} s -> {out}")
    return 0
