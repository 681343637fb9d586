"""Bags: TUM folder -> bag (ROS 1 bz2, ROS 2 sqlite3 / MCAP) -> frames round trips on the real
freiburg1_rpy data, the written layout, and bad bags."""
from __future__ import annotations

import itertools
import logging
import shutil

import numpy as np
import pytest

from g3t_ros.cli import main
from g3t_ros.io.bag_layout import IMAGE, ROS1, ROS2, BagTopics, typestore
from g3t_ros.io.bag_writer import TumBagWriter
from g3t_ros.io.bags import BagSource, read_bag
from g3t_ros.io.cameras import ROS_DEFAULT_K, TUM_INTRINSICS
from g3t_ros.io.convert import convert_tum_folder
from g3t_ros.io.errors import BagReadError, BagWriteError, MissingTopicsError, UnsupportedEncodingError
from g3t_ros.io.sources import open_sequence, source_kind
from g3t_ros.io.tum_folder import read_tum_folder

N_FRAMES = 20
VARIANTS = {  # name -> (fmt, compress, storage, output name, frames); bz2 of NaN-filled depth is slow: fewer frames
    "ros1-bz2": (ROS1, True, "sqlite3", "fr1.bag", 8),
    "ros2-sqlite3": (ROS2, False, "sqlite3", "fr1_sqlite", N_FRAMES),
    "ros2-mcap-zstd": (ROS2, True, "mcap", "fr1_mcap", N_FRAMES),
}


@pytest.fixture(scope="module")
def reference(tum_rpy):
    return list(itertools.islice(read_tum_folder(tum_rpy), N_FRAMES))


