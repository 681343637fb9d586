"""Message conversions of g3t_ros.ros.convert, checked through real CDR serialisation."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2, PointField  # noqa: E402

from g3t_ros.chunk import ChunkPrediction  # noqa: E402
from g3t_ros.geometry.rotations import pose_from_tq  # noqa: E402
from g3t_ros.io.errors import UnsupportedEncodingError  # noqa: E402
from g3t_ros.ros import convert  # noqa: E402

pytestmark = pytest.mark.ros


def roundtrip(msg):
    """Serialise to CDR and back, as DDS does."""
    return deserialize_message(serialize_message(msg), type(msg))


def make_chunk(n=3, h=12, w=16, chunk_id=7, seed=0) -> ChunkPrediction:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    T = pose_from_tq(rng.normal(size=(n, 3)), q)
    R_grav_cam = pose_from_tq(np.zeros((n, 3)), rng.normal(size=(n, 4)))[:, :3, :3]
    K = np.array([[20.0, 0, 7.5], [0, 21.0, 5.5], [0, 0, 1]])
    return ChunkPrediction(
        chunk_id=chunk_id, kind="loop", stamps=1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 33_333_333,
        frame="gravity", points=rng.normal(size=(n, h, w, 3)).astype(np.float32),
        conf=rng.uniform(0, 5, size=(n, h, w)).astype(np.float32),
        colors=rng.integers(0, 256, size=(n, h, w, 3), dtype=np.uint8), T_chunk_cam=T, R_grav_cam=R_grav_cam,
        intrinsics=np.repeat(K[None], n, axis=0), metric=True, info={"inliers": 123, "note": "x"},
    ).validate()


def test_chunk_roundtrip_full_resolution_is_exact():
    pred = make_chunk()
    msgs = [roundtrip(convert.chunk_cloud_msg(pred)), roundtrip(convert.chunk_poses_msg(pred)),
            roundtrip(convert.chunk_info_msg(pred))]
    cloud = msgs[0]
    assert (cloud.height, cloud.width, cloud.point_step) == (3 * 12, 16, 20)
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "confidence", "rgb"]
    assert all(f.datatype == PointField.FLOAT32 for f in cloud.fields)
    assert cloud.header.frame_id == "g3t_chunk_7" == msgs[1].header.frame_id
    assert convert.stamp_to_ns(cloud.header.stamp) == pred.stamps[0]
    back = convert.chunk_from_messages(*msgs)
    assert back.chunk_id == 7 and back.kind == "loop" and back.frame == "gravity" and back.metric
    np.testing.assert_array_equal(back.stamps, pred.stamps)
    np.testing.assert_array_equal(back.points, pred.points)
    np.testing.assert_array_equal(back.conf, pred.conf)
    np.testing.assert_array_equal(back.colors, pred.colors)
    np.testing.assert_allclose(back.T_chunk_cam, pred.T_chunk_cam, atol=1e-12)
    np.testing.assert_allclose(back.R_grav_cam, pred.R_grav_cam, atol=0)
    np.testing.assert_allclose(back.intrinsics, pred.intrinsics, atol=0)
    assert back.info == {"inliers": 123, "note": "x"}
    assert [convert.stamp_to_ns(p.header.stamp) for p in msgs[1].poses] == pred.stamps.tolist()


def test_chunk_stride_subsamples_pixels_and_rescales_intrinsics():
    pred = make_chunk(h=12, w=16)
    stride = 4
    back = convert.chunk_from_messages(convert.chunk_cloud_msg(pred, stride), convert.chunk_poses_msg(pred),
                                       convert.chunk_info_msg(pred, stride))
    assert back.size_hw == (3, 4)
    np.testing.assert_array_equal(back.points, pred.points[:, ::4, ::4])
    np.testing.assert_array_equal(back.colors[1, 2, 3], pred.colors[1, 8, 12])
    # A point seen at full-resolution pixel (u, v) = (12, 8) lands at transported pixel (3, 2).
    X = np.linalg.inv(pred.intrinsics[0]) @ np.array([12.0, 8.0, 1.0]) * 2.5
    uvw = back.intrinsics[0] @ X
    np.testing.assert_allclose(uvw[:2] / uvw[2], [3.0, 2.0], atol=1e-12)
    assert json.loads(convert.chunk_info_json(pred, stride))["size_hw"] == [3, 4]


def test_chunk_messages_that_do_not_belong_together_are_rejected():
    a, b = make_chunk(chunk_id=1), make_chunk(chunk_id=2)
    with pytest.raises(convert.MessageError, match="headers differ"):
        convert.chunk_from_messages(convert.chunk_cloud_msg(a), convert.chunk_poses_msg(b), convert.chunk_info_msg(a))
    with pytest.raises(convert.MessageError, match="info is for chunk 2"):
        convert.chunk_from_messages(convert.chunk_cloud_msg(a), convert.chunk_poses_msg(a), convert.chunk_info_msg(b))
    cloud = convert.chunk_cloud_msg(a)
    cloud.height, cloud.data = 35, cloud.data[: 35 * cloud.row_step]
    with pytest.raises(convert.MessageError, match="not a multiple"):
        convert.chunk_from_messages(cloud, convert.chunk_poses_msg(a), convert.chunk_info_msg(a))
    with pytest.raises(convert.MessageError, match="does not name a chunk"):
        convert.chunk_id_of("map")


def test_map_cloud_roundtrip_and_packed_rgb_bytes():
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(500, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(500, 3), dtype=np.uint8)
    rgb[0] = (0x12, 0x34, 0x56)
    msg = roundtrip(convert.map_cloud_msg(xyz, rgb, 42, "map"))
    assert (msg.height, msg.width, msg.point_step, msg.header.frame_id) == (1, 500, 16, "map")
    # Byte layout RViz / Foxglove read: little-endian uint32 0x00RRGGBB at offset 12.
    assert bytes(msg.data[12:16]) == bytes([0x56, 0x34, 0x12, 0x00])
    xyz2, rgb2 = convert.cloud_to_xyz_rgb(msg)
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)


def test_cloud_reader_honours_offsets_padding_and_rejects_missing_fields():
    # A cloud written by someone else: rgb first, 8 bytes padding per point, 8 bytes per row.
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], np.float32)
    rgb = np.array([[255, 0, 1], [2, 3, 4]], np.uint8)
    raw = np.zeros((1, 2 * 24 + 8), np.uint8)
    for i in range(2):
        rec = np.concatenate([convert.pack_rgb(rgb[i]).reshape(1), pts[i], np.zeros(2, np.float32)])
        raw[0, 24 * i: 24 * (i + 1)] = rec.view(np.uint8)
    fields = [PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1)
              for n, o in (("rgb", 0), ("x", 4), ("y", 8), ("z", 12))]
    msg = PointCloud2(height=1, width=2, fields=fields, point_step=24, row_step=56, data=raw.tobytes())
    xyz, colours = convert.cloud_to_xyz_rgb(roundtrip(msg))
    np.testing.assert_array_equal(xyz, pts)
    np.testing.assert_array_equal(colours, rgb)
    msg.fields = fields[1:]
    with pytest.raises(convert.MessageError, match="lacks field"):
        convert.cloud_to_xyz_rgb(msg)


def test_images_roundtrip_and_unknown_encoding_is_typed():
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, size=(6, 5, 3), dtype=np.uint8)
    for enc in ("rgb8", "bgr8", "bgra8"):
        msg = roundtrip(convert.numpy_to_image(rgb, enc, 5, "cam"))
        assert msg.encoding == enc and msg.header.frame_id == "cam"
        np.testing.assert_array_equal(convert.image_to_numpy(msg), rgb)
    depth = np.array([[1.5, np.nan], [0.25, 3.0]], np.float32)
    got = convert.image_to_numpy(roundtrip(convert.numpy_to_image(depth, "32FC1", 5)))
    np.testing.assert_array_equal(np.isnan(got), np.isnan(depth))
    np.testing.assert_allclose(got[~np.isnan(got)], depth[~np.isnan(depth)])
    bad = Image(height=1, width=1, encoding="yuv422_weird", step=2, data=b"\0\0")
    with pytest.raises(UnsupportedEncodingError, match="yuv422_weird"):
        convert.image_to_numpy(bad)


def test_compressed_images_decode_with_opencv():
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, size=(8, 10, 3), dtype=np.uint8)
    png = roundtrip(convert.numpy_to_compressed(rgb, 9, fmt="png"))
    np.testing.assert_array_equal(convert.compressed_to_numpy(png), rgb)
    smooth = np.full((16, 16, 3), (200, 100, 50), np.uint8)
    jpg = convert.compressed_to_numpy(convert.numpy_to_compressed(smooth, 9))
    assert np.abs(jpg.astype(int) - smooth).max() <= 3  # colour order kept (RGB, not BGR)
    import cv2
    from sensor_msgs.msg import CompressedImage
    mm = np.array([[0, 1000], [2500, 65535]], np.uint16)
    depth = convert.compressed_to_numpy(CompressedImage(format="png", data=cv2.imencode(".png", mm)[1].tobytes()),
                                        depth=True)
    np.testing.assert_allclose(depth, [[np.nan, 1.0], [2.5, 65.535]])
    from g3t_ros.io.errors import ImageDecodeError
    with pytest.raises(ImageDecodeError):
        convert.compressed_to_numpy(CompressedImage(format="jpeg", data=b"not a jpeg"))


def test_camera_info_imu_and_poses():
    info = CameraInfo(k=[517.3, 0.0, 318.6, 0.0, 516.5, 255.3, 0.0, 0.0, 1.0])
    K = [[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1]]
    np.testing.assert_array_equal(convert.camera_info_to_K(roundtrip(info)), K)
    with pytest.raises(convert.MessageError, match="no valid intrinsics"):
        convert.camera_info_to_K(CameraInfo())
    imu = Imu()
    imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = 0.1, -9.7, 0.3
    np.testing.assert_array_equal(convert.imu_to_accel(roundtrip(imu)), [0.1, -9.7, 0.3])
    T = pose_from_tq(np.array([1.0, -2.0, 3.0]), np.array([0.1, 0.2, 0.3, 0.9]))
    np.testing.assert_allclose(convert.pose_to_matrix(roundtrip(convert.pose_stamped(T, 3, "map")).pose), T, atol=1e-12)
    stamps, Ts = convert.path_to_arrays(roundtrip(convert.path_msg(np.array([5, 7]), np.stack([T, np.eye(4)]), "map")))
    assert stamps.tolist() == [5, 7]
    np.testing.assert_allclose(Ts[0], T, atol=1e-12)
    assert convert.stamp_to_ns(convert.ns_to_stamp(1_700_000_000_123_456_789)) == 1_700_000_000_123_456_789
