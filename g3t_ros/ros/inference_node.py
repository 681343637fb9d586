"""ROS 2 inference_node: camera stream in, gravity-aligned pointmap chunks out.

Inputs (relative names, remapped by default to the TUM topics; remap with ``-r image:=...``):
``image`` (sensor_msgs/Image, or CompressedImage with ``image_transport:=compressed``),
``depth`` (Image 32FC1 / 16UC1), ``camera_info`` (CameraInfo; not subscribed while parameter
``intrinsics`` is set), ``imu`` (Imu).

Flow: every callback skips stamps more than 60 s ahead of the node clock (``stamps_in_future``;
the clock is ROS time, so a replay with ``use_sim_time`` compares with the bag's ``/clock``), the
depth and IMU callbacks non-increasing stamps and the IMU callback non-finite samples.  The image
callback rejects non-increasing stamps, picks every ``keyframe_every``-th image
(the others are never decoded), and pairs keyframes with depth and an accelerometer window by
stamp (g3t_ros.ros.pairing).  Paired keyframes go into a bounded queue; a worker thread feeds
them to ``g3t_ros.pipeline.InferencePipeline`` (chunker, loop detection, backend) and publishes
each chunk.  Drop policy: when the queue is full the *oldest* queued keyframe is dropped
(``frames_dropped``; the newest data is kept for a live camera).  Every skipped or dropped
input is logged and counted; the counters go out on ``/g3t/status`` (std_msgs/String JSON) and
``/diagnostics``.

Outputs: ``/g3t/chunk/points``, ``/g3t/chunk/poses``, ``/g3t/chunk/info`` (see
g3t_ros.ros.convert; RELIABLE + TRANSIENT_LOCAL, the last ``chunk_history`` chunks kept for late or restarted subscribers), ``/g3t/camera_to_gravity`` (PoseStamped per keyframe, orientation =
R_grav_cam, stamp = source image stamp).  Service ``~/flush`` (std_srvs/Trigger): end of
stream, predict the last partial chunk; returns once it is published.

Restarts: with ``state_dir`` set, the node writes its resume point (next chunk id and the
keyframes the next chunk starts with) atomically after every chunk and a restarted node goes on
from it, so chunk ids stay unique and the next chunk overlaps the last one sent.  Keyframes that
arrived after the last chunk and before a crash are lost, and loop detection starts afresh.
"""
from __future__ import annotations

import json
import sys
import threading
import time
import types
from collections import deque

import numpy as np
from rclpy.node import Node

from g3t_ros.counting import CountingWarner
from g3t_ros.ros.runtime import next_work_item, steady_clock

TUM_REMAPS = {"image": "/camera/rgb/image_color", "depth": "/camera/depth/image",
              "camera_info": "/camera/rgb/camera_info", "imu": "/imu"}
STATUS_TOPIC = "/g3t/status"
IMU_QOS_DEPTH = 500  # least IMU history: 1 s at 500 Hz (TUM's Kinect), so a busy executor loses none
MAX_STAMP_AHEAD_NS = 60 * 1_000_000_000  # input stamps further ahead of the node clock are skipped
RESUME_FILE = "inference_resume.npz"
_FLUSH = object()


