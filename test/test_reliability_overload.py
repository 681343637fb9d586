"""Overload: the inference node fed 20x faster than its backend can process, over real DDS.

The node (own process) runs ``overload_helpers:SlowBackend`` (0.5 s per chunk; chunks of 2
keyframes overlapping by 1, so one chunk per keyframe: 2 keyframes/s) and receives 320x240
images at 40 Hz for 12 s.  Inputs are ``lossless`` (reliable, keep all) so that every image
reaches the node and every drop is the node's own, counted one.  Checked:

* memory stays bounded: the node's VmRSS after warm-up grows by less than 25 MB (an unbounded
  queue would hold ~110 MB of decoded images by the end);
* the keyframe queue never exceeds ``queue_size`` on ``/diagnostics`` and does fill up;
* drops are counted: queued = processed + dropped + queue length + in flight, at every
  diagnostics sample and exactly at the end;
* the newest data keeps flowing (drop-oldest): every chunk's newest frame lags the newest
  published image by little more than the queue, and the last ``queue_size`` images of the
  burst are all processed;
* the health figures (chunk latency, queue bound) are on ``/diagnostics``.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

T0 = 1_700_000_000_000_000_000
DT = 25_000_000  # 40 Hz
RATE_HZ = 40.0
BURST_S = 12.0
DELAY_S = 0.5
QUEUE_SIZE = 8
H, W = 240, 320
PARAMS = {"backend": "overload_helpers:SlowBackend", "backend_params": json.dumps({"delay_s": DELAY_S}),
          "chunk_size": 2, "overlap": 1, "keyframe_every": 1, "loops": False, "use_depth": False,
          "use_imu": False, "input_qos": "lossless", "intrinsics": [200.0, 200.0, 160.0, 120.0],
          "queue_size": QUEUE_SIZE, "transport_stride": 1}


def vm_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for pid {pid}")


def frame_rgb(k: int) -> np.ndarray:
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[..., 0] = k % 256
    rgb[..., 1] = (np.arange(W) % 256)[None, :]
    rgb[..., 2] = (np.arange(H) % 256)[:, None]
    return rgb


def node_diagnostics(array_msg) -> dict | None:
    for status in array_msg.status:
        if status.name == "g3t_ros: inference_node":
            return {"level": int.from_bytes(status.level, "little") if isinstance(status.level, bytes)
                    else int(status.level), **{kv.key: kv.value for kv in status.values}}
    return None


def test_overload_keeps_memory_bounded_counts_drops_and_keeps_the_newest(ros_env, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from g3t_ros.ros.convert import numpy_to_image
    from g3t_ros.ros.runtime import reliable_qos

    proc = rh.start_node("inference_node", ros_env, tmp_path / "inference.log", PARAMS)
    rclpy.init()
    node = rclpy.create_node("overload_feeder")
    try:
        pub = node.create_publisher(Image, "/camera/rgb/image_color", reliable_qos(50))
        diags, statuses, chunks = [], [], []  # chunks: (images published when it arrived, info)
        published = 0
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, reliable_qos(50))
        node.create_subscription(String, "/g3t/status", statuses.append, reliable_qos(50))
        node.create_subscription(String, "/g3t/chunk/info", lambda m: chunks.append((published, json.loads(m.data))),
                                 reliable_qos(100))
        rh.spin_until(node, lambda: pub.get_subscription_count() > 0 and bool(statuses), 30,
                      "inference_node to connect", [proc])
        rh.spin_for(node, 0.5)

        n_images = int(BURST_S * RATE_HZ)
        stamps = [T0 + k * DT for k in range(n_images)]
        rss = []  # (seconds into the burst, MB)
        start = time.monotonic()
        for k, stamp in enumerate(stamps):
            pub.publish(numpy_to_image(frame_rgb(k), "rgb8", stamp, "cam"))
            published = k + 1
            if k % 10 == 0:
                rss.append((time.monotonic() - start, vm_rss_mb(proc.pid)))
            # pace at RATE_HZ while serving our subscriptions
            due = start + (k + 1) / RATE_HZ
            rh.spin_until(node, lambda: time.monotonic() >= due, 5, "pacing", [proc])  # noqa: B023 (called here)
        burst_s = time.monotonic() - start
        def drained() -> bool:
            s = json.loads(statuses[-1].data) if statuses else {}
            return s.get("images_received") == n_images and s["queue_length"] == 0 and not s["busy"]

        rh.spin_until(node, drained, 30, "the node to drain its queue", [proc])
        rh.spin_for(node, 1.2)  # one more diagnostics period
        final = json.loads(statuses[-1].data)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        rc = rh.stop_node(proc)
    log = (tmp_path / "inference.log").read_text()
    assert rc == 0, log
    assert burst_s < BURST_S * 1.5, f"the feeder could not keep the rate ({burst_s:.1f} s for {BURST_S} s)"

    # Every image arrived and became a queued keyframe; the backend processed ~2 per second.
    assert final["images_received"] == n_images and final["frames_queued"] == n_images, final
    processed, dropped = final["frames_processed"], final["frames_dropped"]
    assert processed <= (burst_s + 10) / DELAY_S + QUEUE_SIZE, final
    assert processed + dropped == n_images, final  # nothing lost uncounted (queue empty, nothing in flight)
    assert dropped >= 0.8 * n_images, final
    assert final["worker_errors"] == 0 and final["backend_failures"] == 0, final

    # /diagnostics: bounded queue, consistent counts, health figures, WARN while dropping.
    samples = [d for d in map(node_diagnostics, diags) if d is not None]
    assert len(samples) >= BURST_S * 0.8, f"{len(samples)} diagnostics samples"
    depths = [int(d["queue_length"]) for d in samples]
    assert max(depths) <= QUEUE_SIZE and max(depths) == QUEUE_SIZE, depths
    for d in samples:
        in_flight = (int(d["frames_queued"]) - int(d["frames_processed"]) - int(d["frames_dropped"])
                     - int(d["queue_length"]))
        assert in_flight in (0, 1), d
        assert int(d["queue_size"]) == QUEUE_SIZE
    last = samples[-1]
    assert int(last["frames_dropped"]) == dropped and last["level"] == 1  # WARN
    assert DELAY_S <= float(last["pipeline_chunk_seconds_last"]) < DELAY_S + 0.5, last
    assert DELAY_S <= float(last["pipeline_chunk_seconds_max"]) < DELAY_S + 1.0, last

    # Drop-oldest: the newest frames are the ones processed.
    index = {s: k for k, s in enumerate(stamps)}
    assert len(chunks) == processed - 1  # each processed keyframe after the first completes a chunk
    # A chunk's newest frame lags the feeder by the queue, the frame in flight and one prediction
    # (with 0.25 s for delivery), however long the burst (480 images; keeping the oldest frames
    # instead would let the lag grow to hundreds): typically, and within 1 s more of scheduling
    # jitter on a loaded 2-core machine for every chunk.
    lags = [published_then - 1 - index[info["stamps"][-1]] for published_then, info in chunks
            if published_then < n_images]  # during the burst
    assert np.median(lags) <= QUEUE_SIZE + 1 + (DELAY_S + 0.25) * RATE_HZ, lags
    assert max(lags) <= QUEUE_SIZE + 1 + (DELAY_S + 1.25) * RATE_HZ, lags
    processed_stamps = {s for _, info in chunks for s in info["stamps"]}
    assert set(stamps[-QUEUE_SIZE:]) <= processed_stamps
    assert chunks[-1][1]["stamps"][-1] == stamps[-1]

    # Memory: no growth beyond a small margin after warm-up (first 3 s).
    warm = [mb for t, mb in rss if t >= 3.0]
    print(f"overload: {n_images} images in {burst_s:.1f} s, {processed} processed, {dropped} dropped, "
          f"queue max {max(depths)}/{QUEUE_SIZE}, VmRSS {warm[0]:.0f} -> max {max(warm):.0f} MB")
    assert warm and max(warm) - warm[0] < 25.0, rss


def test_mapper_diagnostics_carry_its_health_figures(ros_env, tmp_path):
    """Known outcomes on /diagnostics: 3 exact chunks, a scrambled one (3 alignments rejected,
    mapped as a new segment), a loop chunk touching chunk 0 only (rejected) and one joining
    chunks 0 and 2 (accepted)."""
    import dataclasses

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    chunks, _, _ = rh.scene_chunks()  # frames 0-3, 3-6, 6-9
    whole = rh.scene_chunks(size=10)[0][0]  # frames 0-9 in the frame of camera 0

    def subset(chunk_id, kind, frames):
        return dataclasses.replace(whole, chunk_id=chunk_id, kind=kind, stamps=whole.stamps[frames],
                                   points=whole.points[frames], conf=whole.conf[frames], colors=whole.colors[frames],
                                   T_chunk_cam=whole.T_chunk_cam[frames], R_grav_cam=whole.R_grav_cam[frames],
                                   intrinsics=whole.intrinsics[frames]).validate()

    rng = np.random.default_rng(0)
    scrambled = dataclasses.replace(chunks[1], chunk_id=10,
                                    points=rng.uniform(-3, 3, chunks[1].points.shape).astype(np.float32))
    feed = chunks + [scrambled, subset(11, "loop", [0, 1]), subset(12, "loop", [0, 1, 8, 9])]
    proc = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log",
                         {"save_dir": str(tmp_path / "saved"), "queue_size": 20})
    rclpy.init()
    node = rclpy.create_node("chunk_feeder")
    try:
        pubs = rh.chunk_publishers(node)
        diags = []
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, reliable_qos(10))
        rh.spin_until(node, lambda: all(p.get_subscription_count() for p in pubs.values()) and diags, 30,
                      "mapper_node to connect", [proc])
        for pred in feed:
            pubs["info"].publish(convert.chunk_info_msg(pred))
            pubs["poses"].publish(convert.chunk_poses_msg(pred))
            pubs["points"].publish(convert.chunk_cloud_msg(pred))
            rh.spin_for(node, 0.3)  # in order: the scrambled and loop chunks come after their neighbours

        def mapper_diag():
            for array in reversed(diags):
                for status in array.status:
                    if status.name == "g3t_ros: mapper_node":
                        return {kv.key: kv.value for kv in status.values}
            return {}

        rh.spin_until(node, lambda: mapper_diag().get("chunks_received") == "6"
                      and mapper_diag().get("queue_length") == "0" and mapper_diag().get("busy") == "False",
                      30, "6 chunks handled on /diagnostics", [proc])
        d = mapper_diag()
    finally:
        node.destroy_node()
        rclpy.shutdown()
        rc = rh.stop_node(proc)
    assert rc == 0, (tmp_path / "mapper.log").read_text()
    assert int(d["chunks_mapped"]) == 5 and int(d["chunks_rejected"]) == 1 and int(d["chunks_dropped"]) == 0, d
    assert int(d["mapper_alignments_rejected"]) == 3, d
    assert int(d["mapper_loops_accepted"]) == 1 and int(d["mapper_loops_rejected"]) == 1, d
    assert int(d["mapper_segments"]) == 2, d  # the scrambled chunk stands alone
    assert int(d["queue_size"]) == 20
    assert 0.0 < float(d["chunk_seconds_last"]) <= float(d["chunk_seconds_max"]) < 10.0, d
