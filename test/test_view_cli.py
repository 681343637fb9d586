"""``g3t view`` on bad input: one line and exit code 2, nothing served; how it stops; the live node's names."""
from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from g3t_ros.cli import main


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("g3t view: error: "), err
    return err[0]


def test_missing_empty_and_mapless_run_folders(tmp_path, capsys):
    assert main(["view", str(tmp_path / "absent")]) == 2
    assert "run folder not found" in one_error_line(capsys)
    (tmp_path / "empty").mkdir()
    assert main(["view", str(tmp_path / "empty")]) == 2
    assert "is empty" in one_error_line(capsys)
    (tmp_path / "empty" / "trajectory.txt").write_text("# nothing\n")
    assert main(["view", str(tmp_path / "empty")]) == 2
    assert "has no map.ply" in one_error_line(capsys)
    (tmp_path / "empty" / "map.ply").write_text("not a ply\n")
    assert main(["view", str(tmp_path / "empty")]) == 2
    assert "not a PLY file" in one_error_line(capsys)


def test_a_port_in_use_and_contradicting_flags(tmp_path, capsys):
    from g3t_ros.io.ply import write_ply

    write_ply(tmp_path / "map.ply", np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(tmp_path), "--port", str(port)]) == 2
        assert f"cannot serve on 127.0.0.1:{port}: the port is in use" in one_error_line(capsys)
    assert main(["view"]) == 2
    assert "RUN_DIR or --live" in one_error_line(capsys)
    assert main(["view", str(tmp_path), "--live"]) == 2
    one_error_line(capsys)
    assert main(["view", str(tmp_path), "--ros-args", "-r", "__ns:=/a"]) == 2
    assert "--ros-args needs --live" in one_error_line(capsys)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_viewer_stops_on_ctrl_c_and_sigterm_even_as_a_background_job(tmp_path, stop):
    """A shell starts a background job with SIGINT ignored; the viewer still stops on it, cleanly."""
    from g3t_ros.io.ply import write_ply

    write_ply(tmp_path / "map.ply", np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8))
    log = tmp_path / "view.log"
    proc = subprocess.Popen([sys.executable, "-m", "g3t_ros.cli", "view", str(tmp_path), "--port", "0"],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        deadline = time.monotonic() + 60
        while not re.search(r"at http://\S+ \(Ctrl-C to stop\)", log.read_text()):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        proc.send_signal(stop)
        assert proc.wait(timeout=20) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.ros
def test_the_live_node_subscribes_relative_names_that_a_namespace_moves(ros_domain_id):
    import rclpy

    from g3t_ros.view.live import LiveViewNode
    from g3t_ros.view.scene import ViewScene
    from g3t_ros.view.server import start_server, stop_server

    server = start_server("127.0.0.1", 0, "test")
    context = rclpy.Context()
    rclpy.init(args=["g3t_view", "--ros-args", "-r", "__ns:=/robot1"], context=context)
    try:
        node = LiveViewNode(ViewScene(server), context=context)
        assert sorted(s.topic_name for s in node.subscriptions) == ["/robot1/g3t/map", "/robot1/g3t/path",
                                                                   "/robot1/g3t/pose"]
        node.close()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        stop_server(server)


@pytest.mark.ros
def test_the_live_viewer_beside_a_replay_starts_and_stops_or_says_why_not(ros_domain_id, tmp_path):
    from g3t_ros.cli.view import LiveViewer
    from g3t_ros.view.server import ServerError

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(ServerError, match="did not start: g3t view: error: cannot serve"):
            LiveViewer(taken.getsockname()[1], tmp_path / "taken.log")
        viewer = LiveViewer(0, tmp_path / "view.log")
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
    finally:
        viewer.stop()
    assert viewer.proc.returncode == 0
