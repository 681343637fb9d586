"""bz2 ROS 1 bags: the chunk read-ahead (same messages as rosbags, in the same order, for any
topic / time selection and pass), ``g3t convert-bag`` round trips (ROS 1 none / lz4, ROS 2
sqlite3 / MCAP zstd), its refusals, and damaged chunks as one clear BagReadError."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from g3t_ros.cli import main
from g3t_ros.io import readahead
from g3t_ros.io.bag_layout import ROS1, ROS2, TF_TYPES, TUM_TOPICS, typestore
from g3t_ros.io.bag_selection import BagSelection
from g3t_ros.io.bags import BagSource, open_reader
from g3t_ros.io.convert_bag import convert_bag
from g3t_ros.io.errors import BagReadError, BagWriteError, MissingTopicsError

FRAMES = 8  # colour images in tum_bz2_bag (conftest)


def plain_messages(path, topics=None, start=None, stop=None) -> list[tuple]:
    """(topic, msgtype, bag ns, bytes) of every message as rosbags alone reads it."""
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        return [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages(conns, start, stop)]
    finally:
        reader.close()


def bag_start_ns(path) -> int:
    reader = open_reader(path)
    try:
        return reader.start_time
    finally:
        reader.close()


def chunk_positions(path) -> list[int]:
    reader = open_reader(path)
    try:
        return sorted(reader.readers[0].chunks)
    finally:
        reader.close()


def test_the_test_bag_has_more_bz2_chunks_than_one_worker_reads_ahead(tum_bz2_bag):
    from rosbags.rosbag1.reader import decompressors

    reader = open_reader(tum_bz2_bag)
    chunks = list(reader.readers[0].chunks.values())
    reader.close()
    assert len(chunks) > 2 * readahead.CHUNKS_AHEAD_PER_WORKER
    assert all(c.decompressor is decompressors["bz2"] for c in chunks)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_read_ahead_yields_exactly_what_rosbags_yields(tum_bz2_bag, workers):
    start = bag_start_ns(tum_bz2_bag) + 250_000_000
    stop = start + 400_000_000
    cases = [(None, None, None), ([TUM_TOPICS.imu], None, None), ([TUM_TOPICS.depth, TUM_TOPICS.rgb], start, None),
             ([TUM_TOPICS.imu, TUM_TOPICS.rgb], start, stop), (None, None, stop)]
    for topics, t0, t1 in cases:
        reader = open_reader(tum_bz2_bag)
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        stats = readahead.ReadAheadStats()
        got = [(c.topic, c.msgtype, t, bytes(raw))
               for c, t, raw in readahead.messages(reader, conns, t0, t1, workers=workers, stats=stats)]
        reader.close()
        assert got == plain_messages(tum_bz2_bag, topics, t0, t1), (topics, t0, t1)
        assert stats.chunks > 0 and stats.payload_bytes > stats.compressed_bytes > 0 and stats.cpu_seconds > 0


def test_consecutive_passes_on_one_reader_stay_in_step(tum_bz2_bag):
    """A pass that begins in the chunk rosbags still holds from the last one must not expect it
    to be decompressed again (and a pass that comes back to an earlier chunk reads it again)."""
    reader = open_reader(tum_bz2_bag)
    middle = (reader.start_time + reader.end_time) // 2
    try:
        first = [(c.topic, t) for c, t, _ in readahead.messages(reader, stop=middle, workers=1)]
        second = [(c.topic, t) for c, t, _ in readahead.messages(reader, start=middle, workers=1)]
        again = [(c.topic, t) for c, t, _ in readahead.messages(reader, workers=1)]
    finally:
        reader.close()
    whole = [(topic, t) for topic, _, t, _ in plain_messages(tum_bz2_bag)]
    assert first + second == whole and again == whole


def test_stopping_a_pass_early_leaves_no_threads_and_the_reader_as_it_was(tum_bz2_bag):
    reader = open_reader(tum_bz2_bag)
    bag = reader.readers[0]
    chunks_before, threads_before = bag.chunks, threading.active_count()
    messages = readahead.messages(reader, workers=2)
    head = [next(messages) for _ in range(5)]
    assert threading.active_count() > threads_before  # the workers run
    messages.close()
    assert threading.active_count() == threads_before and bag.chunks is chunks_before
    rest = [(c.topic, t) for c, t, _ in reader.messages()]  # rosbags alone, on the same reader
    reader.close()
    assert len(head) == 5 and rest == [(topic, t) for topic, _, t, _ in plain_messages(tum_bz2_bag)]


def test_bag_source_frames_are_the_same_with_and_without_read_ahead(tum_bz2_bag, monkeypatch):
    with_read_ahead = list(BagSource(tum_bz2_bag).frames())
    monkeypatch.setattr(readahead, "usable_cores", lambda: 0)  # workers=None -> 0: rosbags alone
    without = list(BagSource(tum_bz2_bag).frames())
    assert len(with_read_ahead) == len(without) == FRAMES
    for a, b in zip(with_read_ahead, without):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_ros1_conversion_keeps_every_message_byte_for_byte(tum_bz2_bag, tmp_path, compression):
    from rosbags.rosbag1.reader import decompressors

    out = tmp_path / f"fr1_{compression}.bag"
    stats = convert_bag(tum_bz2_bag, out, compression=compression)
    original = plain_messages(tum_bz2_bag)
    assert plain_messages(out) == original and stats.messages == len(original)
    reader = open_reader(out)
    kept = {(c.topic, c.msgtype, c.msgdef.data, c.digest) for c in reader.connections}
    chunks = list(reader.readers[0].chunks.values())
    reader.close()
    source = open_reader(tum_bz2_bag)
    assert kept == {(c.topic, c.msgtype, c.msgdef.data, c.digest) for c in source.connections}
    source.close()
    assert chunks and all(c.decompressor is decompressors[compression] for c in chunks)
    d = stats.decompressed
    assert d.chunks == len(chunk_positions(tum_bz2_bag)) and d.payload_bytes > 3 * d.compressed_bytes
    assert d.cpu_seconds > 0
    assert stats.message_bytes == sum(len(m[3]) for m in original) and stats.seconds > 0
    assert "MB/s" in stats.summary(out) and "floor" in stats.summary(out)


@pytest.mark.parametrize("storage, compression", [("sqlite3", "none"), ("mcap", "zstd")])
def test_ros2_conversion_holds_the_cdr_of_every_message_at_its_stamp(tum_bz2_bag, tmp_path, storage, compression):
    out = tmp_path / f"fr1_{storage}"
    stats = convert_bag(tum_bz2_bag, out, fmt=ROS2, compression=compression, storage=storage)
    store = typestore(ROS2)
    expected = [(topic, TF_TYPES[ROS2] if msgtype == TF_TYPES[ROS1] else msgtype, t,
                 bytes(store.ros1_to_cdr(raw, msgtype))) for topic, msgtype, t, raw in plain_messages(tum_bz2_bag)]
    assert plain_messages(out) == expected and stats.messages == len(expected) and not stats.skipped_topics
    # and the project's reader makes the same frames of it (images, depth, IMU, ground truth on /tf)
    for a, b in zip(BagSource(out).frames(), BagSource(tum_bz2_bag).frames(), strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.accel_samples, b.accel_samples)
        np.testing.assert_array_equal(a.T_world_cam_gt, b.T_world_cam_gt)


def test_ros2_conversion_leaves_out_a_topic_whose_type_differs_in_ros2(tmp_path):
    from rosbags.rosbag1 import Writer

    ros1 = typestore(ROS1)
    types = ros1.types
    marker = types["visualization_msgs/msg/Marker"](
        header=types["std_msgs/msg/Header"](seq=0, stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                            frame_id="/world"),
        ns="n", id=1, type=2, action=0,
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=types["geometry_msgs/msg/Vector3"](x=1.0, y=1.0, z=1.0),
        color=types["std_msgs/msg/ColorRGBA"](r=1.0, g=0.0, b=0.0, a=1.0),
        lifetime=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
        points=[], colors=[], text="", mesh_resource="", mesh_use_embedded_materials=False)
    imu = types["sensor_msgs/msg/Imu"]  # converts: only the header differs
    src = tmp_path / "markers.bag"
    with Writer(src) as writer:
        m = writer.add_connection("/cortex_marker", "visualization_msgs/msg/Marker", typestore=ros1)
        i = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ros1)
        writer.write(m, 1_000_000_000, ros1.serialize_ros1(marker, "visualization_msgs/msg/Marker"))
        writer.write(i, 1_000_000_001, ros1.serialize_ros1(imu(
            header=marker.header, orientation=marker.pose.orientation, orientation_covariance=np.zeros(9),
            angular_velocity=marker.scale, angular_velocity_covariance=np.zeros(9),
            linear_acceleration=marker.scale, linear_acceleration_covariance=np.zeros(9)), "sensor_msgs/msg/Imu"))
    stats = convert_bag(src, tmp_path / "markers_ros2", fmt=ROS2)
    assert list(stats.skipped_topics) == ["/cortex_marker"]
    assert "differs between ROS 1 and ROS 2" in stats.skipped_topics["/cortex_marker"]
    kept = [m[:3] for m in plain_messages(tmp_path / "markers_ros2")]
    assert kept == [("/imu", "sensor_msgs/msg/Imu", 1_000_000_001)]
    assert "left out /cortex_marker" in stats.summary(tmp_path / "markers_ros2")


@pytest.mark.parametrize("argv, message", [
    (["--compression", "zstd"], "a ros1 bag holds none or lz4 compression, not zstd (zstd needs --format ros2)"),
    (["--format", "ros2", "--compression", "lz4"],
     "a ros2 bag holds none or zstd compression, not lz4 (lz4 needs --format ros1)"),
])
def test_cli_refuses_a_compression_the_format_cannot_hold(tum_bz2_bag, tmp_path, capsys, argv, message):
    out = tmp_path / ("out" if "ros2" in argv else "out.bag")
    assert main(["convert-bag", str(tum_bz2_bag), str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert err == f"g3t convert-bag: error: {message}\n" and not out.exists()


def test_cli_converts_and_reports_its_speed(tum_bz2_bag, tmp_path, capsys):
    out = tmp_path / "fr1.bag"
    assert main(["convert-bag", str(tum_bz2_bag), str(out)]) == 0
    report = capsys.readouterr().out
    assert report.startswith(f"{out}: {len(plain_messages(tum_bz2_bag))} messages") and "MB/s" in report
    assert "x its floor of" in report
    again = tmp_path / "fr1_lz4.bag"  # from a bag without compressed chunks
    assert main(["convert-bag", str(out), str(again), "--compression", "lz4"]) == 0
    assert "the input had no compressed chunks" in capsys.readouterr().out
    assert plain_messages(again) == plain_messages(tum_bz2_bag)
    assert main(["convert-bag", str(tum_bz2_bag), str(out)]) == 2  # never overwrites
    assert "exists already" in capsys.readouterr().err
    assert main(["convert-bag", str(tmp_path / "missing.bag"), str(tmp_path / "x.bag")]) == 2
    assert capsys.readouterr().err == f"g3t convert-bag: error: bag not found: {tmp_path / 'missing.bag'}\n"


def test_convert_refuses_a_ros2_input_and_an_existing_output(tum_bz2_bag, tmp_path):
    ros2 = convert_bag(tum_bz2_bag, tmp_path / "r2", fmt=ROS2)
    assert ros2.messages > 0
    with pytest.raises(BagReadError, match="reads ROS 1 bags"):
        convert_bag(tmp_path / "r2", tmp_path / "again.bag")
    with pytest.raises(BagWriteError, match="exists already"):
        convert_bag(tum_bz2_bag, tmp_path / "r2", fmt=ROS2)


def corrupt_chunk(tum_bz2_bag, tmp_path, index: int = 3):
    """A copy of the bag with 64 bytes in the middle of chunk ``index``'s bz2 data overwritten."""
    reader = open_reader(tum_bz2_bag)
    pos = sorted(reader.readers[0].chunks)[index]
    chunk = reader.readers[0].chunks[pos]
    reader.close()
    data = bytearray(tum_bz2_bag.read_bytes())
    at = chunk.datapos + chunk.datasize // 2
    data[at: at + 64] = bytes(64)
    broken = tmp_path / "corrupt.bag"
    broken.write_bytes(bytes(data))
    return broken, pos


