"""Two robots, one map, over DDS (issue 27): each robot's own namespaced pipeline into ONE mapper.

For each of ``/robot1`` and ``/robot2``: ``inference_node`` (``-r __ns:=/robotN -p
frame_prefix:=robotN/``) fed by its own ``g3t play`` (``--ros-args -r __ns:=/robotN``) of its own
synthetic sequence; one ``mapper_node`` at the root with ``-p robots:=[robot1, robot2]``.  The
robots walk the README's two paths through the large room (path seeds 1 and 2, started 1.3 m and
90 deg apart, 10 s at 30 Hz, 320x240), which later see the same part of the room; their sequences
share their start stamp.

Asserted: robot2 is merged into robot1's map, and a subscriber learns of it as the README says
(the latched ``/g3t/robots/robot2/transform`` gets a message map -> robot2/map, its path's frame
turns to ``map``, the status says merged with the keyframe); the merged trajectories, evaluated
against ground truth with ONE alignment, are per robot within 1.5x (or 0.01 m) of that robot
mapped alone (its own mapper, saved in robots/<robot>/state).
"""
from __future__ import annotations

import json
import pathlib
import sys

import pytest

pytest.importorskip("rclpy")

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BIN = pathlib.Path(sys.executable).parent
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config" / "g3t.yaml"
ROBOTS = ("robot1", "robot2")
STARTS = {"robot1": dict(path_seed=1, start=(-0.6, 0.2, 0.0)), "robot2": dict(path_seed=2, start=(0.6, -0.3, 90.0))}
FRAMES = 300


@pytest.fixture(scope="module")
def sequences(tmp_path_factory) -> dict[str, pathlib.Path]:
    from g3t_ros.synth import SynthConfig
    from g3t_ros.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("fleet")
    return {robot: write_dataset(root / robot, SynthConfig(frames=FRAMES, seed=2, room="large", width=320,
                                                           height=240, **STARTS[robot])).bag for robot in ROBOTS}


def test_two_robots_over_dds_merge_into_one_map(sequences, ros_env, tmp_path):
    import rclpy
    import ros_helpers as rh
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Path
    from std_msgs.msg import String

    from g3t_ros.eval.metrics import evaluate_jointly, evaluate_trajectories
    from g3t_ros.io.trajectory import read_tum_trajectory
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.ros.runtime import reliable_qos

    save = tmp_path / "merged"
    procs = [rh.start_process([str(BIN / "mapper_node"), "--ros-args", "--params-file", str(CONFIG), "-p",
                     "robots:=[robot1, robot2]", "-p", f"save_dir:={save}"], ros_env, tmp_path / "mapper.log")]
    for robot in ROBOTS:
        procs.append(rh.start_process([str(BIN / "inference_node"), "--ros-args", "--params-file", str(CONFIG), "-r",
                             f"__ns:=/{robot}", "-p", f"frame_prefix:={robot}/"], ros_env,
                            tmp_path / f"{robot}_inference.log"))
    rclpy.init()
    node = rclpy.create_node("fleet_test")
    transforms, paths, statuses = [], [], []
    node.create_subscription(TransformStamped, "/g3t/robots/robot2/transform", transforms.append,
                             reliable_qos(1, latched=True))
    node.create_subscription(Path, "/g3t/robots/robot2/path", paths.append, reliable_qos(1, latched=True))
    node.create_subscription(String, "/g3t/mapper/status", lambda m: statuses.append(json.loads(m.data)), 50)
    try:
        players = [rh.start_process([str(BIN / "g3t"), "play", str(sequences[robot]), "--rate", "0.5", "--wait-for",
                           "/camera/rgb/image_color", "/camera/depth/image", "/imu", "--ros-args", "-r",
                           f"__ns:=/{robot}"], ros_env, tmp_path / f"{robot}_play.log") for robot in ROBOTS]
        for player, robot in zip(players, ROBOTS):
            assert player.wait(timeout=300) == 0, (tmp_path / f"{robot}_play.log").read_text()[-2000:]
        for robot in ROBOTS:
            rh.trigger(node, f"/{robot}/inference_node/flush", procs)
        saved = rh.trigger(node, "/mapper_node/save_map", procs)
        rh.spin_until(node, lambda: bool(transforms) and bool(statuses) and statuses[-1]["robots"]["robot2"]["merged"],
                      30, "robot2's transform", procs)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for proc in procs:
            rh.stop_node(proc, timeout=20)
    logs = {p.name: p.read_text()[-3000:] for p in tmp_path.glob("*.log")}

    report = json.loads((save / "merge.json").read_text())
    status = report["robots"]["robot2"]
    assert status["merged"], (report, logs["mapper.log"])
    assert transforms[-1].header.frame_id == "map" and transforms[-1].child_frame_id == "robot2/map"
    assert paths[-1].header.frame_id == "map"
    first_merged = next(s for s in statuses if s["robots"]["robot2"]["merged"])
    assert first_merged["robots"]["robot2"]["merged_at_keyframe"] == status["merged_at_keyframe"]
    gt = {r: read_tum_trajectory(sequences[r].parent / "groundtruth.txt") for r in ROBOTS}
    merged = {r: read_tum_trajectory(save / "robots" / r / "trajectory.txt") for r in ROBOTS}
    alone = {r: evaluate_trajectories(Mapper.load(save / "robots" / r / "state").trajectory(), gt[r],
                                      align="se3")["APE_t"] for r in ROBOTS}
    joint = evaluate_jointly([(merged[r], gt[r]) for r in ROBOTS], align="se3")
    print(f"{saved}; robot2 merged at its keyframe {status['merged_at_keyframe']} of {status['keyframes']} "
          f"({report['matches_accepted']} matches accepted, rejected {report['matches_rejected']}); APE_t alone "
          f"{ {r: round(v, 4) for r, v in alone.items()} }, merged with one alignment {joint['APE_t']:.4f} m, "
          f"per robot {[round(p['APE_t'], 4) for p in joint['parts']]}")
    for robot, part in zip(ROBOTS, joint["parts"]):
        assert part["APE_t"] <= max(1.5 * alone[robot], 0.01), (robot, part, alone)
    assert len(merged["robot2"]) == status["keyframes"] and status["keyframes"] >= 0.95 * FRAMES / 5
