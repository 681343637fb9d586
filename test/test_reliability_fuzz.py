"""Issue 8 section 3: bad input, fuzzed.

A matrix of malformed inputs for every input the nodes accept: colour Image / CompressedImage,
depth, CameraInfo and Imu (inference_node), the three chunk messages (mapper_node), checkpoint
files (network backends, inference_node start-up) and bag files (``g3t replay``).

The message cases run in this process: a node is built with rclpy (this test's ROS_DOMAIN_ID)
and its subscription callbacks are called directly, good messages before and after the bad ones.
Every case must (1) count the bad input under a named counter, (2) log a warning naming it,
(3) leave the node working: the good messages after it are processed exactly as without it.
One test per node also sends a burst of bad messages over DDS to the node in its own process and
checks through its status topic that it is alive and produces output afterwards.

The number of cases is the number of collected tests (``pytest --collect-only -q``).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_helpers as rh  # noqa: E402

T0 = 1_700_000_000_000_000_000
DT = 33_333_333
MS = 1_000_000
FAR_FUTURE = 2_100_000_000 * 1_000_000_000  # 2036-07, near the end of builtin_interfaces/Time (int32 s)
H, W = 24, 32
INFERENCE_PARAMS = {"backend": "test_reliability_fuzz:DepthOptionalBackend", "chunk_size": 3, "overlap": 1, "keyframe_every": 1,
                    "loops": False, "transport_stride": 1, "depth_tolerance_s": 0.01, "imu_window_s": 0.02,
                    "pairing_timeout_s": 0.5}
GOOD_BEFORE, GOOD_AFTER = 3, 4  # good frames fed before and after the bad input


class DepthOptionalBackend(rh.ExactBackend):
    """ExactBackend that takes frames without depth (their points are NaN, conf 0)."""

    def predict(self, frames, chunk_id, kind="sequential"):
        import dataclasses

        frames = [f if f.depth is not None else dataclasses.replace(f, depth=np.full(f.size_hw, np.nan, np.float32))
                  for f in frames]
        return super().predict(frames, chunk_id, kind)


class LogRecorder:
    """Stands in for a node's logger in its CountingWarner: records each warning, then logs it."""

    def __init__(self, logger):
        self._logger, self.lines = logger, []

    def warning(self, text):
        self.lines.append(text)
        self._logger.warning(text)


@pytest.fixture
def ros_context(ros_domain_id):
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    rclpy.shutdown(context=context)


def make_node(cls, context, params: dict):
    from rclpy.parameter import Parameter

    node = cls(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    log = LogRecorder(node._skip._logger)
    node._skip._logger = log
    return node, log


def close_node(node):
    node.close()
    node.destroy_node()


# ---------------------------------------------------------------------- inference_node inputs

def stamp_of(k: int) -> int:
    return T0 + k * DT


def good_image(k: int, transport: str = "raw"):
    from g3t_ros.ros import convert

    if transport == "raw":
        return convert.numpy_to_image(rh.test_rgb(k), "rgb8", stamp_of(k), "cam")
    return convert.numpy_to_compressed(rh.test_rgb(k), stamp_of(k), "cam", fmt="png")


def good_depth(k: int):
    from g3t_ros.ros.convert import numpy_to_image

    return numpy_to_image(rh.test_depth(k), "32FC1", stamp_of(k), "cam")


def imu_msg(stamp: int, accel=(0.0, 0.0, 9.81)):
    from sensor_msgs.msg import Imu

    from g3t_ros.ros.convert import make_header

    msg = Imu(header=make_header(stamp, "imu"))
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = map(float, accel)
    return msg


def with_stamp(msg, stamp_ns: int):
    from g3t_ros.ros.convert import ns_to_stamp

    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


def feed_good(node, ks):
    """Frame k: IMU samples every 10 ms from 20 ms before to 20 ms after it, camera_info, depth, image."""
    for k in ks:
        feed_imu(node, k)
        node._on_camera_info(camera_info())
        node._on_depth(good_depth(k))
        node._on_image(good_image(k, node._fuzz_transport))


def flush(node) -> dict:
    from std_srvs.srv import Trigger

    response = node._on_flush(Trigger.Request(), Trigger.Response())
    assert response.success
    return json.loads(response.message)


def check_chunks_cover(node, ks, without_depth=frozenset()):
    """The published sequential chunks hold exactly frames ``ks``, each with its own depth and
    colours (frames in ``without_depth``: no valid point)."""
    got = node._fuzz_chunks
    stamps = sorted({int(s) for pred in got for s in pred.stamps})
    assert stamps == [stamp_of(k) for k in ks]
    for pred in got:
        for i, s in enumerate(pred.stamps):
            k = (int(s) - T0) // DT
            if k in without_depth:
                assert not pred.conf[i].any()
            else:
                z = np.float32(1.0 + 0.01 * k + 0.001 * 10)  # test_depth at column 10
                assert pred.points[i, 6, 10, 2] == pytest.approx(z, rel=1e-6)
            assert pred.colors[i, 6, 10].tolist() == [k % 256, 10, 6]


def inference_node(context, **extra):
    from g3t_ros.ros.inference_node import InferenceNode

    node, log = make_node(InferenceNode, context, dict(INFERENCE_PARAMS, **extra))
    node._fuzz_last_imu = 0
    node._fuzz_transport = node.p["image_transport"]
    node._fuzz_chunks = []
    publish = node._publish

    def record(preds):
        node._fuzz_chunks.extend(p for p in preds if p.kind == "sequential")
        publish(preds)

    node._publish = record
    return node, log


def raw_image(k, **fields):
    msg = good_image(k)
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def truncated(msg, keep: float = 0.5):
    msg.data = bytes(msg.data)[: int(len(msg.data) * keep)]
    return msg


def depth_msg(k, pixels, encoding="32FC1"):
    from g3t_ros.ros.convert import numpy_to_image

    return numpy_to_image(pixels, encoding, stamp_of(k), "cam")


def compressed(k, data: bytes, fmt="png"):
    from sensor_msgs.msg import CompressedImage

    from g3t_ros.ros.convert import make_header

    return CompressedImage(header=make_header(stamp_of(k), "cam"), format=fmt, data=data)


def png_bytes(pixels) -> bytes:
    import cv2

    return cv2.imencode(".png", pixels)[1].tobytes()


def jpeg_bytes(rgb) -> bytes:
    import cv2

    return cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]))[1].tobytes()