@pytest.mark.timeout(60)
def test_a_corrupt_bz2_chunk_is_one_clear_bag_read_error(tum_bz2_bag, tmp_path):
    broken, pos = corrupt_chunk(tum_bz2_bag, tmp_path)
    selection = BagSelection(broken)
    with pytest.raises(BagReadError, match=rf"bag unreadable after \d+ messages \(chunk at byte {pos} does not "
                                           rf"decompress"):
        list(selection.messages())
    selection.close()
    with pytest.raises(BagReadError, match=f"chunk at byte {pos} does not decompress"):
        list(BagSource(broken).frames())
    with pytest.raises(BagReadError, match=f"chunk at byte {pos} does not decompress"):
        convert_bag(broken, tmp_path / "out.bag")
    assert not (tmp_path / "out.bag").exists()
    with pytest.raises(BagReadError, match=f"chunk at byte {pos} does not decompress"):
        convert_bag(broken, tmp_path / "out_ros2", fmt=ROS2, compression="zstd")
    assert not (tmp_path / "out_ros2").exists()


@pytest.mark.timeout(60)
def test_a_truncated_bz2_bag_is_one_clear_bag_read_error(tum_bz2_bag, tmp_path):
    data = tum_bz2_bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagReadError, match="not a readable ROS 1 or ROS 2 bag"):
        BagSelection(cut)
    with pytest.raises(BagReadError):
        convert_bag(cut, tmp_path / "out.bag")
    assert not (tmp_path / "out.bag").exists()


