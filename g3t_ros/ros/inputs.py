"""The inference node's inputs: checked messages in, paired and decoded keyframes (Frames) out.

Conventions: stamps are int nanoseconds of the message headers; sizes are (rows, cols);
``report(counter, text)`` counts and logs a skipped input (g3t_ros.counting.CountingWarner over
the node's Counts).  None of these classes lock: the node calls them with its lock held.

Per message (``InferenceInputs``): every stream skips stamps more than MAX_STAMP_AHEAD_NS ahead
of the node clock, and non-increasing stamps (``stamps_not_increasing`` for colour, and the
depth and IMU counters), and the IMU non-finite samples; colour images are checked on their
header (raw transport: encoding and size, no decoding), the keyframe selector picks keyframes
and g3t_ros.ros.pairing
pairs each keyframe with a depth image and an accelerometer window.  Released keyframes are
decoded (``FrameDecoder``); non-keyframes never are.
"""
from __future__ import annotations

import time
import types
from typing import Callable, Iterator

import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

from g3t_ros.frame import Frame
from g3t_ros.inference.keyframes import KeyframeSelector
from g3t_ros.io.cameras import CameraPreset, pinhole_K
from g3t_ros.io.encodings import is_depth_encoding
from g3t_ros.io.errors import InputError, UnsupportedEncodingError
from g3t_ros.ros.convert import (
    MessageError,
    camera_info_to_distortion,
    camera_info_to_K,
    compressed_to_numpy,
    image_to_numpy,
    imu_to_accel,
    stamp_to_ns,
)
from g3t_ros.ros.counters import Counts, InferenceCounter
from g3t_ros.ros.pairing import FramePairer, Paired

MAX_STAMP_AHEAD_NS = 60 * 1_000_000_000  # input stamps further ahead of the node clock are skipped
Report = Callable[[InferenceCounter, str], object]
Calibration = tuple[np.ndarray | None, np.ndarray | None]  # (3x3 K in pixels, OpenCV distortion)


class StampCheck:
    """Stamps accepted per stream: none more than ``max_ahead_ns`` ahead of ``now_ns()`` while that
    clock runs (> 0; ``stamps_in_future``), and on the streams in ``ordered`` (stream -> counter)
    only stamps after the stream's newest accepted one."""

    def __init__(self, report: Report, now_ns: Callable[[], int], ordered: dict[str, InferenceCounter],
                 max_ahead_ns: int = MAX_STAMP_AHEAD_NS):
        self._report, self._now_ns, self._max_ahead_ns = report, now_ns, max_ahead_ns
        self._not_increasing = dict(ordered)
        self._newest = {stream: -1 for stream in ordered}

    def accept(self, stream: str, stamp: int) -> bool:
        now = self._now_ns()
        if now > 0 and stamp > now + self._max_ahead_ns:
            self._report(InferenceCounter.STAMPS_IN_FUTURE, f"{stream} at {stamp} ns skipped: "
                         f"{(stamp - now) / 1e9:.0f} s in the future of the node clock")
            return False
        if stream in self._newest:
            newest = self._newest[stream]
            if stamp <= newest:
                self._report(self._not_increasing[stream], f"{stream} stamp {stamp} ns does not increase "
                                                           f"(last {newest} ns): skipped")
                return False
            self._newest[stream] = stamp
        return True


class ImageSize:
    """The colour stream's size (rows, cols), fixed by its first image; others are ``size_changes``."""

    def __init__(self, report: Report):
        self._report = report
        self.hw: tuple[int, int] | None = None

    def accept(self, size_hw: tuple[int, int], stamp: int) -> bool:
        if self.hw is None:
            self.hw = size_hw
        if size_hw == self.hw:
            return True
        self._report(InferenceCounter.SIZE_CHANGES, f"image at {stamp} ns is {size_hw[1]}x{size_hw[0]}, the "
                                                    f"stream is {self.hw[1]}x{self.hw[0]}: skipped")
        return False