class InferenceNode(Node):
    def __init__(self, **kwargs):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from g3t_ros.backends import make_backend
        from g3t_ros.io.cameras import resolve_camera
        from g3t_ros.mapping.keyframes import KeyframeSelector
        from g3t_ros.mapping.loops import LoopConfig
        from g3t_ros.pipeline import InferencePipeline, PipelineConfig
        from g3t_ros.ros.pairing import FramePairer
        from g3t_ros.ros.params import INFERENCE_PARAMS, declare
        from g3t_ros.ros.runtime import ServiceOffload, input_qos, publisher_events, reliable_qos

        super().__init__("inference_node", **kwargs)
        p = self.p = declare(self, INFERENCE_PARAMS)
        self._camera = resolve_camera(p["camera"]) if p["camera"] else None
        self._K_param = self._camera.K.copy() if self._camera is not None else None
        self._distortion_param = self._camera.distortion_array if self._camera is not None else None
        if p["intrinsics"] != [0.0] * 4:
            fx, fy, cx, cy = p["intrinsics"]
            self._K_param = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        # The node selects keyframes itself (so non-keyframes are never decoded); the pipeline
        # then takes every frame it is given.
        config = PipelineConfig(chunk_size=p["chunk_size"], overlap=p["overlap"], keyframe_every=1,  # chosen here
                                min_chunk_fraction=p["min_chunk_fraction"], loops=p["loops"],
                                loop_chunk_size=p["loop_chunk_size"], archive_max_mb=p["archive_max_mb"],
                                loop=LoopConfig(min_gap_keyframes=p["loop_min_gap_keyframes"],
                                                similarity_threshold=p["loop_similarity_threshold"]))
        self.pipeline = InferencePipeline(make_backend(p["backend"], camera=self._camera,
                                                       **json.loads(p["backend_params"])), config)
        self._resume_path = self._resume(p["state_dir"])
        self._selector = KeyframeSelector(p["keyframe_every"], p["keyframe_interval_s"])
        self.counters = {"images_received": 0, "images_undecodable": 0, "size_changes": 0, "no_intrinsics": 0,
                         "depth_received": 0, "depth_undecodable": 0, "depth_size_mismatch": 0, "imu_received": 0,
                         "camera_info_invalid": 0, "frames_queued": 0, "frames_dropped": 0, "frames_processed": 0,
                         "chunks_published": 0, "loop_chunks_published": 0, "worker_errors": 0,
                         "depth_unmatched": 0, "images_without_depth": 0, "images_without_imu": 0,
                         "pairing_timeouts": 0, "imu_invalid": 0, "stamps_in_future": 0,
                         "depth_stamps_not_increasing": 0, "imu_stamps_not_increasing": 0, "state_write_errors": 0,
                         "qos_incompatible": 0}
        self._lock = threading.Lock()  # counters, pairer, queue
        self._queue: deque = deque()
        self._wakeup = threading.Condition(self._lock)
        self._flushed = threading.Event()
        self._running = True
        self._size_hw: tuple[int, int] | None = None
        self._K_info: np.ndarray | None = None
        self._distortion_info: np.ndarray | None = None
        self._K_info_size: tuple[int, int] | None = None
        self._last_gravity_stamp = -1
        self._last_stamp = {"depth": -1, "imu": -1}  # newest accepted stamp per stream
        self._busy = False
        self._last_input = 0.0
        self._worker_seconds = 0.0  # wall time the worker spent in the pipeline and publishing
        self._received_published = (0, 0, 0)  # _received() in the newest status message

        qos = input_qos(p["input_qos"], p["input_qos_depth"])
        # Created in this order so that the executor serves IMU, camera_info and depth before the
        # colour images waiting for them.
        if p["use_imu"]:
            imu_qos = input_qos(p["input_qos"], max(p["input_qos_depth"], IMU_QOS_DEPTH))
            self.create_subscription(Imu, "imu", self._on_imu, imu_qos, event_callbacks=self._input_events("imu"))
        if self._K_param is None:  # with intrinsics set, camera_info would be ignored anyway
            self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, qos,
                                     event_callbacks=self._input_events("camera_info"))
        if p["use_depth"]:
            self.create_subscription(Image, "depth", self._on_depth, qos, event_callbacks=self._input_events("depth"))
        image_type = Image if p["image_transport"] == "raw" else CompressedImage
        self.create_subscription(image_type, "image", self._on_image, qos, event_callbacks=self._input_events("image"))
        # Chunks are kept for subscribers that join late (a mapper or recorder started after this
        # node, or restarted): RELIABLE + TRANSIENT_LOCAL, the newest chunk_history chunks.
        chunk_qos = reliable_qos(p["chunk_history"], latched=True)
        events = publisher_events()
        self._pub_points = self.create_publisher(PointCloud2, "/g3t/chunk/points", chunk_qos, event_callbacks=events)
        self._pub_poses = self.create_publisher(Path, "/g3t/chunk/poses", chunk_qos, event_callbacks=events)
        self._pub_info = self.create_publisher(String, "/g3t/chunk/info", chunk_qos, event_callbacks=events)
        self._pub_gravity = self.create_publisher(PoseStamped, "/g3t/camera_to_gravity", reliable_qos(100),
                                                  event_callbacks=events)
        self._pub_status = self.create_publisher(String, STATUS_TOPIC, reliable_qos(10), event_callbacks=events)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10), event_callbacks=events)
        self._offload = ServiceOffload(self)
        self._offload.create_service(Trigger, "~/flush", self._on_flush)
        self.create_timer(0.05, self._on_pairing_timer, clock=steady_clock())
        self.create_timer(1.0, self._on_status_timer, clock=steady_clock())
        self._skip = CountingWarner(self.get_logger(), self.counters)
        self._pairer = FramePairer(int(p["depth_tolerance_s"] * 1e9), int(p["imu_window_s"] * 1e9),
                                   p["pairing_timeout_s"], use_depth=p["use_depth"], use_imu=p["use_imu"],
                                   report=self._skip)
        self._worker = threading.Thread(target=self._work, name="g3t_inference_worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"backend {p['backend']}, chunks of {p['chunk_size']} keyframes (overlap {p['overlap']}), keyframe every "
            f"{p['keyframe_every'] or p['keyframe_interval_s']} {'images' if p['keyframe_every'] else 's'}, loops {'on' if p['loops'] else 'off'}, input QoS {p['input_qos']}, "
            f"transport stride {p['transport_stride']}")

    def _input_events(self, name: str):
        """The input subscription's QoS event: a publisher whose QoS cannot match (e.g. a best-effort
        camera while ``input_qos`` is reliable) sends nothing; logged and counted."""
        from g3t_ros.ros.runtime import subscription_events

        def incompatible(policy: str) -> None:
            with self._lock:
                self._skip("qos_incompatible", f"a publisher on {self.resolve_topic_name(name)} offers QoS "
                                               f"incompatible with input_qos {self.p['input_qos']} ({policy}): "
                                               "it sends this node nothing")

        return subscription_events(incompatible)

    def _resume(self, state_dir: str):
        """The resume point file in ``state_dir`` (None when off); continue from it when present."""
        import pathlib

        from g3t_ros.mapping.durable import load_resume_point
        from g3t_ros.mapping.persistence import MapperStateError

        if not state_dir:
            return None
        path = pathlib.Path(state_dir) / RESUME_FILE
        if path.exists():
            try:
                next_chunk_id, keyframes = load_resume_point(path)
            except MapperStateError as exc:
                self.get_logger().error(f"{exc}: starting afresh")
            else:
                self.pipeline.resume(next_chunk_id, keyframes)
                self.get_logger().info(f"resumed from {path}: next chunk {next_chunk_id}, {len(keyframes)} "
                                       "overlap keyframes")
        return path

    def _save_resume_point(self) -> None:
        from g3t_ros.mapping.durable import save_resume_point

        try:
            save_resume_point(self._resume_path, *self.pipeline.resume_point())
        except OSError as exc:
            with self._lock:
                self._skip("state_write_errors", f"resume point not written to {self._resume_path}: {exc}")

    # ------------------------------------------------------------------ callbacks (executor)
    def _count(self, key: str, n: int = 1) -> int:
        self.counters[key] += n
        return self.counters[key]


    def _on_image(self, msg) -> None:
        from g3t_ros.ros.convert import stamp_to_ns

        stamp = stamp_to_ns(msg.header.stamp)
        with self._lock:
            self._last_input = time.monotonic()
            self._count("images_received")
            if not self._stamp_ok("image", stamp):
                return
            if self.p["image_transport"] == "raw" and not self._check_raw_image(msg, stamp):
                return
            skipped = self._selector.skipped_stamps
            is_keyframe = self._selector.accept(types.SimpleNamespace(stamp_ns=stamp))
            if self._selector.skipped_stamps == skipped:  # rejected stamps are logged by the selector
                self._pairer.add_image(stamp, msg if is_keyframe else None)
            self._release()

    def _stamp_ok(self, stream: str, stamp: int) -> bool:
        """Called with the lock held.  False (logged, counted) for a stamp more than
        MAX_STAMP_AHEAD_NS ahead of the node clock (when it runs), or for a depth / imu stamp
        not after the stream's newest; colour stamps are ordered by the keyframe selector."""
        now = self.get_clock().now().nanoseconds
        if now > 0 and stamp > now + MAX_STAMP_AHEAD_NS:
            self._skip("stamps_in_future", f"{stream} at {stamp} ns skipped: {(stamp - now) / 1e9:.0f} s in the future "
                                           f"of the node clock")
            return False
        last = self._last_stamp.get(stream)
        if last is not None:
            if stamp <= last:
                self._skip(f"{stream}_stamps_not_increasing", f"{stream} stamp {stamp} ns does not increase "
                                                              f"(last {last} ns): skipped")
                return False
            self._last_stamp[stream] = stamp
        return True

    def _check_raw_image(self, msg, stamp: int) -> bool:
        """Encoding and size of a raw colour image, checked on its header fields (no decoding)."""
        from g3t_ros.io.encodings import is_depth_encoding
        from g3t_ros.io.errors import UnsupportedEncodingError

        try:
            if is_depth_encoding(msg.encoding):
                raise UnsupportedEncodingError(f"colour topic carries depth encoding {msg.encoding!r}")
        except UnsupportedEncodingError as exc:
            self._skip("images_undecodable", f"image at {stamp} ns skipped: {exc}")
            return False
        if msg.height == 0 or msg.width == 0:
            self._skip("images_undecodable", f"image at {stamp} ns is {msg.width}x{msg.height} (empty): skipped")
            return False
        return self._check_size((int(msg.height), int(msg.width)), stamp)

    def _check_size(self, size_hw: tuple[int, int], stamp: int) -> bool:
        """The first image fixes the stream's size; images of another size are skipped and counted."""
        if self._size_hw is None:
            self._size_hw = size_hw
        if size_hw == self._size_hw:
            return True
        self._skip("size_changes", f"image at {stamp} ns is {size_hw[1]}x{size_hw[0]}, the stream is "
                                   f"{self._size_hw[1]}x{self._size_hw[0]}: skipped")
        return False

    def _on_depth(self, msg) -> None:
        from g3t_ros.ros.convert import stamp_to_ns

        with self._lock:
            self._last_input = time.monotonic()
            self._count("depth_received")
            stamp = stamp_to_ns(msg.header.stamp)
            if not self._stamp_ok("depth", stamp):
                return
            self._pairer.add_depth(stamp, msg)
            self._release()

    def _on_imu(self, msg) -> None:
        from g3t_ros.ros.convert import imu_to_accel, stamp_to_ns

        with self._lock:
            self._last_input = time.monotonic()
            self._count("imu_received")
            stamp, accel = stamp_to_ns(msg.header.stamp), imu_to_accel(msg)
            if not np.all(np.isfinite(accel)):
                self._skip("imu_invalid", f"imu at {stamp} ns skipped: linear_acceleration {accel.tolist()} holds NaN or inf")
                return
            if not self._stamp_ok("imu", stamp):
                return
            self._pairer.add_accel(stamp, accel)
            self._release()

    def _on_camera_info(self, msg) -> None:
        from g3t_ros.ros.convert import MessageError, camera_info_to_distortion, camera_info_to_K

        try:
            K, distortion = camera_info_to_K(msg), camera_info_to_distortion(msg)
        except MessageError as exc:
            with self._lock:
                self._skip("camera_info_invalid", f"camera_info ignored: {exc}")
            return
        size_hw = (int(msg.height), int(msg.width))
        with self._lock:
            if self._size_hw is not None and size_hw not in ((0, 0), self._size_hw):
                self._skip("camera_info_invalid", f"camera_info is for {size_hw[1]}x{size_hw[0]} images, the stream "
                                                  f"is {self._size_hw[1]}x{self._size_hw[0]}: ignored")
                return
            self._K_info, self._distortion_info, self._K_info_size = K, distortion, size_hw

    def _on_pairing_timer(self) -> None:
        """Release timed-out pairings; publish the status when input arrived since the last one
        (the input callbacks do not publish it: a paced player learns of new input within 50 ms)."""
        with self._lock:
            self._release()
            received = self._received()
        if received != self._received_published:
            self._publish_status()

    def _on_status_timer(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        status = self.status()
        level = DiagnosticStatus.WARN if status["frames_dropped"] or status["backend_failures"] else DiagnosticStatus.OK
        diag = DiagnosticStatus(level=level, name="g3t_ros: inference_node", hardware_id="g3t_ros",
                                message=f"{status['chunks_published']} chunks, {status['frames_dropped']} frames dropped",
                                values=[KeyValue(key=k, value=str(v)) for k, v in status.items()])
        self._pub_diag.publish(DiagnosticArray(header=self._stamp_header(), status=[diag]))
        self._publish_status()

    def _stamp_header(self):
        from std_msgs.msg import Header

        return Header(stamp=self.get_clock().now().to_msg())

    def _on_flush(self, request, response):
        """(ServiceOffload thread.)  Messages still queued for the input callbacks may complete
        the pending images: wait until the inputs have been quiet for ``flush_quiet_s`` (at most
        pairing_timeout_s), then predict the last partial chunk and answer once it is published."""
        deadline = time.monotonic() + self.p["pairing_timeout_s"]
        while time.monotonic() < deadline and self._running:
            with self._lock:
                self._release()
                if not self._pairer.pending or time.monotonic() - self._last_input >= self.p["flush_quiet_s"]:
                    break
            time.sleep(0.02)
        with self._lock:
            self._release(flush=True)
            self._flushed.clear()
            self._queue.append(_FLUSH)
            self._wakeup.notify()
        response.success = self._flushed.wait(timeout=300.0) and self._running
        response.message = json.dumps(self.status())
        return response

    # ------------------------------------------------------------------ pairing -> queue
    def _release(self, flush: bool = False) -> None:
        """Called with the lock held: decode released keyframes and queue them."""
        for paired in self._pairer.release(flush=flush):
            if paired.image is None:
                continue  # not a keyframe
            frame = self._make_frame(paired)
            if frame is None:
                continue
            if len(self._queue) >= self.p["queue_size"]:
                dropped = next((i for i, item in enumerate(self._queue) if item is not _FLUSH), None)
                if dropped is not None:
                    old = self._queue[dropped]
                    del self._queue[dropped]
                    self._skip("frames_dropped", f"keyframe queue full ({self.p['queue_size']}): dropped the oldest "
                                                 f"keyframe {old.stamp_ns} ns; the backend is slower than the input")
            self._queue.append(frame)
            self._count("frames_queued")
            self._wakeup.notify()

    def _make_frame(self, paired):
        from g3t_ros.frame import Frame
        from g3t_ros.io.errors import InputError
        from g3t_ros.ros.convert import compressed_to_numpy, image_to_numpy

        msg = paired.image
        try:
            if self.p["image_transport"] == "raw":
                rgb = image_to_numpy(msg)
            else:
                rgb = compressed_to_numpy(msg)
        except InputError as exc:
            self._skip("images_undecodable", f"image at {paired.stamp_ns} ns skipped: {exc}")
            return None
        size_hw = rgb.shape[:2]
        if not self._check_size(size_hw, paired.stamp_ns):
            return None
        K = self._intrinsics(size_hw)
        if K is None and self.p["require_intrinsics"]:
            self._skip("no_intrinsics", f"image at {paired.stamp_ns} ns skipped: no camera_info received on "
                                        f"{self.resolve_topic_name('camera_info')} and parameter intrinsics unset")
            return None
        depth = self._decode_depth(paired.depth, size_hw, paired.stamp_ns) if paired.depth is not None else None
        distortion = self._distortion_param if self._K_param is not None else self._distortion_info
        return Frame(stamp_ns=paired.stamp_ns, rgb=rgb, depth=depth, accel=paired.accel,
                     accel_samples=paired.accel_samples, K=K, distortion=distortion)

    def _intrinsics(self, size_hw):
        if self._K_param is not None:
            return self._K_param.copy()
        if self._K_info is None:
            return None
        if self._K_info_size not in ((0, 0), size_hw):
            self._skip("camera_info_invalid", f"camera_info is for {self._K_info_size[1]}x{self._K_info_size[0]} "
                                              f"images, the stream is {size_hw[1]}x{size_hw[0]}: ignored")
            return None
        return self._K_info.copy()

    def _decode_depth(self, msg, size_hw, stamp_ns):
        from g3t_ros.io.encodings import is_depth_encoding
        from g3t_ros.io.errors import InputError
        from g3t_ros.ros.convert import image_to_numpy

        try:
            if not is_depth_encoding(msg.encoding):
                raise InputError(f"depth topic carries non-depth encoding {msg.encoding}")
            depth = image_to_numpy(msg)
        except InputError as exc:
            self._skip("depth_undecodable", f"depth for {stamp_ns} ns not used: {exc}")
            return None
        if depth.shape != size_hw:
            self._skip("depth_size_mismatch", f"depth {depth.shape[1]}x{depth.shape[0]} does not match the colour "
                                              f"image {size_hw[1]}x{size_hw[0]}: not used")
            return None
        return depth

    # ------------------------------------------------------------------ worker thread
    def _work(self) -> None:
        while True:
            with self._lock:
                item = next_work_item(self._wakeup, self._queue, lambda: self._running)
                if item is None:
                    return
                self._busy = True
            started = time.perf_counter()
            try:
                if item is _FLUSH:
                    self._publish(self.pipeline.flush())
                else:
                    self._publish(self.pipeline.push(item))
                    with self._lock:
                        self._count("frames_processed")
            except Exception as exc:  # noqa: BLE001 - a backend bug must not kill the node silently
                self.get_logger().error(f"pipeline failed on a keyframe: {type(exc).__name__}: {exc}")
                with self._lock:
                    self._count("worker_errors")
            finally:
                with self._lock:
                    self._busy = False
                    self._worker_seconds += time.perf_counter() - started
                if item is _FLUSH:
                    self._flushed.set()
            self._publish_status()

    def _publish(self, preds) -> None:
        from g3t_ros.ros import convert

        stride = self.p["transport_stride"]
        for pred in preds:
            self._pub_info.publish(convert.chunk_info_msg(pred, stride))
            self._pub_poses.publish(convert.chunk_poses_msg(pred))
            self._pub_points.publish(convert.chunk_cloud_msg(pred, stride))
            with self._lock:
                self._count("loop_chunks_published" if pred.kind == "loop" else "chunks_published")
            if pred.kind == "sequential":
                for stamp, R in zip(pred.stamps, pred.R_grav_cam):
                    if stamp > self._last_gravity_stamp:
                        self._pub_gravity.publish(convert.rotation_stamped(R, int(stamp), self.p["gravity_frame_id"]))
                        self._last_gravity_stamp = int(stamp)
            self.get_logger().info(f"{pred.kind} chunk {pred.chunk_id}: {pred.num_frames} frames "
                                   f"{pred.size_hw[1]}x{pred.size_hw[0]} ({pred.frame} frame)")
        if preds and self._resume_path is not None:
            self._save_resume_point()

    # ------------------------------------------------------------------ status and shutdown
    def status(self) -> dict:
        with self._lock:
            out = dict(self.counters)
            out["stamps_not_increasing"] = self._selector.skipped_stamps
            out["queue_length"] = sum(item is not _FLUSH for item in self._queue)
            out["queue_size"] = self.p["queue_size"]
            out["pending_pairing"] = self._pairer.pending
            out["busy"] = self._busy
            out["worker_seconds"] = round(self._worker_seconds, 3)
        out.update({f"pipeline_{k}": v for k, v in self.pipeline.stats.items()})
        out["backend_failures"] = out.get("pipeline_backend_failures", 0)
        return out

    def _received(self) -> tuple[int, int, int]:
        """Called with the lock held: the input counters a paced player waits on."""
        return self.counters["images_received"], self.counters["depth_received"], self.counters["imu_received"]

    def _publish_status(self) -> None:
        from std_msgs.msg import String

        status = self.status()
        self._received_published = (status["images_received"], status["depth_received"], status["imu_received"])
        self._pub_status.publish(String(data=json.dumps(status)))

    def close(self) -> None:
        with self._lock:
            self._running = False
            self._wakeup.notify_all()
        self._worker.join(timeout=5.0)
        self._flushed.set()  # a flush still waiting gets its answer: the node is stopping
        self._offload.close()


def main(argv=None) -> int:
    from g3t_ros.ros.runtime import spin_node

    # The worker thread holds the GIL for long stretches; hand it to the executor thread more
    # often (default 5 ms) so that input callbacks keep up with a 100-500 Hz IMU.
    sys.setswitchinterval(0.0005)
    return spin_node(InferenceNode, argv, TUM_REMAPS)


if __name__ == "__main__":
    sys.exit(main())