def test_selection_checks_topics_start_and_duration(tum_bz2_bag):
    with pytest.raises(MissingTopicsError, match="no topic /nope; the bag has: /camera/depth/camera_info, "):
        BagSelection(tum_bz2_bag, topics=["/imu", "/nope"])
    with pytest.raises(ValueError, match=r"start 30 s is outside the bag, which holds \d+\.\d{3} s"):
        BagSelection(tum_bz2_bag, start_s=30)
    with pytest.raises(ValueError, match="duration must be > 0 s"):
        BagSelection(tum_bz2_bag, duration_s=0)
    rgb = [t for _, _, t, _ in plain_messages(tum_bz2_bag, [TUM_TOPICS.rgb])]
    offset_s = (rgb[2] - bag_start_ns(tum_bz2_bag)) * 1e-9 - 0.01  # just before colour image 2
    selection = BagSelection(tum_bz2_bag, topics=[TUM_TOPICS.rgb], start_s=offset_s, duration_s=0.25)
    start = selection.reader.start_time + round(offset_s * 1e9)
    got = [(c.topic, t) for c, t, _ in selection.messages()]
    window = plain_messages(tum_bz2_bag, [TUM_TOPICS.rgb], start, start + 250_000_000)
    assert got == [(topic, t) for topic, _, t, _ in window]
    assert [t for _, t in got][:2] == rgb[2:4] and selection.seconds == pytest.approx(0.25)
    assert [(c.topic, t) for c, t, _ in selection.messages()] == got  # again: a second pass (--loop)
    selection.close()
