"""``g3t view`` as a user opens it: the command in its own process, the page in headless
Chromium (software WebGL), screenshots checked for the map.

Offline: a run folder.  Live: ``mapper_node`` in its own process fed chunk messages over DDS
(loopback, this test's domain), ``g3t view --live`` beside it; a screenshot after the first
chunks and one after the rest, from the same camera, shows more of the map drawn.  Without
Chromium (``apt-get install chromium``, as .ci/run does) these tests skip.
"""
from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.slow]

BACKGROUND = np.array([255, 255, 255])  # viser's canvas
# Flags that render viser's WebGL in software on a machine without GPU or network (see FACTS.md):
# the virtual-time budget lets the page connect its websocket and draw before the screenshot.
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--window-size=1280,800",
                  "--virtual-time-budget=10000", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
G3T = [sys.executable, "-m", "g3t_ros.cli"]


@pytest.fixture(scope="module")
def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("chromium not installed (apt-get install chromium): the browser screenshots are skipped")
    return path


def screenshot(chromium: str, url: str, out: pathlib.Path) -> np.ndarray:
    """The page at ``url`` as (800, 1280, 3) uint8, also written to ``out``."""
    from PIL import Image

    profile = out.with_suffix(".profile")
    profile.mkdir()
    result = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}", url],
                            capture_output=True, text=True, timeout=90)
    assert out.is_file(), f"chromium wrote no screenshot (exit {result.returncode}): {result.stderr[-2000:]}"
    return np.asarray(Image.open(out).convert("RGB"))


def drawn_fraction(image: np.ndarray) -> float:
    """Share of the canvas' centre region (clear of the GUI panel and notices) not background."""
    h, w = image.shape[:2]
    centre = image[h // 4: 3 * h // 4, w // 5: 7 * w // 10].astype(np.int16)
    return float((np.abs(centre - BACKGROUND).max(axis=2) > 16).mean())


class Viewer:
    """``g3t view ...`` in its own process; ``url`` once it serves; SIGINT to stop."""

    def __init__(self, args: list[str], env: dict, log: pathlib.Path):
        self.log = log
        self.proc = subprocess.Popen(G3T + ["view", *args, "--port", "0"], env=dict(env, PYTHONUNBUFFERED="1"),
                                     stdout=open(log, "w"), stderr=subprocess.STDOUT)
        self.url = self.wait_for(r"at (http://\S+) \(Ctrl-C", 60).group(1)

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = list(re.finditer(pattern, self.log.read_text()))
            if found:
                return found[-1]
            assert self.proc.poll() is None, f"g3t view exited with {self.proc.returncode}: {self.log.read_text()}"
            time.sleep(0.1)
        raise AssertionError(f"g3t view: no {pattern!r} within {timeout_s} s:\n{self.log.read_text()}")

    def stop(self) -> int:
        """Ctrl-C; the exit code (-9: killed after 20 s without exiting)."""
        from g3t_ros.ros.runtime import interrupt_and_wait

        return interrupt_and_wait(self.proc, 20)


def write_room_run(run: pathlib.Path) -> None:
    """A 4 x 3 m room (floor and three walls, colour by surface), a camera loop in it, ground truth."""
    from g3t_ros.io.ply import write_ply
    from g3t_ros.io.trajectory import write_tum_trajectory

    rng = np.random.default_rng(0)
    surfaces = [([-2, -1.5, -1.0], [2, 1.5, -1.0], (150, 110, 70)), ([2, -1.5, -1.0], [2, 1.5, 1.0], (60, 90, 200)),
                ([-2, 1.5, -1.0], [2, 1.5, 1.0], (40, 160, 80)), ([-2, -1.5, -1.0], [2, -1.5, 1.0], (200, 60, 60))]
    xyz = np.concatenate([rng.uniform(lo, hi, (15_000, 3)) for lo, hi, _ in surfaces]).astype(np.float32)
    rgb = np.concatenate([np.tile(np.array(c, np.uint8), (15_000, 1)) for _, _, c in surfaces])
    run.mkdir()
    write_ply(run / "map.ply", xyz, rgb)
    n = 30
    angle = np.linspace(0, 2 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.column_stack([0.5 * np.cos(angle), 0.5 * np.sin(angle), np.zeros(n)])
    T[:, :3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x
    stamps = 10**12 + np.arange(n, dtype=np.int64) * 10**8
    write_tum_trajectory(run / "trajectory.txt", stamps, T)
    write_tum_trajectory(run / "groundtruth.txt", stamps, T)


def test_offline_view_of_a_run_folder_draws_the_map(chromium, tmp_path):
    import os

    write_room_run(tmp_path / "run")
    viewer = Viewer([str(tmp_path / "run")], dict(os.environ), tmp_path / "view.log")
    try:
        assert "map 60,000 points, 30 cameras, ground truth sim3-aligned" in viewer.log.read_text()
        image = screenshot(chromium, viewer.url, tmp_path / "offline.png")
        assert drawn_fraction(image) > 0.2
    finally:
        assert viewer.stop() == 0


@pytest.mark.ros
def test_live_view_of_a_mapper_shows_the_map_grow(chromium, ros_env, tmp_path):
    import rclpy
    import ros_helpers as rh
    from nav_msgs.msg import Path
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    chunks, _, _ = rh.scene_chunks(n_frames=19)  # 6 chunks, the camera 1.8 m along map -y
    mapper = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log", {"save_dir": str(tmp_path / "saved")})
    viewer = Viewer(["--live"], ros_env, tmp_path / "view.log")
    rclpy.init()
    node = rclpy.create_node("chunk_feeder")
    try:
        latched = reliable_qos(10, latched=True)
        pubs = {"points": node.create_publisher(PointCloud2, "/g3t/chunk/points", latched),
                "poses": node.create_publisher(Path, "/g3t/chunk/poses", latched),
                "info": node.create_publisher(String, "/g3t/chunk/info", latched)}
        status, maps = [], []
        node.create_subscription(String, "/g3t/mapper/status", status.append, reliable_qos(10))
        node.create_subscription(PointCloud2, "/g3t/map", maps.append, reliable_qos(1, latched=True))
        rh.spin_until(node, lambda: all(p.get_subscription_count() for p in pubs.values()) and status, 30,
                      "mapper_node to connect", [mapper])
        # the same camera for both pictures, on the final map's surface (map x 1.7-2.3 m ahead)
        url = f"{viewer.url}/?initialCameraPosition=-2.5,-0.5,2.0&initialCameraLookAt=2.0,-0.5,0.0"
        pictures = []
        for first, count in ((0, 2), (2, len(chunks))):
            for pred in chunks[first:count]:
                pubs["info"].publish(convert.chunk_info_msg(pred))
                pubs["poses"].publish(convert.chunk_poses_msg(pred))
                pubs["points"].publish(convert.chunk_cloud_msg(pred))
            newest = convert.ns_to_stamp(int(chunks[count - 1].stamps[-1]))  # the map's stamp once they are in
            rh.spin_until(node, lambda newest=newest: maps and maps[-1].header.stamp == newest, 30,
                          f"the map of {count} chunks", [mapper])
            points = maps[-1].width * maps[-1].height
            viewer.wait_for(rf"map {points} points: ", 30)
            pictures.append(drawn_fraction(screenshot(chromium, url, tmp_path / f"live_{count}.png")))
        assert pictures[0] > 0.005 and pictures[1] > 1.4 * pictures[0], pictures
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        assert viewer.stop() == 0
        rh.stop_node(mapper)
