"""``g3t map SEQUENCE --out DIR``: backend + mapper over a TUM folder, a bag, an image folder or
a video, without ROS.  Image folders and videos (colour only) run as the published G3T-Long:
the g3t backend on every frame read (a video's every 5th by default), chunks of 25 with 7
shared, loop chunks of 3, gravity-aligned (Sim_y(3)) mapping.

Writes into DIR: ``trajectory.txt`` (TUM, every keyframe's T_map_cam with its source stamp),
``map.ply`` (binary xyz + rgb, z-up map frame), ``map.yaml`` + ``map.pgm`` (the occupancy grid as
Nav2's map_server reads it), ``chunks.json`` (per-chunk poses, edges, stats
of mapper and pipeline), ``state/`` (the mapper state, loadable with ``Mapper.load``) and, when
the source has ground truth, ``groundtruth.txt`` and ``metrics.json`` (``g3t eval``'s metrics,
Sim(3) alignment by default): over every keyframe's camera pose, and under ``chunk_poses`` the
paper's protocol, every sequential chunk's optimised pose in its ambient frame (see
``g3t_ros.eval.metrics``).

``--prior-map EARLIER_RUN`` maps a later session against an earlier run's state: the session is
relocalised by place matching (``g3t_ros.mapping.fleet``) and, once localised, ``trajectory.txt``
holds its poses in the earlier map's frame and ``map.ply`` both maps merged there; ``merge.json``
says ``localised``, ``T_prior_new`` (or null), the accepted matches and the rejected ones by
reason.  A session that never relocalises is written in its own frame.  ``state/`` is the
session's own mapper state (its own frame, with its places).
"""
from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.cli.options import add_params_file, add_setting_flags, given
from g3t_ros.inference.pipeline import PipelineConfig
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.settings import from_flat, settings_of

log = logging.getLogger(__name__)
BACKEND, PIPELINE, MAPPER = settings_of(BackendChoice), settings_of(PipelineConfig), settings_of(MapperConfig)
MERGE = settings_of(MergeConfig)


MEDIA_DEFAULTS = {"backend": "g3t", "keyframe_every": 1}  # G3T-Long on image folders and videos


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence",
                        help="TUM RGB-D folder, bag (ROS 1 .bag / ROS 2 folder or .mcap), image folder or video")
    parser.add_argument("--out", required=True, help="output directory")
    add_params_file(parser)
    parser.add_argument("--every", type=int, default=None, metavar="N",
                        help="image folders and videos: read every N-th frame (default: 1 for folders, "
                             "5 for videos, G3T-Long's --nth_frame)")
    parser.add_argument("--skip-frames", type=int, default=0, metavar="N",
                        help="skip the first N frames of the sequence (map a later part of it)")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--prior-map", metavar="EARLIER_RUN",
                        help="an earlier run folder (its state/, as g3t map and save_map write it): relocalise this "
                             "session against it and write its poses in that map's frame (merge.json says whether "
                             "it relocalised)")
    parser.add_argument("--align", default="sim3",
                        help="trajectory alignment for metrics.json (sim3, se3, simy3, none)")
    add_setting_flags(parser, BACKEND, "backend (image folders and videos: g3t, every frame read a keyframe)")
    add_setting_flags(parser, PIPELINE, "keyframes, chunks and loops (the inference node's parameters)")
    add_setting_flags(parser, MAPPER, "mapper (the mapper node's parameters)")
    add_setting_flags(parser, MERGE, "relocalisation against --prior-map (the mapper node's place_* and merge_* "
                                     "parameters)")


def configs(args: argparse.Namespace, media: bool) -> tuple[BackendChoice, PipelineConfig, MapperConfig]:
    """The declared defaults, then the media defaults, then ``--params-file``, then the flags.
    Raises ValueError (ParameterError) naming every bad value."""
    from g3t_ros.ros.params import offline_values, read_params_file

    values = [{}, {}, {}]
    if media:
        values[0]["backend"], values[1]["keyframe_every"] = MEDIA_DEFAULTS["backend"], MEDIA_DEFAULTS["keyframe_every"]
    if args.params_file:
        for layer, read in zip(values, offline_values(read_params_file(args.params_file)), strict=True):
            layer.update(read)
    for layer, specs in zip(values, (BACKEND, PIPELINE, MAPPER), strict=True):
        layer.update(given(args, specs))
    return (from_flat(BackendChoice, values[0]), from_flat(PipelineConfig, values[1]),
            from_flat(MapperConfig, values[2]))


def merge_config(args: argparse.Namespace) -> MergeConfig:
    """The declared defaults, then ``--params-file``'s mapper_node values, then the flags."""
    from g3t_ros.ros.params import merge_values, read_params_file

    values = merge_values(read_params_file(args.params_file)) if args.params_file else {}
    return from_flat(MergeConfig, {**values, **given(args, MERGE)})


def run(args: argparse.Namespace) -> int:
    import itertools

    from g3t_ros.allocator import release_free_heap
    from g3t_ros.backends import BackendError
    from g3t_ros.eval.budget import chunk_pose_metrics
    from g3t_ros.io.trajectory import write_tum_trajectory
    from g3t_ros.mapping.fleet import FleetRobot
    from g3t_ros.mapping.fleet_export import export_session
    from g3t_ros.mapping.sessions import SESSION, load_prior, prior_session
    from g3t_ros.offline import is_media, map_sequence, set_up_mapping

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = pathlib.Path(args.out)
    try:
        media = is_media(args.sequence)
        if args.every is not None and not media:
            raise ValueError("--every applies to image folders and videos (use --keyframe-every)")
        if args.skip_frames < 0:
            raise ValueError(f"--skip-frames must be >= 0, got {args.skip_frames}")
        setup = set_up_mapping(args.sequence, *configs(args, media),
                               **({"every": args.every} if args.every is not None else {}))
        fleet = prior_session(load_prior(args.prior_map), setup.mapper, merge_config(args)) if args.prior_map else None
    except (ValueError, TypeError, OSError, BackendError) as err:  # TypeError: a keyword the backend does not take
        print(f"g3t map: {err}", file=sys.stderr)
        return 2
    camera, pipeline, mapper = setup.camera, setup.pipeline, setup.mapper
    if camera is not None:
        log.info("camera %s: %s", camera.name, camera.backend_params())
    sink = mapper if fleet is None else FleetRobot(fleet, SESSION)
    mapped = map_sequence(itertools.islice(setup.frames, args.skip_frames, None), pipeline, sink, args.max_frames,
                          after_each_chunk=release_free_heap)
    if not len(mapper.store):
        print("g3t map: no chunk was mapped (too few frames?)", file=sys.stderr)
        return 1
    if fleet is None:
        trajectory, paths = mapper.trajectory(), mapper.export(out)
        mapper.save(out / "state")
    else:
        trajectory, paths = fleet.trajectory(SESSION), export_session(fleet, SESSION, out)
        report = json.loads(paths["merge"].read_text())
        print(f"{'localised' if report['localised'] else 'not localised'} against {args.prior_map}: "
              f"{report['matches']} place matches accepted, rejected {report['rejected']}")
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
        metrics = evaluate_trajectories(trajectory, gt_traj, align=args.align)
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