def parameter_intrinsics(camera: CameraPreset | None, intrinsics: list[float]) -> Calibration:
    """K (3x3, pixels) and distortion from the node parameters: ``intrinsics`` [fx, fy, cx, cy]
    (all zeros: unset) over the camera preset's K; the preset's distortion.  (None, None): neither."""
    K = camera.K.copy() if camera is not None else None
    distortion = camera.distortion_array if camera is not None else None
    if list(intrinsics) != [0.0] * 4:
        K = pinhole_K(*intrinsics)
    return K, distortion


class Intrinsics:
    """K and lens distortion of the colour images: the parameters' (``K_param`` not None), else the
    newest valid camera_info's, used only for images of its size (0x0: any size)."""

    def __init__(self, report: Report, size: ImageSize, K_param: np.ndarray | None,
                 distortion_param: np.ndarray | None):
        self._report, self._size = report, size
        self._K_param, self._distortion_param = K_param, distortion_param
        self._K_info: np.ndarray | None = None
        self._distortion_info: np.ndarray | None = None
        self._info_hw: tuple[int, int] | None = None

    @property
    def from_parameters(self) -> bool:
        return self._K_param is not None

    def camera_info(self, msg: CameraInfo) -> None:
        """Take a camera_info; an invalid one, or one for another size than the stream's, is skipped."""
        try:
            K, distortion = camera_info_to_K(msg), camera_info_to_distortion(msg)
        except MessageError as exc:
            self._report(InferenceCounter.CAMERA_INFO_INVALID, f"camera_info ignored: {exc}")
            return
        info_hw = (int(msg.height), int(msg.width))
        stream_hw = self._size.hw
        if stream_hw is not None and info_hw not in ((0, 0), stream_hw):
            self._report(InferenceCounter.CAMERA_INFO_INVALID, f"camera_info is for {info_hw[1]}x"
                         f"{info_hw[0]} images, the stream is {stream_hw[1]}x{stream_hw[0]}: ignored")
            return
        self._K_info, self._distortion_info, self._info_hw = K, distortion, info_hw

    def for_size(self, size_hw: tuple[int, int]) -> Calibration:
        """(K or None when unknown for this size, distortion)."""
        if self._K_param is not None:
            return self._K_param.copy(), self._distortion_param
        if self._K_info is None:
            return None, self._distortion_info
        if self._info_hw not in ((0, 0), size_hw):
            self._report(InferenceCounter.CAMERA_INFO_INVALID, f"camera_info is for {self._info_hw[1]}x"
                         f"{self._info_hw[0]} images, the stream is {size_hw[1]}x{size_hw[0]}: ignored")
            return None, self._distortion_info
        return self._K_info.copy(), self._distortion_info


class FrameDecoder:
    """Colour (raw Image, or CompressedImage with ``compressed``) and depth messages -> Frame.

    Colour: (H, W, 3) uint8 RGB of the stream's size; depth: 32FC1 / 16UC1 -> (H, W) float32
    metres of the colour size, else the frame goes without depth (counted)."""

    def __init__(self, report: Report, compressed: bool, size: ImageSize, intrinsics: Intrinsics,
                 require_intrinsics: bool, camera_info_topic: str):
        self._report, self._compressed, self._size, self._intrinsics = report, compressed, size, intrinsics
        self._require_intrinsics, self._camera_info_topic = require_intrinsics, camera_info_topic

    def check_header(self, msg: Image, stamp: int) -> bool:
        """A raw colour image's encoding and size, from its header fields (nothing decoded)."""
        try:
            if is_depth_encoding(msg.encoding):
                raise UnsupportedEncodingError(f"colour topic carries depth encoding {msg.encoding!r}")
        except UnsupportedEncodingError as exc:
            self._report(InferenceCounter.IMAGES_UNDECODABLE, f"image at {stamp} ns skipped: {exc}")
            return False
        if msg.height == 0 or msg.width == 0:
            self._report(InferenceCounter.IMAGES_UNDECODABLE,
                         f"image at {stamp} ns is {msg.width}x{msg.height} (empty): skipped")
            return False
        return self._size.accept((int(msg.height), int(msg.width)), stamp)

    def frame(self, paired: Paired) -> Frame | None:
        """The keyframe, or None (counted) when its colour image cannot be used."""
        stamp = paired.stamp_ns
        try:
            rgb = compressed_to_numpy(paired.image) if self._compressed else image_to_numpy(paired.image)
        except InputError as exc:
            self._report(InferenceCounter.IMAGES_UNDECODABLE, f"image at {stamp} ns skipped: {exc}")
            return None
        size_hw = rgb.shape[:2]
        if not self._size.accept(size_hw, stamp):
            return None
        K, distortion = self._intrinsics.for_size(size_hw)
        if K is None and self._require_intrinsics:
            self._report(InferenceCounter.NO_INTRINSICS, f"image at {stamp} ns skipped: no camera_info "
                         f"received on {self._camera_info_topic} and parameter intrinsics unset")
            return None
        depth = self._depth(paired.depth, size_hw, stamp) if paired.depth is not None else None
        return Frame(stamp_ns=stamp, rgb=rgb, depth=depth, accel=paired.accel,
                     accel_samples=paired.accel_samples, K=K, distortion=distortion)

    def _depth(self, msg: Image, size_hw: tuple[int, int], stamp: int) -> np.ndarray | None:
        try:
            if not is_depth_encoding(msg.encoding):
                raise InputError(f"depth topic carries non-depth encoding {msg.encoding}")
            depth = image_to_numpy(msg)
        except InputError as exc:
            self._report(InferenceCounter.DEPTH_UNDECODABLE, f"depth for {stamp} ns not used: {exc}")
            return None
        if depth.shape != size_hw:
            self._report(InferenceCounter.DEPTH_SIZE_MISMATCH, f"depth {depth.shape[1]}x{depth.shape[0]} "
                         f"does not match the colour image {size_hw[1]}x{size_hw[0]}: not used")
            return None
        return depth


