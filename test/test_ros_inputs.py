"""The inference node's input checks (g3t_ros.ros.inputs) and its counters (g3t_ros.ros.counters),
no DDS: stamp order and future stamps, stream size, camera_info size, raw image headers, and
counter names that cannot be misspelt; known answers."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sensor_msgs")

from sensor_msgs.msg import CameraInfo  # noqa: E402

from g3t_ros.counting import CountingWarner  # noqa: E402
from g3t_ros.ros import convert  # noqa: E402
from g3t_ros.ros.counters import Counts, InferenceCounter, NodeCounter, PairingCounter  # noqa: E402
from g3t_ros.ros.inputs import FrameDecoder, ImageSize, Intrinsics, StampCheck, parameter_intrinsics  # noqa: E402
from g3t_ros.ros.pairing import Paired  # noqa: E402

pytestmark = pytest.mark.ros
S = 1_000_000_000
K = np.array([[20.0, 0.0, 15.5], [0.0, 20.0, 11.5], [0.0, 0.0, 1.0]])


class Lines:
    """A logger that keeps its warnings."""

    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


@pytest.fixture
def counted():
    """(counts, report, log): the node's counters and a CountingWarner over them that logs every
    report (no rate limit)."""
    counts, log = Counts(InferenceCounter, PairingCounter, NodeCounter), Lines()
    return counts, CountingWarner(log, counts, period_s=0.0), log


def changed(counts) -> dict:
    return {name: n for name, n in counts.items() if n}


def test_stamps_must_increase_per_ordered_stream_and_not_lie_in_the_future(counted):
    counts, report, log = counted
    now = [100 * S]
    check = StampCheck(report, lambda: now[0], {"depth": InferenceCounter.DEPTH_STAMPS_NOT_INCREASING,
                                                "imu": InferenceCounter.IMU_STAMPS_NOT_INCREASING})
    accepted = [check.accept(stream, stamp) for stream, stamp in [
        ("depth", 10 * S), ("depth", 10 * S),  # duplicate
        ("depth", 9 * S),  # out of order
        ("depth", 11 * S), ("imu", 5 * S),  # each stream has its own order
        ("imu", 4 * S), ("image", 3 * S), ("image", 3 * S),  # colour order is the keyframe selector's
        ("imu", 161 * S),  # 61 s ahead of the node clock
        ("imu", 160 * S),  # 60 s ahead: accepted
    ]]
    assert accepted == [True, False, False, True, True, False, True, True, False, True]
    assert changed(counts) == {"depth_stamps_not_increasing": 2, "imu_stamps_not_increasing": 1,
                               "stamps_in_future": 1}
    assert "depth stamp 9000000000 ns does not increase (last 10000000000 ns): skipped" in log.lines[1]
    assert "61 s in the future of the node clock" in log.lines[-1]
    now[0] = 0  # a clock that does not run yet (sim time before the first /clock): no future check
    assert check.accept("image", 10**6 * S)


def test_the_first_image_fixes_the_stream_size(counted):
    counts, report, log = counted
    size = ImageSize(report)
    sizes = [(24, 32), (24, 32), (12, 16), (32, 24), (24, 32)]
    assert [size.accept(hw, k) for k, hw in enumerate(sizes)] == [True, True, False, False, True]
    assert size.hw == (24, 32) and changed(counts) == {"size_changes": 2}
    assert log.lines[0].startswith("image at 2 ns is 16x12, the stream is 32x24: skipped")


def camera_info(height: int, width: int, k=K) -> CameraInfo:
    return CameraInfo(height=height, width=width, k=np.asarray(k, float).ravel().tolist())


def test_camera_info_is_used_only_for_images_of_its_size(counted):
    counts, report, _ = counted
    size = ImageSize(report)
    intrinsics = Intrinsics(report, size, None, None)
    assert not intrinsics.from_parameters
    assert intrinsics.for_size((24, 32)) == (None, None)  # none received yet
    intrinsics.camera_info(camera_info(24, 32, k=np.zeros((3, 3))))  # uncalibrated
    intrinsics.camera_info(camera_info(48, 64))  # before the first image: any size is taken
    assert intrinsics.for_size((24, 32))[0] is None  # ... but only used for its own
    size.accept((24, 32), 0)
    intrinsics.camera_info(camera_info(48, 64))  # now the stream's size is known: ignored
    intrinsics.camera_info(camera_info(0, 0))  # 0x0: any size
    K_got, distortion = intrinsics.for_size((24, 32))
    np.testing.assert_array_equal(K_got, K)
    assert distortion is None
    assert changed(counts) == {"camera_info_invalid": 3}


def test_camera_info_distortion_as_camera_yaml_takes_it(counted):
    """4 plumb-bob coefficients (k1, k2, p1, p2, as a camera.yaml may hold and the bag writer
    writes) get k3 = 0; 5 and 8 are taken as they are; zeros are none; another model is refused
    with its camera_info, counted."""
    counts, report, _ = counted
    size = ImageSize(report)
    intrinsics = Intrinsics(report, size, None, None)
    cases = {(0.1, -0.2, 0.01, 0.02): [0.1, -0.2, 0.01, 0.02, 0.0], (0.1, -0.2, 0.01, 0.02, 0.3):
             [0.1, -0.2, 0.01, 0.02, 0.3], tuple(range(1, 9)): list(range(1, 9)), (0.0,) * 5: None}
    for d, expected in cases.items():
        msg = camera_info(24, 32)
        msg.d, msg.distortion_model = list(map(float, d)), "plumb_bob" if len(d) < 8 else "rational_polynomial"
        intrinsics.camera_info(msg)
        got = intrinsics.for_size((24, 32))[1]
        assert (got is None) if expected is None else got.tolist() == expected
    msg = camera_info(24, 32)
    msg.d, msg.distortion_model = [0.1, 0.2, 0.0, 0.0, 0.0], "equidistant"
    intrinsics.camera_info(msg)
    assert changed(counts) == {"camera_info_invalid": 1}


def test_parameter_intrinsics_win_over_camera_info(counted):
    _, report, _ = counted
    K_param, distortion = parameter_intrinsics(None, [30.0, 31.0, 8.0, 6.0])
    np.testing.assert_array_equal(K_param, [[30, 0, 8], [0, 31, 6], [0, 0, 1]])
    assert distortion is None and parameter_intrinsics(None, [0.0] * 4) == (None, None)
    intrinsics = Intrinsics(report, ImageSize(report), K_param, distortion)
    intrinsics.camera_info(camera_info(24, 32))
    assert intrinsics.from_parameters
    np.testing.assert_array_equal(intrinsics.for_size((24, 32))[0], K_param)


def decoder(report, require_intrinsics=True, K_param=K):
    size = ImageSize(report)
    return FrameDecoder(report, False, size, Intrinsics(report, size, K_param, None), require_intrinsics,
                        "/camera/rgb/camera_info")


def rgb_msg(h=24, w=32, encoding="rgb8"):
    """An Image of h x w pixels; with a depth ``encoding``, a depth image on the colour topic."""
    if encoding == "rgb8":
        return convert.numpy_to_image(np.zeros((h, w, 3), np.uint8), "rgb8", 0, "cam")
    return convert.numpy_to_image(np.ones((h, w), np.float32), encoding, 0, "cam")


def test_raw_image_headers_are_checked_without_decoding(counted):
    counts, report, log = counted
    dec = decoder(report)
    weird = rgb_msg()
    weird.encoding = "yuv_weird"
    empty = rgb_msg()
    empty.height = 0
    msgs = [rgb_msg(), rgb_msg(encoding="32FC1"), weird, empty, rgb_msg(12, 16)]
    assert [dec.check_header(msg, k) for k, msg in enumerate(msgs)] == [True, False, False, False, False]
    assert changed(counts) == {"images_undecodable": 3, "size_changes": 1}
    assert "colour topic carries depth encoding '32FC1'" in log.lines[0]
    assert "is 32x0 (empty)" in log.lines[2]


def test_a_keyframe_decodes_into_a_frame_and_bad_depth_is_left_out(counted):
    counts, report, _ = counted
    dec = decoder(report)
    depth = convert.numpy_to_image(np.full((24, 32), 2.0, np.float32), "32FC1", 5, "cam")
    small_depth = convert.numpy_to_image(np.full((12, 16), 2.0, np.float32), "32FC1", 6, "cam")
    accel = np.array([0.0, 0.0, 9.81])
    frame = dec.frame(Paired(5, rgb_msg(), depth, accel, accel[None], False))
    assert frame.stamp_ns == 5 and frame.rgb.shape == (24, 32, 3) and float(frame.depth[3, 4]) == 2.0
    np.testing.assert_array_equal(frame.K, K)
    assert dec.frame(Paired(6, rgb_msg(), small_depth, None, None, False)).depth is None
    assert dec.frame(Paired(7, rgb_msg(), rgb_msg(), None, None, False)).depth is None  # colour on depth
    assert dec.frame(Paired(8, rgb_msg(12, 16), None, None, None, False)) is None
    assert changed(counts) == {"depth_size_mismatch": 1, "depth_undecodable": 1, "size_changes": 1}
    no_k = decoder(report, K_param=None)
    assert no_k.frame(Paired(9, rgb_msg(), None, None, None, False)) is None
    assert counts["no_intrinsics"] == 1
    assert decoder(report, require_intrinsics=False, K_param=None).frame(
        Paired(10, rgb_msg(), None, None, None, False)).K is None


def test_counts_hold_only_their_names():
    counts = Counts(InferenceCounter, NodeCounter)
    assert counts.add(InferenceCounter.SIZE_CHANGES) == 1 and counts.add("size_changes", 2) == 3
    assert counts["size_changes"] == 3 and f"{InferenceCounter.SIZE_CHANGES}" == "size_changes"
    assert len(counts) == len(InferenceCounter) + len(NodeCounter) and set(counts) >= {"worker_errors"}
    with pytest.raises(KeyError, match="no counter named 'size_change'"):
        counts.add("size_change")
    with pytest.raises(KeyError):
        CountingWarner(Lines(), counts)(PairingCounter.DEPTH_UNMATCHED, "not a counter of this node")
    with pytest.raises(TypeError):
        del counts["size_changes"]