@pytest.fixture(scope="module")
def bags(tum_rpy, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {name: convert_tum_folder(tum_rpy, root / out, fmt, compress, storage, max_frames=n)
            for name, (fmt, compress, storage, out, n) in VARIANTS.items()}


def assert_same_frames(frames, reference):
    assert len(frames) == len(reference)
    for got, ref in zip(frames, reference):
        assert got.stamp_ns == ref.stamp_ns
        np.testing.assert_array_equal(got.rgb, ref.rgb)
        assert got.depth.dtype == np.float32
        np.testing.assert_array_equal(got.depth, ref.depth)  # NaN where the PNG had 0, bit-exact float32
        np.testing.assert_array_equal(got.accel_samples, ref.accel_samples)
        np.testing.assert_allclose(got.accel, ref.accel, rtol=1e-12)
        np.testing.assert_allclose(got.T_world_cam_gt, ref.T_world_cam_gt, atol=1e-9)
        np.testing.assert_array_equal(got.K, TUM_INTRINSICS["freiburg1"])


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_round_trip_real_tum(variant, bags, reference):
    n = VARIANTS[variant][4]
    source = BagSource(bags[variant])
    assert_same_frames(list(source.frames()), reference[:n])
    assert source.stats.frames == n and source.stats.frames_without_depth == 0


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_written_layout_is_the_official_tum_one(variant, bags):
    from rosbags.highlevel import AnyReader

    fmt = VARIANTS[variant][0]
    slash = "/" if fmt == ROS1 else ""
    with AnyReader([bags[variant]]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {
            "/camera/rgb/image_color": IMAGE, "/camera/depth/image": IMAGE,
            "/camera/rgb/camera_info": "sensor_msgs/msg/CameraInfo",
                         "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
            "/imu": "sensor_msgs/msg/Imu", "/tf": "tf/msg/tfMessage" if fmt == ROS1 else "tf2_msgs/msg/TFMessage",
        }
        seen = set()
        for conn, log_ns, raw in reader.messages():
            if conn.topic in seen:
                continue
            seen.add(conn.topic)
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf":
                tf = msg.transforms[0]
                assert (tf.header.frame_id, tf.child_frame_id) == (slash + "world", slash + "kinect")
                continue
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp == log_ns  # bag time = header stamp
            if conn.topic == "/camera/rgb/image_color":
                assert (msg.encoding, msg.header.frame_id) == ("rgb8", slash + "openni_rgb_optical_frame")
            elif conn.topic == "/camera/depth/image":
                depth = np.frombuffer(msg.data, "<f4")
                assert msg.encoding == "32FC1" and np.isnan(depth).any() and not (depth == 0).any()
            elif conn.topic == "/camera/rgb/camera_info":
                K = msg.K if fmt == ROS1 else msg.k
                np.testing.assert_array_equal(np.reshape(K, (3, 3)), TUM_INTRINSICS["freiburg1"])
                assert (msg.width, msg.height) == (640, 480)
            elif conn.topic == "/imu":
                assert 9.0 < np.linalg.norm([msg.linear_acceleration.x, msg.linear_acceleration.y,
                                             msg.linear_acceleration.z]) < 10.6
                assert msg.orientation_covariance[0] == -1
        assert len(seen) == 6
    if variant == "ros1-bz2":
        assert b"compression=bz2" in bags[variant].read_bytes()[:200_000]


@pytest.mark.slow
def test_round_trip_full_sequence_ros1(tum_rpy, tmp_path):
    bag = convert_tum_folder(tum_rpy, tmp_path / "full.bag", ROS1)
    count = 0
    for got, ref in zip(read_bag(bag), read_tum_folder(tum_rpy), strict=True):
        assert got.stamp_ns == ref.stamp_ns
        np.testing.assert_array_equal(got.rgb, ref.rgb)
        np.testing.assert_array_equal(got.depth, ref.depth)
        count += 1
    assert count == 232


def test_official_default_camera_info_is_replaced_by_the_calibration(tum_rpy, tmp_path):
    bag = convert_tum_folder(tum_rpy, tmp_path / "rgbd_dataset_freiburg3_test", ROS2, intrinsics=ROS_DEFAULT_K,
                             max_frames=2)
    np.testing.assert_array_equal(next(read_bag(bag)).K, TUM_INTRINSICS["freiburg3"])
    np.testing.assert_array_equal(next(read_bag(bag, intrinsics="camera_info")).K, ROS_DEFAULT_K)
    np.testing.assert_array_equal(next(read_bag(bag, intrinsics="freiburg2")).K, TUM_INTRINSICS["freiburg2"])
    renamed = shutil.copytree(bag, tmp_path / "no_camera_name")
    np.testing.assert_array_equal(next(read_bag(renamed)).K, ROS_DEFAULT_K)


def test_custom_topics_and_missing_optional_streams(tmp_path):
    topics = BagTopics(rgb="/cam/image", depth="", imu="", tf="")
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    with TumBagWriter(tmp_path / "custom", ROS2, topics=topics) as writer:
        for i in range(3):
            writer.write_rgb(1_000_000_000 + i * 100_000_000, rgb + i, encoding="bgr8")
    frames = list(read_bag(tmp_path / "custom", topics=topics))
    assert [f.stamp_ns for f in frames] == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    np.testing.assert_array_equal(frames[2].rgb, rgb + 2)
    assert all(f.depth is None and f.accel is None and f.K is None and f.T_world_cam_gt is None for f in frames)
    with pytest.raises(MissingTopicsError, match=r"no colour image topic /camera/rgb/image_color; the bag has: "
                                                 r"/cam/image \(sensor_msgs/msg/Image\)"):
        read_bag(tmp_path / "custom")


def test_bag_without_expected_topics_lists_what_it_has(tmp_path):
    with TumBagWriter(tmp_path / "imu_only.bag", ROS1) as writer:
        writer.write_imu(1_000, np.array([0.0, 9.81, 0.0]))
    with pytest.raises(MissingTopicsError, match=r"the bag has: /imu \(sensor_msgs/msg/Imu\)"):
        read_bag(tmp_path / "imu_only.bag")


def test_unsupported_encoding_is_one_clear_error(tmp_path):
    from rosbags.rosbag2 import Writer

    store = typestore(ROS2)
    Image, Header, Time = (store.types[n] for n in (IMAGE, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    msg = Image(header=Header(stamp=Time(sec=1, nanosec=0), frame_id="cam"), height=1, width=2, encoding="yuv422",
                is_bigendian=0, step=4, data=np.zeros(4, np.uint8))
    with Writer(tmp_path / "yuv", version=9) as writer:
        conn = writer.add_connection("/camera/rgb/image_color", IMAGE, typestore=store)
        writer.write(conn, 1_000_000_000, store.serialize_cdr(msg, IMAGE))
    with pytest.raises(UnsupportedEncodingError, match="yuv422"):
        list(read_bag(tmp_path / "yuv"))


def test_truncated_and_random_bags_raise_bag_read_error(bags, tmp_path):
    data = bags["ros1-bz2"].read_bytes()
    for name, content in [("half.bag", data[: len(data) // 2]), ("head.bag", data[:5000]),
                          ("random.bag", np.random.default_rng(0).bytes(100_000)), ("empty.bag", b"")]:
        (tmp_path / name).write_bytes(content)
        with pytest.raises(BagReadError):
            list(read_bag(tmp_path / name))
    (tmp_path / "random.mcap").write_bytes(np.random.default_rng(1).bytes(10_000))
    with pytest.raises(BagReadError):
        list(read_bag(tmp_path / "random.mcap"))
    unindexed = bytearray(data)
    at = unindexed.index(b"index_pos=") + len(b"index_pos=")
    unindexed[at: at + 8] = bytes(8)  # what an interrupted recording leaves
    (tmp_path / "unindexed.bag").write_bytes(bytes(unindexed))
    with pytest.raises(BagReadError, match="not indexed"):
        read_bag(tmp_path / "unindexed.bag")
    for variant, pattern in (("ros2-sqlite3", "*.db3"), ("ros2-mcap-zstd", "*.mcap")):
        cut = shutil.copytree(bags[variant], tmp_path / f"cut_{variant}")
        storage_file = next(cut.glob(pattern))
        storage_file.write_bytes(storage_file.read_bytes()[: storage_file.stat().st_size // 2])
        with pytest.raises(BagReadError):
            list(read_bag(cut))
    broken = shutil.copytree(bags["ros2-sqlite3"], tmp_path / "broken_ros2")
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagReadError):
        list(read_bag(broken))
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagReadError, match="expected a ROS 1 .bag file"):
        read_bag(tmp_path / "notes.txt")


def test_corrupt_chunk_in_the_middle_raises_bag_read_error(bags, tmp_path):
    data = bytearray(bags["ros1-bz2"].read_bytes())
    middle = len(data) // 2
    data[middle: middle + 4096] = bytes(4096)
    (tmp_path / "corrupt.bag").write_bytes(bytes(data))
    with pytest.raises(BagReadError):
        list(read_bag(tmp_path / "corrupt.bag"))


def test_open_sequence_dispatches_bags(bags, reference):
    assert source_kind(bags["ros2-mcap-zstd"]) == "bag"
    got = list(itertools.islice(open_sequence(bags["ros2-mcap-zstd"]), 2))
    assert [f.stamp_ns for f in got] == [f.stamp_ns for f in reference[:2]]


def test_writer_refuses_to_overwrite_and_cleans_up_on_error(tmp_path):
    (tmp_path / "exists.bag").write_bytes(b"x")
    with pytest.raises(BagWriteError, match="exists already"):
        TumBagWriter(tmp_path / "exists.bag", ROS1)
    with pytest.raises(BagWriteError, match="end in .bag"):
        TumBagWriter(tmp_path / "noext", ROS1)
    with pytest.raises(RuntimeError):
        with TumBagWriter(tmp_path / "partial", ROS2) as writer:
            writer.write_imu(1, np.zeros(3))
            raise RuntimeError("interrupted")
    assert not (tmp_path / "partial").exists()


def test_cli_convert_tum(tum_rpy, tmp_path, capsys):
    out = tmp_path / "cli.bag"
    assert main(["convert-tum", str(tum_rpy), str(out), "--max-frames", "3"]) == 0
    assert [f.stamp_ns for f in read_bag(out)] == [1305031229_528748000, 1305031229_628753000, 1305031229_729064000]
    capsys.readouterr()
    for argv in (["convert-tum", str(tmp_path / "missing"), str(tmp_path / "x.bag")],
                 ["convert-tum", str(tum_rpy), str(out)],  # exists already
                 ["convert-tum", str(tum_rpy), str(tmp_path / "y"), "--format", "ros1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("g3t convert-tum: error: ") and err.count("\n") == 1 and "Traceback" not in err


def test_cli_warns_about_malformed_lines(tmp_path, capsys, caplog):
    from test_io_tum_folder import write_folder

    folder = write_folder(tmp_path / "rgbd_dataset_freiburg1_x", extra_accel_lines=["bad line"])
    with caplog.at_level(logging.WARNING):
        assert main(["convert-tum", str(folder), str(tmp_path / "x"), "--format", "ros2"]) == 0
    assert "skipped 1 malformed line(s)" in caplog.text
    frames = list(read_bag(tmp_path / "x"))
    assert len(frames) == 3 and frames[2].depth is None and frames[0].depth is not None



def test_late_streams_within_the_horizon_still_join_their_frame(tmp_path):
    """Depth logged 0.4 s and IMU 0.3 s after their header stamps (recorder latency) still pair
    by header stamp; a colour image logged 3.5 s late (beyond the 1 s horizon) would break the
    time order, so it is skipped and counted."""
    delay_ns = {"/camera/depth/image": 400_000_000, "/imu": 300_000_000, "/camera/rgb/image_color": 0}
    rgb = np.zeros((2, 2, 3), np.uint8)
    with TumBagWriter(tmp_path / "late", ROS2) as writer:
        write = writer._writer.write
        writer._writer.write = lambda conn, log_ns, raw: write(conn, log_ns + delay_ns[conn.topic], raw)
        for i in range(5):
            stamp = 1_000_000_000 * (i + 1)
            writer.write_rgb(stamp, rgb + i)
            writer.write_depth(stamp + 1_000_000, np.full((2, 2), 1.0 + i, np.float32))
            for k in range(-2, 3):
                writer.write_imu(stamp + k * 10_000_000, np.array([i, k, 9.81]))
        delay_ns["/camera/rgb/image_color"] = 3_500_000_000
        writer.write_rgb(1_500_000_000, rgb)
    source = BagSource(tmp_path / "late", horizon_s=1.0)
    frames = list(source.frames())
    assert [f.stamp_ns for f in frames] == [1_000_000_000 * (i + 1) for i in range(5)]
    for i, f in enumerate(frames):
        assert f.depth is not None and f.depth[0, 0] == np.float32(1.0 + i)
        assert f.accel_samples.shape == (5, 3)
        np.testing.assert_allclose(f.accel, [i, 0.0, 9.81])
        np.testing.assert_array_equal(f.rgb, rgb + i)
    assert source.stats.skipped_out_of_order == 1


def test_ros2_messages_deserialize_with_rclpy(bags):
    """The CDR bytes rosbags wrote are what ROS 2 itself reads (rclpy's own deserializer)."""
    serialization = pytest.importorskip("rclpy.serialization")
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import CameraInfo, Image, Imu

    ros_types = {"/camera/rgb/image_color": Image, "/camera/depth/image": Image,
                 "/camera/rgb/camera_info": CameraInfo, "/imu": Imu}
    seen = {}
    with AnyReader([bags["ros2-sqlite3"]]) as reader:
        for conn, _, raw in reader.messages([c for c in reader.connections if c.topic in ros_types]):
            seen.setdefault(conn.topic, serialization.deserialize_message(bytes(raw), ros_types[conn.topic]))
            if len(seen) == len(ros_types):
                break
    rgb, depth = seen["/camera/rgb/image_color"], seen["/camera/depth/image"]
    assert (rgb.encoding, rgb.width, rgb.height, rgb.step) == ("rgb8", 640, 480, 1920)
    assert rgb.header.frame_id == "openni_rgb_optical_frame"
    assert rgb.header.stamp.sec == 1305031229 and rgb.header.stamp.nanosec == 528748000
    assert depth.encoding == "32FC1" and len(depth.data) == 640 * 480 * 4
    np.testing.assert_array_equal(np.reshape(seen["/camera/rgb/camera_info"].k, (3, 3)), TUM_INTRINSICS["freiburg1"])
    a = seen["/imu"].linear_acceleration
    assert 9.0 < np.linalg.norm([a.x, a.y, a.z]) < 10.6