class InferenceInputs:
    """The per-message flow (see the module docstring); ``release`` yields the ready keyframes."""

    def __init__(self, counts: Counts, report: Report, stamps: StampCheck, selector: KeyframeSelector,
                 pairer: FramePairer, intrinsics: Intrinsics, decoder: FrameDecoder, raw: bool):
        self._counts, self._report, self._stamps = counts, report, stamps
        self._selector, self._pairer, self._intrinsics, self._decoder = selector, pairer, intrinsics, decoder
        self._raw = raw
        self.last_input = 0.0  # time.monotonic() of the newest message

    @property
    def pending(self) -> int:
        """Keyframes waiting for their depth / IMU."""
        return self._pairer.pending

    def image(self, msg: Image | CompressedImage) -> None:
        stamp = self._received(InferenceCounter.IMAGES_RECEIVED, msg)
        if not self._stamps.accept("image", stamp):
            return
        if self._raw and not self._decoder.check_header(msg, stamp):
            return
        is_keyframe = self._selector.accept(types.SimpleNamespace(stamp_ns=stamp))  # stamps increase here
        self._pairer.add_image(stamp, msg if is_keyframe else None)

    def depth(self, msg: Image) -> None:
        stamp = self._received(InferenceCounter.DEPTH_RECEIVED, msg)
        if self._stamps.accept("depth", stamp):
            self._pairer.add_depth(stamp, msg)

    def imu(self, msg: Imu) -> None:
        stamp = self._received(InferenceCounter.IMU_RECEIVED, msg)
        accel = imu_to_accel(msg)
        if not np.all(np.isfinite(accel)):
            self._report(InferenceCounter.IMU_INVALID, f"imu at {stamp} ns skipped: linear_acceleration "
                                                       f"{accel.tolist()} holds NaN or inf")
            return
        if self._stamps.accept("imu", stamp):
            self._pairer.add_accel(stamp, accel)

    def camera_info(self, msg: CameraInfo) -> None:
        self._intrinsics.camera_info(msg)

    def release(self, flush: bool = False) -> Iterator[Frame]:
        """The keyframes whose pairing is done (``flush``: all pending ones), decoded, in stamp order."""
        for paired in self._pairer.release(flush=flush):
            if paired.image is None:
                continue  # not a keyframe
            frame = self._decoder.frame(paired)
            if frame is not None:
                yield frame

    def _received(self, counter: InferenceCounter, msg) -> int:
        self.last_input = time.monotonic()
        self._counts.add(counter)
        return stamp_to_ns(msg.header.stamp)
