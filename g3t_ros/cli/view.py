"""``g3t view RUN_DIR`` / ``g3t view --live``: the map in 3-D in a web browser (see g3t_ros.view).

Offline it shows a run folder (map, cameras, gravity frames, the aligned ground truth, the
occupancy grid); live it shows the mapper's ``g3t/map``, ``g3t/path`` and ``g3t/pose`` as they
come.  It prints the page's URL and serves until Ctrl-C or SIGTERM (also when started as a
background job, which inherits SIGINT ignored).  Bad input (no run folder, no map.ply,
a port in use) is one ``error:`` line and exit code 2.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

from g3t_ros.eval.align import ALIGN_MODES
from g3t_ros.view.server import ALL_INTERFACES, LOCAL_HOST
from g3t_ros.view.tiles import MAX_POINTS, TILE_M

DEFAULT_PORT = 8080
LIVE_URL_LINE = re.compile(r"g3t view: live at (http://\S+) ")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", nargs="?", type=pathlib.Path,
                        help="run folder (map.ply, trajectory.txt, optional groundtruth.txt and map.yaml)")
    parser.add_argument("--live", action="store_true",
                        help="show the running mapper's g3t/map, g3t/path and g3t/pose instead of a run folder")
    parser.add_argument("--host", default=LOCAL_HOST,
                        help=f"address to serve on (default {LOCAL_HOST}: this machine only; {ALL_INTERFACES}: every "
                             "machine that can reach this one)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"port to serve on (default {DEFAULT_PORT}; 0: any free one)")
    parser.add_argument("--max-points", type=int, default=MAX_POINTS,
                        help=f"most map points sent to the browser: every k-th point of larger maps (default "
                             f"{MAX_POINTS})")
    parser.add_argument("--point-size", type=float, default=None, metavar="M",
                        help="initial point size in metres (default: 1.5 x the shown points' spacing)")
    parser.add_argument("--tile", type=float, default=TILE_M, metavar="M",
                        help=f"edge of the map's tiles, metres: a map update sends only the tiles that changed "
                             f"(default {TILE_M:g})")
    parser.add_argument("--align", choices=ALIGN_MODES, default="sim3",
                        help="how the ground truth is brought into the map frame (default sim3, as g3t eval)")
    parser.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                        help="with --live, the rest goes to the viewer node as ROS arguments (e.g. -r __ns:=/robot1)")


def _error(text: str) -> int:
    print(f"g3t view: error: {text}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from g3t_ros.io.errors import InputError
    from g3t_ros.view.run_folder import load_run
    from g3t_ros.view.server import start_server, stop_server, url

    if args.live == (args.run_dir is not None):
        return _error("give a RUN_DIR or --live (one of them)")
    if args.ros_args and not args.live:
        return _error("--ros-args needs --live")
    if args.max_points < 1 or args.tile <= 0 or not 0 <= args.port <= 65535:
        return _error("--max-points must be >= 1, --tile > 0 and --port in 0..65535")
    try:
        content = None if args.live else load_run(args.run_dir, args.align)
        server = start_server(args.host, args.port, "g3t view: live" if args.live else f"g3t view: {args.run_dir}")
    except (InputError, OSError) as exc:  # OSError: ServerError (a port in use) and unreadable files
        return _error(str(exc))
    try:
        from g3t_ros.view.scene import ViewScene

        scene = ViewScene(server, args.max_points, args.tile, args.point_size)
        if args.host == ALL_INTERFACES:
            print(f"g3t view: warning: --host {ALL_INTERFACES} exposes this page (and your map) to every machine "
                  f"that can reach this one on port {server.get_port()}", file=sys.stderr)
        page = url(args.host, server.get_port())
        if content is None:  # the URL once the node listens
            return _spin_live(scene, args.ros_args, lambda: print(f"g3t view: live at {page} (Ctrl-C to stop)",
                                                                   flush=True))
        _show(scene, content)
        for stop in (signal.SIGINT, signal.SIGTERM):  # (live: the node's runtime handles both)
            signal.signal(stop, signal.default_int_handler)
        print(f"g3t view: {args.run_dir} at {page} (Ctrl-C to stop)", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        return 0
    finally:
        stop_server(server)


def _show(scene, content) -> None:
    update = scene.show_map(content.xyz, content.rgb)
    if len(content.T_map_cam):
        scene.show_trajectory(content.T_map_cam)
    if content.T_map_gtcam is not None:
        scene.show_ground_truth(content.T_map_gtcam, content.ground_truth_label)
    if content.grid is not None:
        scene.show_grid(content.grid)
    shown = "" if update.points_shown == update.points_in else f", {update.points_shown:,} shown"
    print(f"g3t view: map {update.points_in:,} points{shown}, {len(content.T_map_cam)} cameras"
          + (f", ground truth {content.ground_truth_label}" if content.T_map_gtcam is not None else "")
          + (", occupancy grid" if content.grid is not None else ""))
    for note in content.notes:
        print(f"g3t view: {note}")


def _spin_live(scene, ros_args: list[str], announce) -> int:
    from g3t_ros.ros.runtime import spin_node
    from g3t_ros.view.live import LiveViewNode

    def make_node():
        node = LiveViewNode(scene)
        announce()
        return node

    return spin_node(make_node, ["g3t_view", "--ros-args", *ros_args] if ros_args else ["g3t_view"])


class LiveViewer:
    """``g3t view --live --port PORT`` in its own process (output in ``log_path``), as ``g3t
    replay --view`` runs it beside the nodes; ``url`` once it serves (ServerError with its last
    line when it does not start within ``timeout_s``)."""

    def __init__(self, port: int, log_path: pathlib.Path, timeout_s: float = 60.0):
        from g3t_ros.view.server import ServerError

        self._log = open(log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "g3t_ros.cli", "view", "--live", "--port", str(port)],
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))
        deadline = time.monotonic() + timeout_s
        while (found := LIVE_URL_LINE.search(log_path.read_text())) is None:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                lines = log_path.read_text().strip().splitlines() or ["no output"]
                raise ServerError(f"g3t view --live did not start: {lines[-1]}")
            time.sleep(0.1)
        self.url = found.group(1)

    def stop(self, timeout_s: float = 10.0) -> None:
        from g3t_ros.ros.runtime import interrupt_and_wait

        interrupt_and_wait(self.proc, timeout_s)
        self._log.close()
