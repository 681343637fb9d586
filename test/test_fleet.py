"""The merge layer (issue 27): robots' mappers merged by place matching, with known answers.

Two robots see the same scene points; robot 2's chunk frame is robot 1's turned by a known yaw and
shifted.  Their places (the points in each chunk frame, the same descriptor for the same point)
must merge robot 2 with exactly that transform, only once enough independent matches agree, and
later matches that disagree must be rejected and counted.
"""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.geometry import simy3
from g3t_ros.mapping.fleet import Fleet, FleetRobot, PlaceLink, UnknownRobotError
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.mapping.robot_graph import from_gravity_axes, to_gravity_axes
from g3t_ros.places.place import Place
from g3t_ros.places.words import words_of

T0 = 1_600_000_000_000_000_000
G_1_2 = simy3.matrix(np.array([1.0, 0.1, -0.5, np.radians(60.0)]))  # robot 2's chunk frame in robot 1's


def chunk(chunk_id: int, stamps: list[int], seed: int = 0, metric: bool = True) -> ChunkPrediction:
    """A gravity-frame chunk of still cameras at the chunk origin, 4x4-pixel pointmaps."""
    n = len(stamps)
    rng = np.random.default_rng(seed)
    points = (rng.uniform(-1, 1, (n, 4, 4, 3)) + [0, 0, 3]).astype(np.float32)
    return ChunkPrediction(chunk_id, "sequential", np.array(stamps, np.int64), "gravity", points,
                           np.ones((n, 4, 4), np.float32), np.full((n, 4, 4, 3), 128, np.uint8),
                           np.tile(np.eye(4), (n, 1, 1)), np.tile(np.eye(3), (n, 1, 1)),
                           np.tile(np.diag([100.0, 100.0, 1.0]), (n, 1, 1)), metric=metric)


class Scene:
    """Scene points (robot 1's chunk frame) with one ORB descriptor each; ``place`` gives the place a
    keyframe of either robot makes of a subset of them."""

    def __init__(self, n: int = 600, seed: int = 1):
        rng = np.random.default_rng(seed)
        self.X = rng.uniform([-3, -1, 1], [3, 1, 6], (n, 3))
        self.desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
        self.rng = rng

    def place(self, stamp: int, robot: int, chunk_id: int = 0, subset: int = 300,
              G_1_r: np.ndarray = G_1_2) -> Place:
        idx = self.rng.choice(len(self.X), subset, replace=False)
        X = self.X[idx] if robot == 1 else (np.linalg.inv(G_1_r) @ np.c_[self.X[idx], np.ones(subset)].T).T[:, :3]
        desc = self.desc[idx]
        return Place(stamp, chunk_id, X.astype(np.float32), desc, words_of(desc))


def two_robots(**merge) -> Fleet:
    fleet = Fleet(["robot1", "robot2"], merge_config=MergeConfig(**merge))
    for r in ("robot1", "robot2"):
        assert fleet.add_chunk(r, chunk(0, [T0 + k for k in range(5)])).accepted
    return fleet


def test_a_known_transform_is_recovered_once_enough_matches_agree():
    scene, fleet = Scene(), two_robots()
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(5)])
    fleet.add_places("robot2", [scene.place(T0 + 0, 2), scene.place(T0 + 1, 2)])
    assert not fleet.merged("robot2") and fleet.T_merged_robot("robot2") is None
    assert fleet.stats["matches_pending"] >= 2 and fleet.stats["matches_accepted"] == 0
    status = fleet.robot_status("robot2")
    assert status["merged"] is False and status["merged_at_keyframe"] is None
    fleet.add_places("robot2", [scene.place(T0 + 2, 2)])
    assert fleet.merged("robot2") and fleet.robot_status("robot2")["merged_at_keyframe"] == 5
    # both map frames are their first gravity frame turned z-up, so T_merged_robot is G_1_2 in map axes
    np.testing.assert_allclose(fleet.T_merged_robot("robot2"), from_gravity_axes(G_1_2), atol=1e-6)
    np.testing.assert_allclose(to_gravity_axes(fleet.T_merged_robot("robot2")), G_1_2, atol=1e-6)
    assert fleet.robot_status("robot2")["T_merged_robot"]["yaw_deg"] == pytest.approx(-60.0, abs=1e-4)
    traj1, traj2 = fleet.trajectory("robot1"), fleet.trajectory("robot2")
    np.testing.assert_allclose(traj2.T_world_cam[0], from_gravity_axes(G_1_2) @ traj1.T_world_cam[0], atol=1e-6)
    xyz, _ = fleet.map_cloud()
    assert len(xyz) > len(fleet.mappers["robot1"].map_cloud()[0])  # both robots' points


def test_later_inconsistent_matches_are_rejected_and_counted():
    scene, fleet = Scene(), two_robots()
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(5)])
    fleet.add_places("robot2", [scene.place(T0 + k, 2) for k in range(4)])
    T = fleet.T_merged_robot("robot2")
    accepted = fleet.stats["matches_accepted"]
    wrong = simy3.matrix(np.array([0.0, 0.0, 0.8, 0.3]))  # 0.8 m and 17 deg off the true chunk-to-chunk transform
    link = PlaceLink("robot2", T0 + 4, 0, "robot1", T0 + 4, 0, np.linalg.inv(G_1_2) @ wrong, np.zeros(3), 100)
    assert fleet.offer(link) == "inconsistent"
    assert fleet.stats["matches_rejected"]["inconsistent"] == 1 and fleet.stats["matches_accepted"] == accepted
    np.testing.assert_array_equal(fleet.T_merged_robot("robot2"), T)
    # a place of robot 2 that its own geometry contradicts: seen through another transform
    bad = scene.place(T0 + 4, 2, G_1_r=simy3.matrix(np.array([1.5, 0.1, -0.5, np.radians(75.0)])))
    fleet.add_places("robot2", [bad])
    assert fleet.stats["matches_rejected"]["inconsistent"] >= 2
    np.testing.assert_array_equal(fleet.T_merged_robot("robot2"), T)


