"""``g3t/places`` messages (issue 27): places -> PointCloud2 -> places exactly, malformed messages
named, and the multi-robot mapper node's handling of them and of its parameters."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rclpy")

from g3t_ros.places.place import Place  # noqa: E402
from g3t_ros.places.words import words_of  # noqa: E402

T0 = 1_600_000_000_123_456_789


def _place(n: int = 500, seed: int = 0) -> Place:
    rng = np.random.default_rng(seed)
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    return Place(T0, 17, rng.normal(size=(n, 3)).astype(np.float32), desc, words_of(desc))


def test_places_round_trip_exactly_and_the_layout_is_as_documented():
    from g3t_ros.ros.places_msg import place_from_msg, place_msg

    place = _place()
    msg = place_msg(place, "robot1/")
    assert msg.header.frame_id == "robot1/g3t_chunk_17" and msg.height == 1 and msg.width == 500
    assert msg.point_step == 48 and len(msg.data) == 48 * 500  # 24,000 bytes of data for 500 keypoints
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("descriptor", 12, 2, 32), ("word0", 44, 4, 1),
        ("word1", 46, 4, 1)]  # FLOAT32 = 7, UINT8 = 2, UINT16 = 4
    back = place_from_msg(msg)
    assert (back.stamp_ns, back.chunk_id) == (T0, 17)
    for name in ("xyz_chunk", "desc", "words"):
        np.testing.assert_array_equal(getattr(back, name), getattr(place, name))
        assert getattr(back, name).dtype == getattr(place, name).dtype
    empty = place_from_msg(place_msg(_place(0)))
    assert empty.count == 0


@pytest.mark.parametrize("case", ["missing field", "short data", "no chunk frame", "wrong words", "nan point",
                                  "big endian", "moved field"])
def test_a_malformed_places_message_is_a_message_error(case):
    from sensor_msgs.msg import PointField

    from g3t_ros.ros.convert import MessageError
    from g3t_ros.ros.places_msg import place_from_msg, place_msg

    msg = place_msg(_place(10))
    data = bytearray(bytes(msg.data))
    if case == "missing field":
        msg.fields = msg.fields[:-1]
    elif case == "short data":
        msg.data = bytes(data[:-1])
    elif case == "no chunk frame":
        msg.header.frame_id = "map"
    elif case == "wrong words":
        data[44] ^= 0xFF
        msg.data = bytes(data)
    elif case == "nan point":
        data[0:4] = np.float32(np.nan).tobytes()
        msg.data = bytes(data)
    elif case == "big endian":
        msg.is_bigendian = True
    elif case == "moved field":
        msg.fields[3] = PointField(name="descriptor", offset=13, datatype=PointField.UINT8, count=32)
    with pytest.raises(MessageError):
        place_from_msg(msg)


@pytest.fixture
def ros_context(ros_domain_id):
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    rclpy.shutdown(context=context)


def _node(context, params: dict):
    from rclpy.parameter import Parameter

    from g3t_ros.ros.fleet_node import FleetMapperNode

    return FleetMapperNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_the_fleet_node_counts_bad_places_and_reports_each_robot(ros_context, tmp_path):
    from g3t_ros.ros.places_msg import place_msg

    node = _node(ros_context, {"robots": ["robot1", "robot2"], "save_dir": str(tmp_path)})
    try:
        bad = place_msg(_place(10))
        bad.fields = bad.fields[:2]
        node._on_places("robot1", bad)
        node._on_places("robot2", place_msg(_place(40)))  # fine, but its chunk never comes: it waits
        assert node._worker.drain(10)
        status = json.loads(json.dumps(node.status()))  # what goes out on g3t/mapper/status
        assert status["places_invalid"] == 1 and status["places_received"] == 1
        assert status["robots"]["robot2"] == dict(status["robots"]["robot2"], merged=False, merged_at_keyframe=None)
        assert status["robots"]["robot1"]["merged"] is True  # the reference
        assert status["merge"]["places_waiting"] == 1 and status["merge"]["matches_accepted"] == 0
        topics = {name for name, _ in node.get_publisher_names_and_types_by_node("mapper_node", node.get_namespace())}
        assert {"/g3t/map", "/g3t/robots/robot2/path", "/g3t/robots/robot2/transform"} <= topics
    finally:
        node.close()
        node.destroy_node()


@pytest.mark.parametrize("params, message", [
    ({"robots": ["robot1", "robot1"]}, "twice"),
    ({"robots": ["prior"]}, "prior"),
    ({"robots": ["1robot"]}, "relative ROS names"),
    ({"robots": ["robot1"], "state_dir": "/tmp/x"}, "state_dir"),
    ({"prior_map": "/nonexistent/run"}, "prior map /nonexistent/run: cannot be read"),
])
def test_bad_fleet_parameters_are_one_clear_error(ros_context, params, message):
    with pytest.raises(ValueError, match=message):
        _node(ros_context, params)


def test_the_fleet_node_with_a_prior_map_relocalises_its_session(ros_context, tmp_path):
    """mapper_node with prior_map alone: this namespace's chunks and places are the session, which
    relocalises against the prior map; save_map writes it as g3t map --prior-map does."""
    from std_srvs.srv import Trigger
    from test_fleet import G_1_2, T0, Scene, chunk

    from g3t_ros.io.trajectory import read_tum_trajectory
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.mapping.robot_graph import from_gravity_axes
    from g3t_ros.ros import convert
    from g3t_ros.ros.places_msg import place_msg

    scene, prior = Scene(), Mapper()
    prior.add_chunk(chunk(0, [T0 + k for k in range(5)]))
    prior.add_places([scene.place(T0 + k, 1) for k in range(5)])
    prior.save(tmp_path / "earlier" / "state")
    node = _node(ros_context, {"prior_map": str(tmp_path / "earlier"), "save_dir": str(tmp_path / "later")})
    try:
        pred = chunk(0, [T0 + 100 + k for k in range(4)])
        for part, msg in (("info", convert.chunk_info_msg(pred)), ("poses", convert.chunk_poses_msg(pred)),
                          ("points", convert.chunk_cloud_msg(pred))):
            node._on_part("session", part, msg)
        for k in range(4):
            node._on_places("session", place_msg(scene.place(T0 + 100 + k, 2)))
        assert node._worker.drain(10)
        status = node.status()
        assert status["robots"]["session"]["merged"] and status["robots"]["prior"]["merged"]
        response = node._on_save(Trigger.Request(), Trigger.Response())
        assert response.success, response.message
    finally:
        node.close()
        node.destroy_node()
    merge = json.loads((tmp_path / "later" / "merge.json").read_text())
    assert merge["localised"] is True and merge["matches"] >= 3
    np.testing.assert_allclose(merge["T_prior_new"], from_gravity_axes(G_1_2), atol=1e-6)
    traj = read_tum_trajectory(tmp_path / "later" / "trajectory.txt")
    np.testing.assert_allclose(traj.T_world_cam[0], from_gravity_axes(G_1_2) @ Mapper.load(
        tmp_path / "later" / "state").trajectory().T_world_cam[0], atol=1e-5)
