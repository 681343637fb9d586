"""``g3t map SEQUENCE --out DIR``: backend + mapper over a TUM folder, a bag, an image folder or
a video, without ROS.  Image folders and videos (colour only) run as the published G3T-Long:
the g3t backend on every frame read (a video's every 5th by default), chunks of 25 with 7
shared, loop chunks of 3, gravity-aligned (Sim_y(3)) mapping.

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
from dataclasses import dataclass

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", help="TUM RGB-D folder, bag (ROS 1 .bag / ROS 2 folder or .mcap), "
                                         "image folder or video")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--backend", default=None,
                        help="backend name (rgbd, g3t, vggt; default: rgbd, g3t for image folders and videos)")
    parser.add_argument("--backend-params", default="{}", metavar="JSON|FILE",
                        help="backend keyword arguments: a JSON object, or a JSON / YAML file holding one "
                             "(e.g. the output of `g3t calibrate-imu SEQ --out imu.yaml`)")
    parser.add_argument("--mode", choices=("ga", "sim3", "auto"), default="auto",
                        help="pose graph / alignment: ga = Sim_y(3), sim3 = Sim(3), auto = by chunk frame")
    parser.add_argument("--no-loops", action="store_true", help="disable loop detection")
    parser.add_argument("--chunk-size", type=int, default=25)
    parser.add_argument("--overlap", type=int, default=7)
    parser.add_argument("--keyframe-every", type=int, default=None,
                        help="keyframe every k-th frame (default: by --keyframe-interval; 1 for image folders and "
                             "videos: every frame read is used)")
    parser.add_argument("--keyframe-interval", type=float, default=0.15,
                        help="seconds of stamps between keyframes (default 0.15: every 5th frame at 30 Hz)")
    parser.add_argument("--every", type=int, default=None, metavar="N",
                        help="image folders and videos: read every N-th frame (default: 1 for folders, "
                             "5 for videos, G3T-Long's --nth_frame)")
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


@dataclass
class MappedSequence:
    """What mapping a frame stream gave: the mapper, the pipeline (its counters), every chunk's
    poses as predicted, the mapper's report per chunk, the ground truth seen and the wall time."""

    mapper: object
    pipeline: object
    chunks: list
    reports: list
    ground_truth: object | None
    seconds: float


def map_sequence(frames, pipeline, mapper, max_frames: int | None = None) -> MappedSequence:
    """Feed ``frames`` through ``pipeline`` into ``mapper``, flush, optimise."""
    import numpy as np

    from g3t_ros.eval.budget import ChunkPoses
    from g3t_ros.io.trajectory import Trajectory

    t0 = time.perf_counter()
    gt, chunks, reports = [], [], []

    def add(preds) -> None:
        for pred in preds:
            chunks.append(ChunkPoses.of(pred))
            reports.append(mapper.add_chunk(pred))

    for n, frame in enumerate(frames):
        if max_frames is not None and n >= max_frames:
            break
        if frame.T_world_cam_gt is not None:
            gt.append((frame.stamp_ns, frame.T_world_cam_gt))
        add(pipeline.push(frame))
    add(pipeline.flush())
    mapper.optimize()
    ground_truth = (Trajectory(np.array([s for s, _ in gt], dtype=np.int64), np.array([T for _, T in gt]))
                    if gt else None)
    return MappedSequence(mapper, pipeline, chunks, reports, ground_truth, time.perf_counter() - t0)


def run(args: argparse.Namespace) -> int:
    from g3t_ros.backends import BackendError, make_backend
    from g3t_ros.eval.budget import chunk_pose_metrics
    from g3t_ros.io.cameras import camera_of_source
    from g3t_ros.io.sources import open_sequence, source_kind
    from g3t_ros.io.trajectory import write_tum_trajectory
    from g3t_ros.mapping.mapper import Mapper, MapperConfig
    from g3t_ros.pipeline import InferencePipeline, PipelineConfig

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = pathlib.Path(args.out)
    fix_scale = {"auto": None, "yes": True, "no": False}[args.fix_scale]
    try:
        media = source_kind(args.sequence) in ("images", "video")
        if args.every is not None and not media:
            raise ValueError("--every applies to image folders and videos (use --keyframe-every)")
        frames = open_sequence(args.sequence, **({"every": args.every} if args.every is not None else {}))
        camera = None if media else camera_of_source(args.sequence)
        backend = make_backend(args.backend or ("g3t" if media else "rgbd"), camera=camera,
                               **parse_backend_params(args.backend_params))
        keyframe_every = (1 if media else 0) if args.keyframe_every is None else args.keyframe_every
        pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=args.chunk_size, overlap=args.overlap,
                                                             keyframe_every=keyframe_every,
                                                             keyframe_interval_s=args.keyframe_interval,
                                                             loops=not args.no_loops))
        mapper = Mapper(MapperConfig(mode=args.mode, fix_scale=fix_scale, voxel_size=args.voxel_size,
                                     align_translation=args.align_translation))
    except (ValueError, TypeError, OSError, BackendError) as err:  # TypeError: a keyword the backend does not take
        print(f"g3t map: {err}", file=sys.stderr)
        return 2
    if camera is not None:
        log.info("camera %s: %s", camera.name, camera.backend_params())
    mapped = map_sequence(frames, pipeline, mapper, args.max_frames)
    if not len(mapper.store):
        print("g3t map: no chunk was mapped (too few frames?)", file=sys.stderr)
        return 1
    paths = mapper.export(out)
    mapper.save(out / "state")
    summary = json.loads(paths["chunks"].read_text())
    summary.update(pipeline=pipeline.stats, seconds=mapped.seconds, camera=None if camera is None else camera.to_dict(),
                   reports=[{"chunk_id": r.chunk_id, "accepted": r.accepted, "edges": r.edges,
                             "rejected": r.rejected, "new_segment": r.new_segment, "optimized": r.optimized}
                            for r in mapped.reports])
    paths["chunks"].write_text(json.dumps(summary, indent=1, default=str))
    gt_traj = mapped.ground_truth
    if gt_traj is not None:
        from g3t_ros.eval.metrics import EvalError, evaluate_trajectories

        write_tum_trajectory(out / "groundtruth.txt", gt_traj.stamps_ns, gt_traj.T_world_cam, header="ground truth")
        metrics = evaluate_trajectories(mapper.trajectory(), gt_traj, align=args.align)
        metrics = {k: v for k, v in metrics.items() if k not in ("est_poses", "gt_poses")}
        try:
            metrics["chunk_poses"] = chunk_pose_metrics(mapped.chunks, mapper.chunk_poses(), gt_traj, args.align)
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
          f"in {mapped.seconds:.1f} s -> {out}")
    return 0