def camera_info(K=None, height=H, width=W):
    from sensor_msgs.msg import CameraInfo

    return CameraInfo(height=height, width=width, k=np.asarray(rh.K_TEST if K is None else K, float).ravel().tolist())


def K_with(**entries):
    K = rh.K_TEST.copy()
    index = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "k22": (2, 2)}
    for name, value in entries.items():
        K[index[name]] = value
    return K


BAD = GOOD_BEFORE  # the frame whose inputs the bad message replaces or joins
AFTER_IMU = object()  # stamp placeholder: 1 ms after the newest IMU sample fed so far


def bad_imu(accel=(0.0, 0.0, 9.81), stamp=AFTER_IMU):
    return lambda node, k: imu_msg(node._fuzz_last_imu + MS if stamp is AFTER_IMU else stamp, accel)


# (case id, topic, factory(node, k) -> message, counter, text the warning must hold).  A bad image
# replaces frame k's image, a bad depth its depth; bad camera_info / IMU messages are sent among
# frame k's good ones.
INFERENCE_CASES = [
    # colour Image
    ("image-unknown-encoding", "image", lambda n, k: raw_image(k, encoding="yuv422_weird"), "images_undecodable", "yuv422_weird"),
    ("image-empty-encoding", "image", lambda n, k: raw_image(k, encoding=""), "images_undecodable", "unsupported image encoding"),
    ("image-depth-encoding", "image", lambda n, k: raw_image(k, encoding="32FC1"), "images_undecodable", "depth encoding"),
    ("image-16UC1-encoding", "image", lambda n, k: raw_image(k, encoding="16UC1"), "images_undecodable", "depth encoding"),
    ("image-smaller", "image", lambda n, k: image_of_size(k, (12, 16)), "size_changes", "16x12"),
    ("image-larger", "image", lambda n, k: image_of_size(k, (48, 64)), "size_changes", "64x48"),
    ("image-transposed", "image", lambda n, k: image_of_size(k, (W, H)), "size_changes", "24x32"),
    ("image-zero-size", "image", lambda n, k: raw_image(k, height=0, width=0, step=0, data=b""), "images_undecodable", "0x0"),
    ("image-zero-height", "image", lambda n, k: raw_image(k, height=0, data=b""), "images_undecodable", "32x0"),
    ("image-zero-width", "image", lambda n, k: raw_image(k, width=0, step=0), "images_undecodable", "0x24"),
    ("image-truncated", "image", lambda n, k: truncated(raw_image(k)), "images_undecodable", "bytes"),
    ("image-one-byte-short", "image", lambda n, k: truncated(raw_image(k), keep=1 - 1 / (H * W * 3)), "images_undecodable", "bytes"),
    ("image-empty-data", "image", lambda n, k: raw_image(k, data=b""), "images_undecodable", "0 bytes"),
    ("image-step-too-small", "image", lambda n, k: raw_image(k, step=W * 3 - 1), "images_undecodable", "step"),
    ("image-step-too-large", "image", lambda n, k: raw_image(k, step=W * 3 * 2), "images_undecodable", "step"),
    ("image-huge-dims", "image", lambda n, k: raw_image(k, height=100_000, width=100_000, step=300_000), "size_changes", "100000x100000"),
    ("image-stamp-duplicate", "image", lambda n, k: with_stamp(good_image(k), stamp_of(k - 1)), "stamps_not_increasing", "does not increase"),
    ("image-stamp-backwards", "image", lambda n, k: with_stamp(good_image(k), stamp_of(0) - DT), "stamps_not_increasing", "does not increase"),
    ("image-stamp-zero", "image", lambda n, k: with_stamp(good_image(k), 0), "stamps_not_increasing", "does not increase"),
    ("image-stamp-far-future", "image", lambda n, k: with_stamp(good_image(k), FAR_FUTURE), "stamps_in_future", "in the future"),
    # CompressedImage (image_transport compressed)
    ("compressed-random-bytes", "compressed", lambda n, k: compressed(k, np.random.default_rng(0).bytes(500)), "images_undecodable", "cannot decode"),
    ("compressed-empty", "compressed", lambda n, k: compressed(k, b""), "images_undecodable", "cannot decode"),
    ("compressed-truncated-png", "compressed", lambda n, k: compressed(k, png_bytes(rh.test_rgb(k))[:-12]), "images_undecodable", "cannot decode"),
    ("compressed-truncated-jpeg", "compressed", lambda n, k: compressed(k, jpeg_bytes(rh.test_rgb(k))[:-2], "jpeg"), "images_undecodable", "cannot decode"),
    ("compressed-header-only", "compressed", lambda n, k: compressed(k, png_bytes(rh.test_rgb(k))[:33]), "images_undecodable", "cannot decode"),
    ("compressed-smaller", "compressed", lambda n, k: compressed(k, png_bytes(rh.test_rgb(k, 12, 16))), "size_changes", "16x12"),
    ("compressed-stamp-backwards", "compressed", lambda n, k: with_stamp(good_image(k, "compressed"), stamp_of(0)), "stamps_not_increasing", "does not increase"),
    ("compressed-stamp-far-future", "compressed", lambda n, k: with_stamp(good_image(k, "compressed"), FAR_FUTURE), "stamps_in_future", "in the future"),
    # depth Image
    ("depth-colour-encoding", "depth", lambda n, k: depth_msg(k, rh.test_rgb(k), "rgb8"), "depth_undecodable", "non-depth encoding"),
    ("depth-unknown-encoding", "depth", lambda n, k: with_fields(good_depth(k), encoding="32FC3"), "depth_undecodable", "32FC3"),
    ("depth-smaller", "depth", lambda n, k: depth_msg(k, rh.test_depth(k, 12, 16)), "depth_size_mismatch", "16x12"),
    ("depth-larger", "depth", lambda n, k: depth_msg(k, rh.test_depth(k, 48, 64)), "depth_size_mismatch", "64x48"),
    ("depth-zero-size", "depth", lambda n, k: with_fields(good_depth(k), height=0, width=0, step=0, data=b""), "depth_undecodable", "0x0"),
    ("depth-truncated", "depth", lambda n, k: truncated(good_depth(k)), "depth_undecodable", "bytes"),
    ("depth-16UC1-truncated", "depth", lambda n, k: truncated(depth_msg(k, rh.test_depth(k), "16UC1")), "depth_undecodable", "bytes"),
    ("depth-step-too-small", "depth", lambda n, k: with_fields(good_depth(k), step=W * 4 - 2), "depth_undecodable", "step"),
    ("depth-stamp-duplicate", "depth", lambda n, k: with_stamp(good_depth(k), stamp_of(k - 1)), "depth_stamps_not_increasing", "does not increase"),
    ("depth-stamp-backwards", "depth", lambda n, k: with_stamp(good_depth(k), stamp_of(0)), "depth_stamps_not_increasing", "does not increase"),
    ("depth-stamp-far-future", "depth", lambda n, k: with_stamp(good_depth(k), FAR_FUTURE), "stamps_in_future", "in the future"),
    # CameraInfo
    ("info-zero-K", "camera_info", lambda n, k: camera_info(np.zeros((3, 3))), "camera_info_invalid", "no valid intrinsics"),
    ("info-nan-K", "camera_info", lambda n, k: camera_info(K_with(fx=np.nan)), "camera_info_invalid", "no valid intrinsics"),
    ("info-inf-K", "camera_info", lambda n, k: camera_info(K_with(fy=np.inf)), "camera_info_invalid", "no valid intrinsics"),
    ("info-nan-centre", "camera_info", lambda n, k: camera_info(K_with(cx=np.nan)), "camera_info_invalid", "no valid intrinsics"),
    ("info-negative-focal", "camera_info", lambda n, k: camera_info(K_with(fx=-40.0)), "camera_info_invalid", "no valid intrinsics"),
    ("info-not-homogeneous", "camera_info", lambda n, k: camera_info(K_with(k22=2.0)), "camera_info_invalid", "no valid intrinsics"),
    ("info-wrong-size", "camera_info", lambda n, k: camera_info(height=48, width=64), "camera_info_invalid", "64x48"),
    # Imu
    ("imu-nan", "imu", bad_imu((np.nan, 0.0, 9.81)), "imu_invalid", "NaN or inf"),
    ("imu-inf", "imu", bad_imu((0.0, np.inf, 9.81)), "imu_invalid", "NaN or inf"),
    ("imu-minus-inf", "imu", bad_imu((0.0, 0.0, -np.inf)), "imu_invalid", "NaN or inf"),
    ("imu-stamp-duplicate", "imu", lambda n, k: imu_msg(n._fuzz_last_imu), "imu_stamps_not_increasing", "does not increase"),
    ("imu-stamp-backwards", "imu", bad_imu(stamp=stamp_of(0)), "imu_stamps_not_increasing", "does not increase"),
    ("imu-stamp-far-future", "imu", bad_imu(stamp=FAR_FUTURE), "stamps_in_future", "in the future"),
]


