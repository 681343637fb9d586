"""``g3t demo [--out demo_out] [--frames N]``: renders the built-in synthetic room (``g3t synth``:
a TUM folder plus a TUM-layout ROS 1 bag with exact ground truth, one loop of the camera path),
replays the bag through inference_node and mapper_node over DDS with the rgbd backend
(``g3t replay``), and prints the accuracy and the ``g3t view`` command that shows the map in 3-D.
Outputs in OUT: map.ply, trajectory.txt, groundtruth.txt, report.md + figures, recording/ (MCAP
of every /g3t topic), metrics.json, logs/, and the input sequence in sequence/.
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import time

from g3t_ros.cli.replay import print_summary
from g3t_ros.io.errors import InputError
from g3t_ros.ros.replay import ReplayError, replay
from g3t_ros.synth.config import SynthConfig
from g3t_ros.synth.dataset import write_dataset

MARKER = ".g3t_demo"
DEFAULT_FRAMES = 330  # 11 s at 30 Hz: one full loop of the path (10 s) and the revisit


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("demo_out"),
                        help="output directory (default demo_out; an earlier demo's output there is replaced)")
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES,
                        help=f"frames of the synthetic sequence (default {DEFAULT_FRAMES} = 11 s at 30 Hz)")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="playback rate (default 0 = as fast as the pipeline keeps up)")


def run(args: argparse.Namespace) -> int:
    out: pathlib.Path = args.out
    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).exists():
            print(f"g3t demo: error: {out} exists and is not a g3t demo output; choose another --out", file=sys.stderr)
            return 2
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by g3t demo; replaced by the next run\n")
    started = time.monotonic()
    print(f"[1/2] rendering the synthetic sequence ({args.frames} frames, 640x480, 30 Hz) into {out / 'sequence'}")
    try:
        dataset = write_dataset(out / "sequence", SynthConfig(frames=args.frames))
        print(f"wrote {dataset.frames} frames and {dataset.bag}")
        print("[2/2] replaying it through inference_node and mapper_node (rgbd backend, DDS on this machine)")
        metrics = replay(dataset.bag, out, rate=args.rate)
    except (InputError, ReplayError, ValueError, TimeoutError, OSError) as exc:
        print(f"g3t demo: error: {exc}", file=sys.stderr)
        return 2
    print()
    print_summary(metrics)
    print(f"demo finished in {time.monotonic() - started:.0f} s")
    g3t = sys.argv[0] if pathlib.Path(sys.argv[0]).name == "g3t" else "g3t"
    print(f"look at the map in 3-D: {g3t} view {out}  (then open the URL it prints; "
          f"{out / 'map_perspective.png'} is a picture of it)")
    return 0
