"""Restarts over real DDS: ``kill -9`` of mapper_node or inference_node in the middle of a stream,
then a restart on the same state directory; nothing is lost and the results equal an
uninterrupted run's."""
from __future__ import annotations

import signal

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402
from test_reliability_restarts import CONFIG, DT, MS, T0, exact_frames  # noqa: E402

from g3t_ros.mapping.mapper import Mapper  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

INFERENCE = {"backend": "ros_helpers:ExactBackend", "chunk_size": 4, "overlap": 2, "keyframe_every": 1,
             "loops": False, "input_qos": "lossless", "transport_stride": 1, "depth_tolerance_s": 0.01,
             "chunk_history": 20}
FRAMES, KILL_AFTER_FRAME = 26, 11


def publish_frames(feeder, ks) -> None:
    for k in ks:
        stamp = T0 + k * DT
        first = T0 - 40 * MS if k == 0 else stamp - DT + 70 * MS  # IMU stamps keep increasing
        for t in range(first, stamp + 70 * MS, 10 * MS):
            feeder.publish_imu(t)
        feeder.publish_depth(k, stamp + 4 * MS)
        feeder.publish_image(k, stamp)
        rh.spin_for(feeder.node, 0.01)


def test_kill_9_of_the_mapper_mid_stream_resumes_with_nothing_lost(ros_env, tmp_path):
    """inference_node, mapper A (state_dir, snapshot every 2 chunks) and mapper B (uninterrupted)
    in their own processes, one camera stream: A is killed with SIGKILL after a few chunks, the
    stream goes on while it is down, A restarts on the same state directory.  Both then save:
    trajectories and maps must be the same."""
    import json

    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from g3t_ros.io.ply import read_ply
    from g3t_ros.io.trajectory import read_tum_trajectory
    from g3t_ros.ros.runtime import reliable_qos

    a_params = {"state_dir": str(tmp_path / "state_a"), "save_dir": str(tmp_path / "saved_a"), "snapshot_every": 2}
    b_params = {"save_dir": str(tmp_path / "saved_b")}
    b_remaps = {"__node": "mapper_b", "/g3t/mapper/status": "/g3t/mapper_b/status"}
    inf = rh.start_node("inference_node", ros_env, tmp_path / "inference.log", INFERENCE)
    a = rh.start_node("mapper_node", ros_env, tmp_path / "mapper_a.log", a_params)
    b = rh.start_node("mapper_node", ros_env, tmp_path / "mapper_b.log", b_params, b_remaps)
    feeder = rh.FrameFeeder("restart_feeder")
    status = {"a": [], "b": []}
    last = lambda key: json.loads(status[key][-1].data) if status[key] else {}  # noqa: E731
    feeder.node.create_subscription(String, "/g3t/mapper/status", status["a"].append, reliable_qos(10))
    feeder.node.create_subscription(String, "/g3t/mapper_b/status", status["b"].append, reliable_qos(10))

    def save(name, proc):
        client = feeder.node.create_client(Trigger, f"/{name}/save_map")
        rh.spin_until(feeder.node, client.service_is_ready, 20, f"{name}/save_map", [proc])
        future = client.call_async(Trigger.Request())
        rh.spin_until(feeder.node, future.done, 60, f"{name}/save_map to return", [proc])
        assert future.result().success, future.result().message

    try:
        feeder.wait_connected(inf)
        rh.spin_until(feeder.node, lambda: last("a") and last("b"), 30, "both mappers up", [a, b])
        feeder.publish_info()
        publish_frames(feeder, range(KILL_AFTER_FRAME + 1))
        rh.spin_until(feeder.node, lambda: last("a").get("chunks_mapped", 0) >= 3, 30, "mapper A to map 3 chunks",
                      [inf, a, b])
        a.send_signal(signal.SIGKILL)
        a.wait(timeout=10)
        mapped_before_kill = last("a")["chunks_mapped"]
        assert list((tmp_path / "state_a" / "snapshots").iterdir()), "no snapshot written before the kill"

        publish_frames(feeder, range(KILL_AFTER_FRAME + 1, FRAMES))  # the stream goes on while A is down
        rh.spin_until(feeder.node, lambda: feeder.status().get("images_received") == FRAMES, 30, "every image", [inf])
        total = feeder.flush(inf)["chunks_published"]
        assert total == 12
        rh.spin_until(feeder.node, lambda: last("b").get("chunks_mapped") == total, 60, "mapper B to map every chunk",
                      [inf, b])
        assert total - mapped_before_kill >= 5  # A missed these while down

        status["a"].clear()
        a = rh.start_node("mapper_node", ros_env, tmp_path / "mapper_a2.log", a_params)
        rh.spin_until(feeder.node, lambda: last("a").get("mapper_chunks") == total, 60,
                      "restarted mapper A to hold every chunk", [inf, a, b])
        resumed = last("a")
        assert resumed["state_snapshot_seq"] >= 2 and resumed["chunks_redelivered"] >= 1, resumed
        assert resumed["chunks_mapped"] == total - resumed["state_recovered_chunks"], resumed
        assert resumed["chunks_dropped"] == resumed["worker_errors"] == last("b")["mapper_duplicates"] == 0
        save("mapper_node", a)
        save("mapper_b", b)
    finally:
        feeder.close()
        codes = [rh.stop_node(p) for p in (a, b, inf)]
    assert codes == [0, 0, 0], [(tmp_path / f).read_text()[-2000:] for f in ("mapper_a2.log", "mapper_b.log")]

    ta, tb = (read_tum_trajectory(tmp_path / d / "trajectory.txt") for d in ("saved_a", "saved_b"))
    np.testing.assert_array_equal(ta.stamps_ns, T0 + DT * np.arange(FRAMES))
    np.testing.assert_array_equal(ta.stamps_ns, tb.stamps_ns)
    np.testing.assert_allclose(ta.T_world_cam, tb.T_world_cam, atol=1e-6, rtol=0)
    (xa, ca), (xb, cb) = (read_ply(tmp_path / d / "map.ply") for d in ("saved_a", "saved_b"))
    assert len(xa) == len(xb) > 1000
    np.testing.assert_allclose(xa, xb, atol=1e-5, rtol=0)
    np.testing.assert_array_equal(ca, cb)