def image_of_size(k, size_hw):
    from g3t_ros.ros.convert import numpy_to_image

    return numpy_to_image(np.zeros(size_hw + (3,), np.uint8), "rgb8", stamp_of(k), "cam")


def with_fields(msg, **fields):
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def feed_imu(node, k):
    for t in range(stamp_of(k) - 20 * MS, stamp_of(k) + 30 * MS, 10 * MS):
        if t > node._fuzz_last_imu:
            node._on_imu(imu_msg(t))
            node._fuzz_last_imu = t


def feed_frame_with_bad_input(node, topic, bad):
    """Frame BAD's inputs with ``bad`` replacing (image, depth) or joining (camera_info, imu) them."""
    if topic == "imu":
        node._on_imu(bad)
    feed_imu(node, BAD)
    node._on_camera_info(camera_info())
    node._on_depth(bad if topic == "depth" else good_depth(BAD))
    if topic == "camera_info":
        node._on_camera_info(bad)
    node._on_image(bad if topic in ("image", "compressed") else good_image(BAD, node._fuzz_transport))


@pytest.mark.ros
@pytest.mark.parametrize("case, topic, make, counter, text", INFERENCE_CASES, ids=[c[0] for c in INFERENCE_CASES])
def test_inference_node_counts_bad_input_and_keeps_processing(ros_context, case, topic, make, counter, text):
    node, log = inference_node(ros_context, image_transport="compressed" if topic == "compressed" else "raw")
    try:
        feed_good(node, range(BAD))
        feed_frame_with_bad_input(node, topic, make(node, BAD))
        feed_good(node, range(BAD + 1, BAD + 1 + GOOD_AFTER))
        status = flush(node)
    finally:
        close_node(node)
    assert status[counter] >= 1, status
    assert any(counter in line and text in line for line in log.lines), log.lines
    assert status["worker_errors"] == 0 and status["backend_failures"] == 0, status
    good = [k for k in range(BAD + 1 + GOOD_AFTER) if not (topic in ("image", "compressed") and k == BAD)]
    assert status["frames_processed"] == len(good), status
    check_chunks_cover(node, good, without_depth={BAD} if topic == "depth" else set())


# ---------------------------------------------------------------------- mapper_node inputs

BAD_ID = 50  # chunk id of the bad chunk: never a good one's


def chunk_messages(pred):
    from g3t_ros.ros import convert

    return {"points": convert.chunk_cloud_msg(pred), "poses": convert.chunk_poses_msg(pred),
            "info": convert.chunk_info_msg(pred)}


