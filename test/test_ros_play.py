"""``g3t play`` over real DDS (loopback, the test's own domain) into a subscriber in this process:
--start, --duration, --topics, --loop and --clock select exactly the bag's messages, with their
stamps, from a bz2 bag read through the chunk read-ahead; bad options are one line and exit
code 2."""
from __future__ import annotations

import re
import signal
import subprocess
import sys

import pytest

from g3t_ros.cli import main
from g3t_ros.io.bag_layout import TUM_TOPICS
from g3t_ros.io.bags import open_reader

RGB, DEPTH, IMU = TUM_TOPICS.rgb, TUM_TOPICS.depth, TUM_TOPICS.imu


@pytest.fixture(scope="module")
def bag_times(tum_bz2_bag) -> dict:
    """Bag start and each topic's bag times (= header stamps in bags of the project's writer), ns."""
    reader = open_reader(tum_bz2_bag)
    times: dict = {"start": reader.start_time}
    for conn, t, _ in reader.messages():
        times.setdefault(conn.topic, []).append(t)
    reader.close()
    return times


def window(bag_times, first_image: int, duration_s: float) -> tuple[float, int, int]:
    """(--start seconds, start ns, stop ns) of a window opening 10 ms before colour image ``first_image``."""
    start_s = (bag_times[RGB][first_image] - bag_times["start"]) * 1e-9 - 0.01
    start_ns = bag_times["start"] + round(start_s * 1e9)
    return start_s, start_ns, start_ns + round(duration_s * 1e9)


class Taker:
    """A node in this process recording the header stamp of every message on the TUM topics and /clock."""

    def __init__(self):
        import rclpy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image, Imu

        from g3t_ros.ros.convert import stamp_to_ns
        from g3t_ros.ros.runtime import input_qos, reliable_qos

        rclpy.init()
        self.node = rclpy.create_node("g3t_play_taker")
        self.got: dict[str, list[int]] = {RGB: [], DEPTH: [], IMU: [], "/clock": []}
        lossless = input_qos("lossless", 1)
        for topic, msg_type in ((RGB, Image), (DEPTH, Image), (IMU, Imu)):
            self.node.create_subscription(msg_type, topic, lambda m,
                                          t=topic: self.got[t].append(stamp_to_ns(m.header.stamp)),
                                          lossless)
        self.node.create_subscription(Clock, "/clock", lambda m: self.got["/clock"].append(stamp_to_ns(m.clock)),
                                      reliable_qos(100))

    def spin_while(self, predicate, timeout_s: float, what: str) -> None:
        from ros_helpers import spin_until

        spin_until(self.node, lambda: not predicate(), timeout_s, what)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown()


@pytest.fixture
def taker(ros_domain_id):
    pytest.importorskip("rclpy")
    node = Taker()
    yield node
    node.close()


def play(args: list[str], env: dict) -> subprocess.Popen:
    """``g3t play ARGS`` in its own process (``python -m g3t_ros.cli``, as the console script)."""
    return subprocess.Popen([sys.executable, "-m", "g3t_ros.cli", "play", *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.mark.ros
def test_start_duration_and_topics_play_exactly_that_window(tum_bz2_bag, bag_times, taker, ros_env):
    from ros_helpers import spin_for

    start_s, start_ns, stop_ns = window(bag_times, 2, 0.25)
    proc = play([str(tum_bz2_bag), "--rate", "4", "--start", f"{start_s!r}", "--duration", "0.25",
                 "--topics", RGB, IMU, "--wait-for", RGB, IMU], ros_env)
    try:
        taker.spin_while(lambda: proc.poll() is None, 60, "g3t play to finish")
        spin_for(taker.node, 0.5)
    finally:
        proc.kill()
    out, err = proc.communicate()
    expected = {t: [s for s in bag_times[t] if start_ns <= s < stop_ns] for t in (RGB, IMU)}
    assert proc.returncode == 0, err
    assert len(expected[RGB]) >= 2 and expected[RGB][0] == bag_times[RGB][2] and len(expected[IMU]) > 10
    assert taker.got[RGB] == expected[RGB] and taker.got[IMU] == expected[IMU]
    assert taker.got[DEPTH] == [] and taker.got["/clock"] == []  # not selected; no --clock
    assert f"played {len(expected[RGB]) + len(expected[IMU])} messages" in out and "1 pass)" in out


@pytest.mark.ros
def test_loop_replays_the_window_with_its_clock_until_ctrl_c(tum_bz2_bag, bag_times, taker, ros_env):
    start_s, start_ns, stop_ns = window(bag_times, 1, 0.25)
    expected = [s for s in bag_times[RGB] if start_ns <= s < stop_ns]
    proc = play([str(tum_bz2_bag), "--loop", "--clock", "--rate", "2", "--start", f"{start_s!r}", "--duration", "0.25",
                 "--topics", RGB, "--wait-for", RGB], ros_env)
    try:
        taker.spin_while(lambda: len(taker.got[RGB]) < 3 * len(expected) and proc.poll() is None, 60, "three passes")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    got = taker.got[RGB]
    assert len(expected) >= 2 and len(got) >= 3 * len(expected)
    assert got == (expected * (len(got) // len(expected) + 1))[:len(got)]  # whole passes, in order
    clock = taker.got["/clock"]
    assert clock and start_ns <= min(clock) and max(clock) < stop_ns
    assert any(b < a for a, b in zip(clock, clock[1:]))  # the clock goes back at each new pass
    played = re.search(r"played (\d+) messages \(.* s of bag, (\d+) passes\)", out)
    # Ctrl-C may land between a publish and its count, and cut the last pass
    assert int(played[1]) >= len(got) - 1 and int(played[2]) >= len(got) // len(expected) - 1, out


def test_bad_options_are_one_line_before_dds_starts(tum_bz2_bag, tmp_path, capsys):
    missing = tmp_path / "missing.bag"
    for argv, message in (([str(missing)], f"bag not found: {missing}"),
                          ([str(tum_bz2_bag), "--topics", RGB, "/nope"], "no topic /nope; the bag has: "
                                                                         "/camera/depth/camera_info"),
                          ([str(tum_bz2_bag), "--start", "30"], "start 30 s is outside the bag, which holds")):
        assert main(["play", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("g3t play: error: ") and message in err and err.count("\n") == 1, err
    for option, value, message in (("--start", "-1", "must be >= 0, got -1"), ("--duration", "0", "must be > 0, got 0"),
                                   ("--rate", "-2", "must be >= 0, got -2")):
        with pytest.raises(SystemExit) as exit_info:
            main(["play", str(tum_bz2_bag), option, value])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.ros
def test_a_topic_that_cannot_be_published_is_an_error_when_asked_for(tum_bz2_bag, ros_env):
    for argv, message in ((["--topics", TUM_TOPICS.tf],
                           "cannot play /tf: type tf/msg/tfMessage has no ROS 2 Python message"),
                          (["--topics", RGB, "--wait-for", DEPTH], f"--wait-for {DEPTH}: not a played topic ({RGB})")):
        proc = play([str(tum_bz2_bag), *argv], ros_env)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 2 and f"g3t play: error: {message}" in err, err