def test_kill_9_of_the_inference_node_resumes_its_chunks(ros_env, tmp_path):
    """inference_node (state_dir) is killed with SIGKILL right after its 4th chunk and restarted;
    the stream goes on.  Chunk ids and frames continue exactly as in an uninterrupted run, and the
    mapper (running throughout) ends with one connected map equal to the offline result."""
    import json

    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.inference.resume import load_resume_point
    from g3t_ros.io.trajectory import read_tum_trajectory
    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    params = dict(INFERENCE, state_dir=str(tmp_path / "state_inf"))
    resume_file = tmp_path / "state_inf" / "inference_resume.npz"
    inf = rh.start_node("inference_node", ros_env, tmp_path / "inference.log", params)
    mapper = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log", {"save_dir": str(tmp_path / "saved")})
    feeder = rh.FrameFeeder("restart_feeder")
    mapper_status = []
    feeder.node.create_subscription(String, "/g3t/mapper/status", mapper_status.append, reliable_qos(10))
    last = lambda: json.loads(mapper_status[-1].data) if mapper_status else {}  # noqa: E731
    try:
        feeder.wait_connected(inf)
        rh.spin_until(feeder.node, lambda: last(), 30, "mapper up", [mapper])
        feeder.publish_info()
        publish_frames(feeder, range(10))  # chunks 0..3 end at frames 3, 5, 7, 9
        rh.spin_until(feeder.node, lambda: len(feeder.got["info"]) == 4 and resume_file.exists()
                      and load_resume_point(resume_file)[0] == 4, 30, "4 chunks and their resume point", [inf])
        inf.send_signal(signal.SIGKILL)
        inf.wait(timeout=10)

        inputs = ("image", "depth", "info", "imu")
        before = {k: feeder.pub[k].get_subscription_count() for k in inputs}  # DDS keeps the dead node ~20 s
        inf = rh.start_node("inference_node", ros_env, tmp_path / "inference2.log", params)
        feeder.got["status"].clear()
        rh.spin_until(feeder.node, lambda: all(feeder.pub[k].get_subscription_count() > before[k] for k in inputs)
                      and feeder.got["status"], 30, "the restarted inference_node to connect", [inf])
        rh.spin_for(feeder.node, 0.5)
        feeder.publish_info()
        publish_frames(feeder, range(10, FRAMES))
        rh.spin_until(feeder.node, lambda: feeder.status().get("images_received") == FRAMES - 10, 30, "every image",
                      [inf])
        feeder.flush(inf)
        rh.spin_until(feeder.node, lambda: last().get("chunks_mapped") == 12, 60, "12 chunks mapped", [inf, mapper])
        client = feeder.node.create_client(Trigger, "/mapper_node/save_map")
        rh.spin_until(feeder.node, client.service_is_ready, 20, "save_map", [mapper])
        future = client.call_async(Trigger.Request())
        rh.spin_until(feeder.node, future.done, 60, "save_map to return", [mapper])
        assert future.result().success
        final = last()
    finally:
        feeder.close()
        codes = [rh.stop_node(p) for p in (inf, mapper)]
    assert codes == [0, 0]
    assert "resumed from" in (tmp_path / "inference2.log").read_text()

    config = PipelineConfig(chunk_size=4, overlap=2, keyframe_every=1, loops=False)
    ref = InferencePipeline(rh.ExactBackend(), config)
    frames = exact_frames(FRAMES)
    expected = [c for f in frames for c in ref.push(f)] + ref.flush()
    got = [convert.chunk_from_messages(*m) for m in zip(feeder.got["points"], feeder.got["poses"], feeder.got["info"])]
    assert [c.chunk_id for c in got] == [c.chunk_id for c in expected] == list(range(12))
    for a, b in zip(got, expected):
        np.testing.assert_array_equal(a.stamps, b.stamps)
        np.testing.assert_allclose(a.points, b.points, atol=0, rtol=0, equal_nan=True)
    assert final["mapper_segments"] == 1 and final["mapper_duplicates"] == 0, final
    offline = Mapper(CONFIG)
    for pred in got:
        offline.add_chunk(pred)
    offline.optimize()
    traj = read_tum_trajectory(tmp_path / "saved" / "trajectory.txt")
    np.testing.assert_array_equal(traj.stamps_ns, T0 + DT * np.arange(FRAMES))
    np.testing.assert_allclose(traj.T_world_cam, offline.trajectory().T_world_cam, atol=1e-6)
