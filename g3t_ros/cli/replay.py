"""``g3t replay BAG --out DIR``: replay a bag through both nodes over DDS (see g3t_ros.ros.replay)."""
from __future__ import annotations

import argparse
import pathlib
import sys

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.cli.options import add_params_file, add_setting_flags, given
from g3t_ros.cli.view import DEFAULT_PORT, LiveViewer
from g3t_ros.inference.pipeline import PipelineConfig
from g3t_ros.io.errors import InputError
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.ros.params import INFERENCE_PARAMS, MAPPER_PARAMS
from g3t_ros.ros.replay import ReplayError, replay
from g3t_ros.settings import settings_of

# The node parameters a replay takes as flags: what the chunks and the map are made of.
INFERENCE_FLAGS = tuple(s for s in INFERENCE_PARAMS
                        if s.name in {t.name for t in settings_of(BackendChoice) + settings_of(PipelineConfig)}
                        or s.name in ("transport_stride", "intrinsics"))
MAPPER_FLAGS = tuple(s for s in MAPPER_PARAMS if s.name in {t.name for t in settings_of(MapperConfig)})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=pathlib.Path,
                        help="ROS 1 .bag or ROS 2 bag (folder / .mcap / .db3) in the TUM layout")
    parser.add_argument("--out", type=pathlib.Path, required=True,
                        help="output directory (created; must not hold an earlier run)")
    add_params_file(parser)
    parser.add_argument("--rate", type=float, default=0.0,
                        help="playback rate as a multiple of real time; 0 (default) = as fast as the pipeline keeps "
                             "up")
    parser.add_argument("--groundtruth", type=pathlib.Path, help="TUM-format ground truth (default: the bag's /tf)")
    parser.add_argument("--timeout", type=float, default=1800.0,
                        help="give up after this many seconds (default 1800)")
    parser.add_argument("--view", action="store_true",
                        help="watch the map grow in a web browser (g3t view --live beside the nodes; it stays up "
                             "after the replay until Ctrl-C)")
    parser.add_argument("--view-port", type=int, default=DEFAULT_PORT,
                        help=f"port of --view's page (default {DEFAULT_PORT})")
    add_setting_flags(parser, INFERENCE_FLAGS, "inference_node parameters (camera: default a camera.yaml beside the "
                                               "bag, or the preset the bag's name names, e.g. freiburg1)")
    add_setting_flags(parser, MAPPER_FLAGS, "mapper_node parameters")


def run(args: argparse.Namespace) -> int:
    viewers = []

    def start_viewer(logs: pathlib.Path) -> None:
        viewers.append(LiveViewer(args.view_port, logs / "g3t_view.log"))
        print(f"watch the map grow at {viewers[0].url}", flush=True)

    try:
        result = replay(args.bag, args.out, inference_params=given(args, INFERENCE_FLAGS),
                        mapper_params=given(args, MAPPER_FLAGS), params_file=args.params_file, rate=args.rate,
                        groundtruth=args.groundtruth, timeout_s=args.timeout,
                        on_started=start_viewer if args.view else None)
    except (InputError, ReplayError, ValueError, TimeoutError, OSError) as exc:  # ValueError: ParameterError
        print(f"g3t replay: error: {exc}", file=sys.stderr)
        for viewer in viewers:
            viewer.stop()
        return 2
    print_summary(result)
    for viewer in viewers:
        print(f"the final map stays at {viewer.url} (Ctrl-C to stop)", flush=True)
        try:
            viewer.proc.wait()
        except KeyboardInterrupt:
            pass
        viewer.stop()
    return 0


def print_summary(metrics: dict, file=None) -> None:
    r, inf, m = metrics["replay"], metrics["inference"], metrics["mapper"]
    out = pathlib.Path(metrics["out"])
    lines = [
        f"replayed {r['images']} images ({r['bag_seconds']:.1f} s of bag) in {r['end_to_end_seconds']:.1f} s "
        f"(first message to saved map): {r['realtime_factor']:.2f}x real time",
        f"inference: {inf.get('frames_processed', 0)} keyframes, {inf.get('chunks_published', 0)} chunks, "
        f"{inf.get('loop_chunks_published', 0)} loop chunks, {inf.get('frames_dropped', 0)} frames dropped",
        f"mapper:    {m.get('chunks_mapped', 0)} chunks mapped ({m.get('mapper_loops_accepted', 0)} loop chunks "
        f"accepted), {r['map_points']} map points",
    ]
    if "eval" in metrics:
        e = metrics["eval"]
        lines.append(f"accuracy vs ground truth ({e.get('align')} alignment, {e.get('pairs')} poses): "
                     f"APE_t {e['APE_t']:.3f} m, APE_R {e['APE_R']:.2f} deg, delta_y {e['delta_y']:.3f} m")
    else:
        lines.append("no ground truth in the bag: accuracy not evaluated")
    lines.append(f"outputs in {out}/: map.ply, trajectory.txt, recording/ (MCAP, open in Foxglove)"
                 + (", report.md + figures" if (out / "report.md").exists() else "") + ", metrics.json, logs/")
    print("\n".join(lines), file=file or sys.stdout)