def bad_chunk(**changes):
    """Messages of chunk BAD_ID (chunk 1's content) with ``changes`` applied to the ChunkPrediction."""
    import dataclasses

    chunks, _, _ = rh.scene_chunks()
    return chunk_messages(dataclasses.replace(chunks[1], chunk_id=BAD_ID, **changes))


def edit_points(edit):
    msgs = bad_chunk()
    edit(msgs["points"])
    return msgs


def edit_fields(**by_name):
    """Change attributes of the named PointField(s), e.g. z={"datatype": 8}."""
    def edit(cloud):
        for f in cloud.fields:
            for name, value in by_name.get(f.name, {}).items():
                setattr(f, name, value)
    return edit_points(edit)


def drop_field(name):
    return edit_points(lambda cloud: setattr(cloud, "fields", [f for f in cloud.fields if f.name != name]))


def edit_pose(index, **values):
    msgs = bad_chunk()
    pose = msgs["poses"].poses[index].pose
    for attr, value in values.items():
        obj, field = attr.split("_")
        setattr(getattr(pose, {"p": "position", "q": "orientation"}[obj]), field, value)
    return msgs


def edit_info(edit):
    msgs = bad_chunk()
    info = json.loads(msgs["info"].data)
    edited = edit(info)
    msgs["info"].data = edited if isinstance(edited, str) else json.dumps(info if edited is None else edited)
    return msgs


def path_with_stamps(order):
    """Poses and info stamps of chunk BAD_ID in the given order (cloud header: the first one)."""
    from g3t_ros.ros.convert import ns_to_stamp

    msgs = bad_chunk()
    stamps = [msgs["poses"].poses[i].header.stamp for i in order]
    for pose, stamp in zip(msgs["poses"].poses, stamps):
        pose.header.stamp = stamp
    info = json.loads(msgs["info"].data)
    info["stamps"] = [info["stamps"][i] for i in order]
    msgs["info"].data = json.dumps(info)
    for part in ("points", "poses"):
        msgs[part].header.stamp = ns_to_stamp(info["stamps"][0])
    return msgs


def nan_points(value):
    import dataclasses

    chunks, _, _ = rh.scene_chunks()
    pred = dataclasses.replace(chunks[1], chunk_id=BAD_ID, points=chunks[1].points.copy())
    pred.points[:, 5:9, 5:9] = value  # conf stays 2
    return chunk_messages(pred)


def del_key(key):
    return lambda info: info.pop(key) and None


def set_key(key, value):
    return lambda info: info.__setitem__(key, value)


