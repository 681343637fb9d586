"""Two robots mapped at once without ROS (issue 27), through the pipelines and the fleet that the
nodes run: in one room they merge, in two different rooms they never do, and a false place match
is rejected by the merge gate (or, forced into the robot graph, held by its Cauchy kernel).

Robots as the README's example: the large room, path seeds 1 and 2, started 1.3 m and 90 deg apart
(``g3t synth --room large --path-seed 1 --start -0.6 0.2 0`` and ``--path-seed 2 --start 0.6 -0.3 90``),
10 s each at 30 Hz, 320x240, exact sensor, rgbd backend.
"""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.geometry import simy3

pytestmark = pytest.mark.slow

ROBOTS = ("robot1", "robot2")
COMMON = dict(frames=300, room="large", width=320, height=240)
STARTS = {"robot1": dict(path_seed=1, start=(-0.6, 0.2, 0.0)), "robot2": dict(path_seed=2, start=(0.6, -0.3, 90.0))}


def _map_two(scene_seeds: dict[str, int]):
    from g3t_ros.backends.choice import BackendChoice
    from g3t_ros.inference.pipeline import InferencePipeline
    from g3t_ros.mapping.fleet import Fleet
    from g3t_ros.offline import map_robots
    from g3t_ros.synth import SynthConfig, render_sequence

    choice = BackendChoice(camera="g3t_synth")
    seqs = {r: render_sequence(SynthConfig(seed=scene_seeds[r], **STARTS[r], **COMMON)) for r in ROBOTS}
    pipelines = {r: InferencePipeline(choice.make(choice.camera_preset())) for r in ROBOTS}
    fleet = Fleet(list(ROBOTS))
    gt = map_robots({r: iter(seqs[r]) for r in ROBOTS}, pipelines, fleet)
    return fleet, gt


@pytest.fixture(scope="module")
def one_room():
    return _map_two({"robot1": 2, "robot2": 2})


def _joint(fleet, gt):
    from g3t_ros.eval.metrics import evaluate_jointly

    return evaluate_jointly([(fleet.trajectory(r), gt[r]) for r in ROBOTS], align="se3")


def test_two_robots_in_one_room_merge_and_keep_their_accuracy(one_room):
    from g3t_ros.eval.metrics import evaluate_trajectories

    fleet, gt = one_room
    assert all(fleet.merged(r) for r in ROBOTS)
    alone = {r: evaluate_trajectories(fleet.mappers[r].trajectory(), gt[r], align="se3")["APE_t"] for r in ROBOTS}
    joint = _joint(fleet, gt)
    status = fleet.robot_status("robot2")
    print(f"robot2 merged at its keyframe {status['merged_at_keyframe']} of {status['keyframes']}; "
          f"{fleet.stats['matches_accepted']} matches accepted, rejected {fleet.stats['matches_rejected']}; "
          f"APE_t alone {alone}, merged (one alignment) {joint['APE_t']:.4f} m, per robot "
          f"{[round(p['APE_t'], 4) for p in joint['parts']]}")
    for robot, part in zip(ROBOTS, joint["parts"]):
        assert part["APE_t"] <= max(1.5 * alone[robot], 0.01), (robot, part, alone)
    assert status["merged_at_keyframe"] < status["keyframes"]
    assert fleet.stats["matches_rejected"]["inconsistent"] <= 0.1 * fleet.stats["matches_accepted"]
    pose = status["T_merged_robot"]  # the starts are 90 deg apart; both map frames start at their camera
    assert abs(((pose["yaw_deg"] - 90.0) + 180) % 360 - 180) < 2.0


def test_two_robots_in_two_rooms_never_merge():
    fleet, _ = _map_two({"robot1": 2, "robot2": 5})
    print(f"two rooms: {fleet.stats['candidates_verified']} candidates verified, rejected "
          f"{fleet.stats['matches_rejected']}, pending {fleet.stats['matches_pending']}")
    assert not fleet.merged("robot2") and fleet.stats["matches_accepted"] == 0
    assert fleet.T_merged_robot("robot2") is None
    assert fleet.trajectory("robot2").T_world_cam.shape[0] == fleet.robot_status("robot2")["keyframes"]


def test_a_false_place_match_is_rejected_and_a_forced_one_barely_moves_the_map(one_room):
    """A wrong match (0.5 m and 20 deg off) between the merged robots: the gate rejects it; forced
    into the robot graph as an accepted edge, the Cauchy kernel keeps the robots' transform."""
    import dataclasses

    from g3t_ros.mapping.robot_graph import RobotEdge, solve_frames

    fleet, gt = one_room
    before = _joint(fleet, gt)["APE_t"]
    T = fleet.T_merged_robot("robot2")
    link = fleet._links[len(fleet._links) // 2]
    wrong = dataclasses.replace(link, T_ca_cb=link.T_ca_cb @ simy3.matrix(np.array([0.5, 0.0, 0.0, np.radians(20.0)])))
    rejected = fleet.stats["matches_rejected"]["inconsistent"]
    assert fleet.offer(wrong) == "inconsistent"
    assert fleet.stats["matches_rejected"]["inconsistent"] == rejected + 1
    np.testing.assert_array_equal(fleet.T_merged_robot("robot2"), T)

    edges = [RobotEdge(m.robot_a, m.robot_b, fleet.measure(m)[0]) for m in fleet._links]
    forced = edges + [RobotEdge(wrong.robot_a, wrong.robot_b, fleet.measure(wrong)[0])] * 5  # five copies
    shifts = {}
    for name, kernel in (("cauchy", fleet._noise), ("no kernel", dataclasses.replace(fleet._noise, kernel_param=1e6))):
        frames, _ = solve_frames(list(ROBOTS), forced, True, kernel)
        D = np.linalg.inv(T) @ frames["robot2"]
        shifts[name] = (np.linalg.norm(D[:3, 3]), np.degrees(abs(np.arctan2(D[1, 0], D[0, 0]))))
    print(f"{len(edges)} true edges + 5 copies of a false one (0.5 m, 20 deg): robot2's transform moves "
          f"{shifts['cauchy'][0] * 1000:.1f} mm / {shifts['cauchy'][1]:.2f} deg with the Cauchy kernel, "
          f"{shifts['no kernel'][0] * 1000:.1f} mm / {shifts['no kernel'][1]:.2f} deg without; "
          f"merged APE_t {before:.4f} m")
    assert shifts["cauchy"][0] < 0.25 * shifts["no kernel"][0] and shifts["cauchy"][0] < 0.01