def test_matches_that_disagree_with_each_other_never_merge():
    scene, fleet = Scene(), two_robots()
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(5)])
    for k, yaw in enumerate((60.0, 80.0, 100.0, 120.0)):  # each keyframe of robot 2 tells another story
        fleet.add_places("robot2", [scene.place(T0 + k, 2, G_1_r=simy3.matrix(np.array([1.0, 0.1, -0.5,
                                                                                         np.radians(yaw)])))])
    assert not fleet.merged("robot2") and fleet.stats["matches_accepted"] == 0
    assert fleet.stats["matches_pending"] >= 4


def test_places_wait_for_their_chunk_and_unknown_robots_are_named():
    scene, fleet = Scene(), two_robots(merge_min_matches=1)
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(3)])
    fleet.add_places("robot2", [scene.place(T0 + 10, 2, chunk_id=1)])  # its chunk is not mapped yet
    assert fleet.stats["places_waiting"] == 1 and not fleet.merged("robot2")
    fleet.add_chunk("robot2", chunk(1, [T0 + 4, T0 + 10]))
    assert fleet.stats["places_waiting"] == 0 and fleet.merged("robot2")
    fleet.add_places("robot2", [scene.place(T0 + 20, 2, chunk_id=7)])
    bad = chunk(7, [T0 + 20])
    bad.conf = bad.conf[:, :2]  # invalid: the chunk is rejected, its place orphaned
    assert not fleet.add_chunk("robot2", bad).accepted
    assert fleet.stats["places_orphaned"] == 1
    with pytest.raises(UnknownRobotError, match="robot3"):
        fleet.add_chunk("robot3", chunk(0, [T0]))
    with pytest.raises(UnknownRobotError):
        FleetRobot(fleet, "robot3")
    with pytest.raises(ValueError, match="distinct"):
        Fleet(["a", "a"])


def test_reset_keeps_the_prior_and_forgets_the_session():
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.mapping.sessions import PRIOR, SESSION, prior_session

    scene, prior = Scene(), Mapper()
    prior.add_chunk(chunk(0, [T0 + k for k in range(5)]))
    prior.add_places([scene.place(T0 + k, 1) for k in range(5)])
    fleet = prior_session(prior, Mapper())
    assert fleet.stats["places_indexed"] == 5  # the prior's places are indexed at once
    session = FleetRobot(fleet, SESSION)
    session.add_chunk(chunk(0, [T0 + 100 + k for k in range(4)]))
    session.add_places([scene.place(T0 + 100 + k, 2) for k in range(4)])
    assert fleet.merged(SESSION)
    np.testing.assert_allclose(fleet.T_merged_robot(SESSION), from_gravity_axes(G_1_2), atol=1e-6)
    fleet.reset()
    assert not fleet.merged(SESSION) and len(fleet.mappers[SESSION].store) == 0
    assert len(fleet.mappers[PRIOR].store) == 1 and fleet.stats["places_indexed"] == 5


def test_a_false_match_waiting_before_the_merge_is_rejected_when_the_true_ones_agree():
    scene, fleet = Scene(), two_robots()
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(5)])
    false = scene.place(T0 + 3, 2, G_1_r=simy3.matrix(np.array([2.0, 0.1, 1.0, np.radians(150.0)])))
    fleet.add_places("robot2", [false])  # verified (its own geometry is consistent), but wrong
    assert fleet.stats["matches_pending"] >= 1 and not fleet.merged("robot2")
    fleet.add_places("robot2", [scene.place(T0 + k, 2) for k in range(3)])
    assert fleet.merged("robot2") and fleet.stats["matches_pending"] == 0
    assert fleet.stats["matches_rejected"]["inconsistent"] >= 1
    np.testing.assert_allclose(fleet.T_merged_robot("robot2"), from_gravity_axes(G_1_2), atol=1e-6)


def test_non_metric_robots_merge_with_their_scale():
    """Network backends' maps are not metric: 5 DoF, the scale between the robots recovered too."""
    G = simy3.matrix(np.array([1.0, 0.1, -0.5, np.radians(60.0), np.log(1.3)]))
    scene, fleet = Scene(), Fleet(["robot1", "robot2"])
    for r in ("robot1", "robot2"):
        assert fleet.add_chunk(r, chunk(0, [T0 + k for k in range(5)], metric=False)).accepted
    fleet.add_places("robot1", [scene.place(T0 + k, 1) for k in range(5)])
    fleet.add_places("robot2", [scene.place(T0 + k, 2, G_1_r=G) for k in range(4)])
    assert fleet.merged("robot2")
    np.testing.assert_allclose(fleet.T_merged_robot("robot2"), from_gravity_axes(G), atol=1e-6)
    assert fleet.robot_status("robot2")["T_merged_robot"]["scale"] == pytest.approx(1.3, abs=1e-6)