# (case id, factory -> chunk BAD_ID's messages, counter, log text)
MAPPER_CASES = [
    # PointCloud2
    ("cloud-missing-field", lambda: drop_field("confidence"), "chunks_invalid", "lacks field"),
    ("cloud-missing-xyz", lambda: drop_field("x"), "chunks_invalid", "lacks field"),
    ("cloud-renamed-field", lambda: edit_fields(rgb={"name": "rgba"}), "chunks_invalid", "lacks field"),
    ("cloud-float64-field", lambda: edit_fields(z={"datatype": 8}), "chunks_invalid", "FLOAT32"),
    ("cloud-uint8-field", lambda: edit_fields(confidence={"datatype": 2}), "chunks_invalid", "FLOAT32"),
    ("cloud-field-count-3", lambda: edit_fields(x={"count": 3}), "chunks_invalid", "FLOAT32"),
    ("cloud-offset-past-point", lambda: edit_fields(rgb={"offset": 18}), "chunks_invalid", "offset"),
    ("cloud-offset-huge", lambda: edit_fields(x={"offset": 1 << 30}), "chunks_invalid", "offset"),
    ("cloud-overlapping-fields", lambda: edit_fields(y={"offset": 0}), "chunks_invalid", "overlap"),
    ("cloud-point-step-smaller", lambda: edit_points(lambda c: setattr(c, "point_step", 16)), "chunks_invalid", "point_step"),
    ("cloud-point-step-larger", lambda: edit_points(lambda c: setattr(c, "point_step", 24)), "chunks_invalid", "point_step"),
    ("cloud-point-step-zero", lambda: edit_points(lambda c: setattr(c, "point_step", 0)), "chunks_invalid", "point_step"),
    ("cloud-row-step-wrong", lambda: edit_points(lambda c: setattr(c, "row_step", c.row_step - 4)), "chunks_invalid", "row_step"),
    ("cloud-truncated", lambda: edit_points(lambda c: setattr(c, "data", bytes(c.data)[: len(c.data) // 2])), "chunks_invalid", "bytes"),
    ("cloud-one-byte-extra", lambda: edit_points(lambda c: setattr(c, "data", bytes(c.data) + b"\0")), "chunks_invalid", "bytes"),
    ("cloud-empty-data", lambda: edit_points(lambda c: setattr(c, "data", b"")), "chunks_invalid", "bytes"),
    ("cloud-zero-size", lambda: edit_points(lambda c: [setattr(c, k, 0) for k in ("height", "width", "row_step")]
                                            and setattr(c, "data", b"")), "chunks_invalid", "empty"),
    ("cloud-height-not-multiple", lambda: edit_points(lambda c: (setattr(c, "height", c.height - 1),
                                                                 setattr(c, "data", bytes(c.data)[: c.row_step * c.height]))),
     "chunks_invalid", "not a multiple"),
    ("cloud-width-changed", lambda: edit_points(lambda c: (setattr(c, "width", c.width // 2), setattr(c, "height", c.height * 2),
                                                           setattr(c, "row_step", c.row_step // 2))),
     "chunks_invalid", "size_hw"),
    ("cloud-big-endian", lambda: edit_points(lambda c: setattr(c, "is_bigendian", True)), "chunks_invalid", "big-endian"),
    ("cloud-nan-points", lambda: nan_points(np.nan), "chunks_invalid", "NaN or inf"),
    ("cloud-inf-points", lambda: nan_points(np.inf), "chunks_invalid", "NaN or inf"),
    ("cloud-not-a-chunk-frame", lambda: edit_points(lambda c: setattr(c.header, "frame_id", "map")), "parts_discarded", "does not name a chunk"),
    ("cloud-other-chunk-id", lambda: edit_points(lambda c: setattr(c.header, "frame_id", f"g3t_chunk_{BAD_ID + 1}")), "parts_timed_out", "arrived within"),
    # Path
    ("path-empty", lambda: bad_chunk_edit("poses", lambda p: setattr(p, "poses", [])), "chunks_invalid", "do not match"),
    ("path-one-pose-short", lambda: bad_chunk_edit("poses", lambda p: setattr(p, "poses", p.poses[:-1])), "chunks_invalid", "do not match"),
    ("path-zero-quaternion", lambda: edit_pose(1, q_w=0.0, q_x=0.0, q_y=0.0, q_z=0.0), "chunks_invalid", "quaternion"),
    ("path-nan-quaternion", lambda: edit_pose(1, q_w=float("nan")), "chunks_invalid", "quaternion"),
    ("path-nan-position", lambda: edit_pose(2, p_x=float("nan")), "chunks_invalid", "NaN or inf"),
    ("path-inf-position", lambda: edit_pose(0, p_z=float("inf")), "chunks_invalid", "NaN or inf"),
    ("path-header-frame-differs", lambda: bad_chunk_edit("poses", lambda p: setattr(p.header, "frame_id", f"g3t_chunk_{BAD_ID + 1}")),
     "parts_timed_out", "arrived within"),
    ("stamps-backwards", lambda: path_with_stamps([3, 2, 1, 0]), "chunks_invalid", "increas"),
    ("stamps-duplicated", lambda: path_with_stamps([0, 1, 1, 2]), "chunks_invalid", "stamps"),
    # info (JSON)
    ("info-not-json", lambda: edit_info(lambda i: "{not json"), "parts_discarded", "info"),
    ("info-empty", lambda: edit_info(lambda i: ""), "parts_discarded", "info"),
    ("info-random-bytes", lambda: edit_info(lambda i: np.random.default_rng(3).bytes(64).decode("latin-1")), "parts_discarded", "info"),
    ("info-json-list", lambda: edit_info(lambda i: [1, 2, 3]), "parts_discarded", "info"),
    ("info-no-stamps", lambda: edit_info(del_key("stamps")), "parts_discarded", "info"),
    ("info-empty-stamps", lambda: edit_info(set_key("stamps", [])), "parts_discarded", "info"),
    ("info-chunk-id-text", lambda: edit_info(set_key("chunk_id", "fifty")), "parts_discarded", "info"),
    ("info-no-kind", lambda: edit_info(del_key("kind")), "chunks_invalid", "kind"),
    ("info-unknown-kind", lambda: edit_info(set_key("kind", "teleport")), "chunks_invalid", "kind"),
    ("info-unknown-frame", lambda: edit_info(set_key("frame", "world")), "chunks_invalid", "frame"),
    ("info-no-metric", lambda: edit_info(del_key("metric")), "chunks_invalid", "metric"),
    ("info-short-R", lambda: edit_info(lambda i: i.__setitem__("R_grav_cam", i["R_grav_cam"][:-1])), "chunks_invalid", "R_grav_cam"),
    ("info-nan-R", lambda: edit_info(lambda i: i["R_grav_cam"][0].__setitem__(0, float("nan"))), "chunks_invalid", "R_grav_cam"),
    ("info-nan-intrinsics", lambda: edit_info(lambda i: i["intrinsics"][1].__setitem__(0, float("nan"))), "chunks_invalid", "intrinsics"),
    ("info-stamps-differ", lambda: edit_info(lambda i: i["stamps"].__setitem__(2, i["stamps"][2] + 1)), "chunks_invalid", "do not match"),
]


def bad_chunk_edit(part, edit):
    msgs = bad_chunk()
    edit(msgs[part])
    return msgs


MAPPER_PARAMS = {"pairing_timeout_s": 0.2}


@pytest.fixture(scope="module")
def mapped_reference():
    """Trajectory and map of the three good chunks mapped without any bad input."""
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.ros.mapper_node import mapper_config
    from g3t_ros.ros.params import MAPPER_PARAMS as DECLARED

    mapper = Mapper(mapper_config(dict({p.name: p.default for p in DECLARED}, **MAPPER_PARAMS)))
    for pred in rh.scene_chunks()[0]:
        assert mapper.add_chunk(pred).accepted
    return mapper.trajectory(), mapper.map_cloud()


def feed_chunk(node, msgs, order=("info", "points", "poses")):
    for part in order:
        if part in msgs:
            node._on_part(part, msgs[part])


def mapper_node(context, tmp_path):
    from g3t_ros.ros.mapper_node import MapperNode

    return make_node(MapperNode, context, dict(MAPPER_PARAMS, save_dir=str(tmp_path)))


@pytest.mark.ros
@pytest.mark.parametrize("case, make, counter, text", MAPPER_CASES, ids=[c[0] for c in MAPPER_CASES])
def test_mapper_node_counts_bad_chunks_and_keeps_mapping(ros_context, tmp_path, mapped_reference, case, make,
                                                         counter, text):
    chunks, _, _ = rh.scene_chunks()
    node, log = mapper_node(ros_context, tmp_path)
    try:
        feed_chunk(node, chunk_messages(chunks[0]))
        feed_chunk(node, make())
        if node.status()["parts_waiting"]:  # the parts of a discarded one wait for their timeout
            time.sleep(MAPPER_PARAMS["pairing_timeout_s"] + 0.05)
            node._on_timer()
        for pred in chunks[1:]:
            feed_chunk(node, chunk_messages(pred))
        assert node._drain(timeout_s=60)
        status = node.status()
        traj = node.mapper.trajectory()
        xyz, rgb = node.mapper.map_cloud()
    finally:
        close_node(node)
    assert status[counter] >= 1, status
    assert any(counter in line and text in line for line in log.lines), log.lines
    assert status["chunks_mapped"] == 3 and status["worker_errors"] == 0 and status["parts_waiting"] == 0, status
    ref_traj, (ref_xyz, ref_rgb) = mapped_reference
    np.testing.assert_array_equal(traj.stamps_ns, ref_traj.stamps_ns)
    np.testing.assert_allclose(traj.T_world_cam, ref_traj.T_world_cam, atol=1e-9)
    np.testing.assert_allclose(xyz, ref_xyz, rtol=1e-6, atol=1e-6)  # float32 points placed by those poses
    np.testing.assert_array_equal(rgb, ref_rgb)


# ---------------------------------------------------------------------- checkpoint files

@pytest.fixture(scope="module")
def tiny_states(tmp_path_factory):
    """State dicts of the tiny g3t and vggt models (random weights) and a good g3t checkpoint file."""
    import torch

    from g3t_ros.model.factory import build_model

    torch.manual_seed(0)
    states = {kind: build_model(kind, "tiny").state_dict() for kind in ("g3t", "vggt")}
    good = tmp_path_factory.mktemp("ckpt") / "g3t.pt"
    torch.save(states["g3t"], good)
    return states, good


def _save(path, obj):
    import torch

    torch.save(obj, path)


class _NotATensor:  # a pickled object that weights_only loading refuses
    pass


def _renamed_key(state):
    key = next(iter(state))
    return {("renamed." + k if k == key else k): v for k, v in state.items()}


def _reshaped(state):
    key = next(k for k, v in state.items() if v.ndim >= 2)
    return {k: (v.reshape(-1) if k == key else v) for k, v in state.items()}


# (case id, writer(path, states, good_path) -> path to pass, text the BackendError must hold)
CHECKPOINT_CASES = [
    ("missing-file", lambda p, s, g: p.parent / "nowhere.pt", "checkpoint not found"),
    ("directory", lambda p, s, g: p.parent, "checkpoint not found"),
    ("empty-file", lambda p, s, g: p.write_bytes(b""), "cannot read checkpoint"),
    ("random-bytes", lambda p, s, g: p.write_bytes(np.random.default_rng(0).bytes(4096)), "cannot read checkpoint"),
    ("text-file", lambda p, s, g: p.write_text("weights: none\n"), "cannot read checkpoint"),
    ("truncated-half", lambda p, s, g: p.write_bytes(g.read_bytes()[: g.stat().st_size // 2]), "cannot read checkpoint"),
    ("truncated-head", lambda p, s, g: p.write_bytes(g.read_bytes()[:100]), "cannot read checkpoint"),
    ("one-byte-short", lambda p, s, g: p.write_bytes(g.read_bytes()[:-1]), "cannot read checkpoint"),
    ("bytes-flipped", lambda p, s, g: p.write_bytes(_flipped(g.read_bytes())), "fails its CRC-32 check"),
    ("pickled-object", lambda p, s, g: _save(p, {"weights": _NotATensor()}), "cannot read checkpoint"),
    ("list-of-tensors", lambda p, s, g: _save(p, list(s["g3t"].values())), "does not hold a state dict"),
    ("non-tensor-values", lambda p, s, g: _save(p, {k: 1.0 for k in s["g3t"]}), "does not hold a state dict"),
    ("empty-state-dict", lambda p, s, g: _save(p, {}), "missing keys"),
    ("missing-key", lambda p, s, g: _save(p, dict(list(s["g3t"].items())[1:])), "1 missing keys"),
    ("unexpected-key", lambda p, s, g: _save(p, dict(s["g3t"], extra_head=s["g3t"][next(iter(s["g3t"]))])), "1 unexpected keys"),
    ("renamed-key", lambda p, s, g: _save(p, _renamed_key(s["g3t"])), "missing keys"),
    ("wrong-shape", lambda p, s, g: _save(p, _reshaped(s["g3t"])), "1 shape mismatches"),
    ("vggt-weights", lambda p, s, g: _save(p, s["vggt"]), "looks like a VGGT checkpoint"),
    ("wrapped-wrong-keys", lambda p, s, g: _save(p, {"model": {"a.weight": s["g3t"][next(iter(s["g3t"]))]}}), "unexpected keys"),
]


CHECKPOINT_WRITERS = {c[0]: c[1] for c in CHECKPOINT_CASES}


def _flipped(data: bytes) -> bytes:
    """Every byte of the middle quarter inverted (a damaged download)."""
    out = bytearray(data)
    a, b = len(out) * 3 // 8, len(out) * 5 // 8
    out[a:b] = bytes(255 - x for x in out[a:b])
    return bytes(out)


@pytest.mark.parametrize("case, write, text", CHECKPOINT_CASES, ids=[c[0] for c in CHECKPOINT_CASES])
def test_bad_checkpoint_is_one_backend_error(tmp_path, tiny_states, case, write, text):
    from g3t_ros.backends import make_backend
    from g3t_ros.backends.base import BackendError

    states, good = tiny_states
    path = tmp_path / "model.pt"
    given = write(path, states, good)
    path = given if isinstance(given, type(path)) else path
    with pytest.raises(BackendError, match=text) as info:
        make_backend("g3t", checkpoint=str(path), size="tiny", device="cpu")
    assert str(path) in str(info.value) or case == "directory"
    assert "\n" not in str(info.value)


def test_good_checkpoint_loads_after_bad_ones(tiny_states):
    from g3t_ros.backends import make_backend

    backend = make_backend("g3t", checkpoint=str(tiny_states[1]), size="tiny", device="cpu")
    assert backend.load_report.loaded == len(tiny_states[0]["g3t"])


@pytest.mark.ros
@pytest.mark.parametrize("case", ["random-bytes", "missing-key"])
def test_inference_node_exits_at_start_with_one_line_for_a_bad_checkpoint(ros_env, tmp_path, tiny_states, case):
    from g3t_ros.ros.replay import node_command

    states, good = tiny_states
    path = tmp_path / "model.pt"
    CHECKPOINT_WRITERS[case](path, states, good)
    params = {"backend": "g3t", "backend_params": json.dumps({"checkpoint": str(path), "size": "tiny", "device": "cpu"})}
    done = subprocess.run(node_command("inference_node", params), env=ros_env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "Traceback" not in done.stdout, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and str(path) in errors[0], done.stderr


# ---------------------------------------------------------------------- bag files for g3t replay

@pytest.fixture(scope="module")
def small_bags(tmp_path_factory):
    """A 6-frame TUM-layout bag as ROS 1 .bag and as ROS 2 MCAP (24x32, depth, IMU, camera_info)."""
    from g3t_ros.io.bag_layout import ROS1, ROS2
    from g3t_ros.io.bag_writer import TumBagWriter

    root = tmp_path_factory.mktemp("bags")
    paths = {}
    for name, fmt, kwargs in (("ros1", ROS1, {}), ("mcap", ROS2, {"storage": "mcap"})):
        path = root / ("small.bag" if fmt == ROS1 else "small_mcap")
        with TumBagWriter(path, fmt, **kwargs) as writer:
            for k in range(6):
                stamp = stamp_of(k)
                writer.write_camera_info(stamp, rh.K_TEST, W, H)
                writer.write_imu(stamp, np.array([0.0, -9.81, 0.0]))
                writer.write_depth(stamp + MS, rh.test_depth(k))
                writer.write_rgb(stamp, rh.test_rgb(k))
        paths[name] = path
    return paths


def _cut_storage(bags, root, keep):
    import shutil

    cut = shutil.copytree(bags["mcap"], root / "cut_mcap")
    storage = next(cut.glob("*.mcap"))
    storage.write_bytes(storage.read_bytes()[:keep(storage.stat().st_size)])
    return cut


def _random_payload_bag(bags, root):
    """A ROS 2 bag whose container is valid but whose Image messages are random bytes."""
    from rosbags.rosbag2 import Writer

    from g3t_ros.io.bag_layout import IMAGE, ROS2, typestore

    path = root / "random_payload"
    rng = np.random.default_rng(5)
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/camera/rgb/image_color", IMAGE, typestore=typestore(ROS2))
        for k in range(3):
            writer.write(conn, stamp_of(k), rng.bytes(200))
    return path


def _metadata_broken(bags, root):
    import shutil

    broken = shutil.copytree(bags["mcap"], root / "broken_meta")
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    return broken


# (case id, maker(bags, root) -> bag path)
BAG_CASES = [
    ("random-bytes-bag", lambda b, r: _write(r / "random.bag", np.random.default_rng(0).bytes(50_000))),
    ("random-bytes-mcap", lambda b, r: _write(r / "random.mcap", np.random.default_rng(1).bytes(50_000))),
    ("random-bytes-db3", lambda b, r: _write(r / "random.db3", np.random.default_rng(2).bytes(50_000))),
    ("empty-bag", lambda b, r: _write(r / "empty.bag", b"")),
    ("truncated-half-ros1", lambda b, r: _write(r / "half.bag", b["ros1"].read_bytes()[: b["ros1"].stat().st_size // 2])),
    ("truncated-head-ros1", lambda b, r: _write(r / "head.bag", b["ros1"].read_bytes()[:4000])),
    ("ros1-index-zeroed", lambda b, r: _write(r / "zeroed.bag", _zero_middle(b["ros1"].read_bytes()))),
    ("truncated-half-mcap", lambda b, r: _cut_storage(b, r, lambda n: n // 2)),
    ("truncated-mcap-one-byte", lambda b, r: _cut_storage(b, r, lambda n: n - 1)),
    ("broken-metadata", _metadata_broken),
    ("random-payload", _random_payload_bag),
    ("text-file", lambda b, r: _write(r / "notes.txt", b"hello\n")),
    ("missing", lambda b, r: r / "nothing_here.bag"),
]


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


def _zero_middle(data: bytes) -> bytes:
    out = bytearray(data)
    middle = len(out) // 2
    out[middle: middle + 2048] = bytes(2048)
    return bytes(out)


@pytest.mark.parametrize("case, make", BAG_CASES, ids=[c[0] for c in BAG_CASES])
def test_replay_of_a_bad_bag_prints_one_line_and_fails(tmp_path, small_bags, capsys, case, make):
    from g3t_ros.cli import main

    bag = make(small_bags, tmp_path)
    rc = main(["replay", str(bag), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("g3t replay: error: ") and bag.name in lines[0], captured.err
    assert "Traceback" not in captured.err + captured.out


def test_replay_command_line_on_random_bytes(ros_env, tmp_path):
    bag = _write(tmp_path / "random.bag", np.random.default_rng(7).bytes(20_000))
    done = subprocess.run([sys.executable, "-m", "g3t_ros.cli", "replay", str(bag), "--out", str(tmp_path / "out")],
                          env=ros_env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and "random.bag" in done.stderr, done.stderr


# ---------------------------------------------------------------------- bursts over DDS

DDS_PARAMS = dict(INFERENCE_PARAMS, chunk_size=4, input_qos="lossless", transport_stride=2, pairing_timeout_s=5.0)


class _FeedState:
    _fuzz_last_imu = 0


@pytest.mark.ros
def test_inference_node_survives_a_burst_of_bad_messages_over_dds(ros_env, tmp_path):
    """Three good frames, then for each raw-transport case of the matrix a frame with its bad
    message (as in the in-process test) and a good frame, then eight good frames: every frame whose
    image was good comes out in the chunks, none of the bad images, and every bad message is counted."""
    cases = [c for c in INFERENCE_CASES if c[1] != "compressed"]
    proc = rh.start_node("inference_node", ros_env, tmp_path / "inference.log", DDS_PARAMS)
    h = rh.FrameFeeder("fuzz_feeder")
    fed = _FeedState()
    pub = {"image": h.pub["image"], "depth": h.pub["depth"], "camera_info": h.pub["info"], "imu": h.pub["imu"]}

    def frame(k, topic=None, bad=None):
        if topic == "imu":
            pub["imu"].publish(bad)
        for t in range(stamp_of(k) - 20 * MS, stamp_of(k) + 30 * MS, 10 * MS):
            if t > fed._fuzz_last_imu:
                h.publish_imu(t)
                fed._fuzz_last_imu = t
        h.publish_info()
        pub["depth"].publish(bad if topic == "depth" else good_depth(k))
        if topic == "camera_info":
            pub["camera_info"].publish(bad)
        pub["image"].publish(bad if topic == "image" else good_image(k))
        rh.spin_for(h.node, 0.005)

    bad_slots = {3 + 2 * i: case for i, case in enumerate(cases)}  # each bad frame followed by a good one
    n_images = 3 + 2 * len(cases) + 8
    try:
        h.wait_connected(proc)
        for k in range(n_images):
            if k in bad_slots:
                frame(k, bad_slots[k][1], bad_slots[k][2](fed, k))
            else:
                frame(k)
        rh.spin_until(h.node, lambda: h.status().get("images_received") == n_images, 60,
                      f"all {n_images} images to arrive", [proc])
        final = h.flush(proc)
        assert proc.poll() is None
        processed = [k for k in range(n_images) if not (k in bad_slots and bad_slots[k][1] == "image")]
        n_chunks = 1 + -(-(len(processed) - 4) // 3)
        rh.spin_until(h.node, lambda: len(h.got["info"]) == n_chunks and len(h.got["points"]) == n_chunks
                      and len(h.got["poses"]) == n_chunks, 30, f"{n_chunks} chunks", [proc])
    finally:
        h.close()
        rc = rh.stop_node(proc)
    log = (tmp_path / "inference.log").read_text()
    assert rc == 0, log
    assert "Traceback" not in log, log
    from g3t_ros.ros import convert

    preds = [convert.chunk_from_messages(c, p, i) for c, p, i in zip(h.got["points"], h.got["poses"], h.got["info"])]
    assert sorted({int(s) for pred in preds for s in pred.stamps}) == [stamp_of(k) for k in processed]
    assert final["frames_processed"] == len(processed) and final["worker_errors"] == 0, final
    assert final["backend_failures"] == 0, final
    for counter in {c[3] for c in cases}:
        assert final[counter] >= sum(c[3] == counter for c in cases), (counter, final)


def renumbered(msgs, chunk_id):
    """A bad case's messages moved from chunk BAD_ID (and BAD_ID + 1) to ``chunk_id`` (+ 1), so that
    the parts left over by one case never pair with another's."""
    for part in ("points", "poses"):
        header = msgs[part].header
        for old, new in ((BAD_ID, chunk_id), (BAD_ID + 1, chunk_id + 1)):
            if header.frame_id == f"g3t_chunk_{old}":
                header.frame_id = f"g3t_chunk_{new}"
                break
    try:
        info = json.loads(msgs["info"].data)
    except ValueError:
        return msgs
    if isinstance(info, dict) and info.get("chunk_id") == BAD_ID:
        info["chunk_id"] = chunk_id
        msgs["info"].data = json.dumps(info)
    return msgs


@pytest.mark.ros
def test_mapper_node_survives_a_burst_of_bad_chunks_over_dds(ros_env, tmp_path, mapped_reference):
    """Every bad chunk of the matrix, then the three good chunks: all mapped, as without the burst."""
    import rclpy
    from nav_msgs.msg import Path
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from g3t_ros.ros import convert
    from g3t_ros.ros.runtime import reliable_qos

    chunks, stamps, _ = rh.scene_chunks()
    proc = rh.start_node("mapper_node", ros_env, tmp_path / "mapper.log",
                         {"save_dir": str(tmp_path / "saved"), "pairing_timeout_s": 1.0, "queue_size": 200})
    rclpy.init()
    node = rclpy.create_node("fuzz_chunk_feeder")
    try:
        qos = reliable_qos(200, latched=True)  # the mapper subscribes TRANSIENT_LOCAL
        pubs = {"points": node.create_publisher(PointCloud2, "/g3t/chunk/points", qos),
                "poses": node.create_publisher(Path, "/g3t/chunk/poses", qos),
                "info": node.create_publisher(String, "/g3t/chunk/info", qos)}
        status, paths = [], []
        node.create_subscription(String, "/g3t/mapper/status", status.append, reliable_qos(10))
        node.create_subscription(Path, "/g3t/path", paths.append, reliable_qos(1, latched=True))
        rh.spin_until(node, lambda: all(p.get_subscription_count() for p in pubs.values()) and status, 30,
                      "mapper_node to connect", [proc])
        rh.spin_for(node, 0.5)
        for i, (_, make, _, _) in enumerate(MAPPER_CASES):  # paced: the mapper's readers keep 10 samples
            for part, msg in renumbered(make(), 1000 + 2 * i).items():
                pubs[part].publish(msg)
            rh.spin_for(node, 0.02)
        for pred in chunks:
            for part, msg in chunk_messages(pred).items():
                pubs[part].publish(msg)
            rh.spin_for(node, 0.02)
        last = lambda: json.loads(status[-1].data)  # noqa: E731
        rh.spin_until(node, lambda: last()["chunks_mapped"] == 3 and last()["parts_waiting"] == 0
                      and not last()["busy"], 60, "the good chunks mapped and the bad parts timed out", [proc])
        rh.spin_until(node, lambda: paths and len(paths[-1].poses) == len(stamps), 20, "the full /g3t/path", [proc])
        final = last()
        assert proc.poll() is None
    finally:
        node.destroy_node()
        rclpy.shutdown()
        rc = rh.stop_node(proc)
    log = (tmp_path / "mapper.log").read_text()
    assert rc == 0, log
    assert "Traceback" not in log, log
    counters = {c for _, _, c, _ in MAPPER_CASES}
    assert all(final[c] >= 1 for c in counters), final
    assert final["chunks_invalid"] + final["parts_discarded"] >= 30 and final["worker_errors"] == 0, final
    path_stamps, T_map_cam = convert.path_to_arrays(paths[-1])
    assert path_stamps.tolist() == stamps.tolist()
    expected = np.stack([np.zeros(len(stamps)), -0.1 * np.arange(len(stamps)), np.zeros(len(stamps))], axis=1)
    np.testing.assert_allclose(T_map_cam[:, :3, 3], expected, atol=1e-4)
