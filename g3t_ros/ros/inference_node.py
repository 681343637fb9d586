"""ROS 2 inference_node: camera stream in, gravity-aligned pointmap chunks out.

Inputs (relative names, remapped by default to the TUM topics, relative too, so that
``-r __ns:=/robot1`` moves them; remap with ``-r image:=...``):
``image`` (sensor_msgs/Image, or CompressedImage with ``image_transport:=compressed``),
``depth`` (Image 32FC1 / 16UC1), ``camera_info`` (CameraInfo; not subscribed while parameter
``intrinsics`` or ``camera`` gives K), ``imu`` (Imu).

Flow: the input callbacks check each message, select keyframes and pair them with depth and an
accelerometer window by stamp (g3t_ros.ros.inputs; the node clock is ROS time, so a replay with
``use_sim_time`` compares stamps with the bag's ``/clock``).  Paired keyframes go into a bounded
queue; a worker thread (g3t_ros.ros.worker) feeds them to
``g3t_ros.inference.pipeline.InferencePipeline`` (chunker, loop detection, backend) and publishes
each chunk.  Drop policy: when the queue is full the *oldest* queued keyframe is dropped
(``frames_dropped``; the newest data is kept for a live camera).  Every skipped or dropped
input is logged and counted; the counters go out on ``g3t/status`` (std_msgs/String JSON) and
``/diagnostics`` (g3t_ros.ros.status).

Outputs (relative names, ``/g3t/...`` at the root namespace; chunk frames and the gravity frame
carry ``frame_prefix``): ``g3t/chunk/points``, ``g3t/chunk/poses``, ``g3t/chunk/info`` (see
g3t_ros.ros.convert; the last ``chunk_history`` chunks kept for late or restarted subscribers),
``g3t/camera_to_gravity`` and ``g3t/places`` (one per keyframe, for matching places across robots
and sessions; g3t_ros.ros.outputs).  Service ``~/flush`` (std_srvs/Trigger): end
of stream, predict the last partial chunk; returns once it is published.

Restarts: with ``state_dir`` set, the node writes its resume point (next chunk id and the
keyframes the next chunk starts with) atomically after every chunk and a restarted node goes on
from it, so chunk ids stay unique and the next chunk overlaps the last one sent.  Keyframes that
arrived after the last chunk and before a crash are lost, and loop detection starts afresh.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_srvs.srv import Trigger

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.chunk import ChunkPrediction
from g3t_ros.counting import CountingWarner
from g3t_ros.frame import Frame
from g3t_ros.inference.keyframes import KeyframeSelector
from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
from g3t_ros.inference.resume import ResumePointError, load_resume_point, save_resume_point
from g3t_ros.ros.counters import Counts, InferenceCounter, NodeCounter, PairingCounter
from g3t_ros.ros.inputs import FrameDecoder, ImageSize, InferenceInputs, Intrinsics, StampCheck, parameter_intrinsics
from g3t_ros.ros.outputs import ChunkOutput
from g3t_ros.ros.pairing import FramePairer
from g3t_ros.ros.params import INFERENCE_PARAMS, apply_live, config_of, declare
from g3t_ros.ros.runtime import ServiceOffload, input_qos, spin_node, steady_clock, subscription_events
from g3t_ros.ros.status import StatusReporter
from g3t_ros.ros.topics import INFERENCE_STATUS, TUM_INPUTS
from g3t_ros.ros.worker import Worker

IMU_QOS_DEPTH = 500  # least IMU history: 1 s at 500 Hz (TUM's Kinect), so a busy executor loses none
RESUME_FILE = "inference_resume.npz"
FLUSH_TIMEOUT_S = 300.0  # longest ~/flush waits for the last chunk
RECEIVED = (InferenceCounter.IMAGES_RECEIVED, InferenceCounter.DEPTH_RECEIVED, InferenceCounter.IMU_RECEIVED)
BACKEND_FAILURES = "backend_failures"  # status key: the pipeline's backend_failures counter


def pipeline_config(p: dict) -> PipelineConfig:
    """PipelineConfig from the node parameters.  The node selects keyframes itself (so that
    non-keyframes are never decoded): the pipeline takes every frame it is given."""
    return dataclasses.replace(config_of(PipelineConfig, p), keyframe_every=1)


class InferenceNode(Node):
    def __init__(self, **kwargs):
        super().__init__("inference_node", **kwargs)
        p = self.p = declare(self, INFERENCE_PARAMS)
        choice = config_of(BackendChoice, p)
        camera = choice.camera_preset()
        self.pipeline = InferencePipeline(choice.make(camera), pipeline_config(p))
        self._resume_path = self._resume(p["state_dir"])
        self._camera_frame = ""  # the images' header.frame_id
        self._lock = threading.Lock()  # counters and inputs
        self.counters = Counts(InferenceCounter, PairingCounter, NodeCounter)
        self._skip = CountingWarner(self.get_logger(), self.counters)
        raw = p["image_transport"] == "raw"
        size = ImageSize(self._skip)
        intrinsics = Intrinsics(self._skip, size, *parameter_intrinsics(camera, p["intrinsics"]))
        stamps = StampCheck(self._skip, lambda: self.get_clock().now().nanoseconds,
                            {"image": InferenceCounter.STAMPS_NOT_INCREASING,
                             "depth": InferenceCounter.DEPTH_STAMPS_NOT_INCREASING,
                             "imu": InferenceCounter.IMU_STAMPS_NOT_INCREASING})
        pairer = FramePairer(int(p["depth_tolerance_s"] * 1e9), int(p["imu_window_s"] * 1e9),
                             p["pairing_timeout_s"], use_depth=p["use_depth"], use_imu=p["use_imu"],
                             report=self._skip)
        decoder = FrameDecoder(self._skip, not raw, size, intrinsics, p["require_intrinsics"],
                               self.resolve_topic_name("camera_info"))
        self._inputs = InferenceInputs(self.counters, self._skip, stamps,
                                       KeyframeSelector(p["keyframe_every"], p["keyframe_interval_s"]),
                                       pairer, intrinsics, decoder, raw)
        self._chunks = ChunkOutput(self, p["chunk_history"], p["transport_stride"],
                                   p["frame_prefix"] + p["gravity_frame_id"], p["frame_prefix"],
                                   places_history=p["chunk_history"] * p["chunk_size"])
        self._status = StatusReporter(self, INFERENCE_STATUS, "g3t_ros: inference_node", self.status,
                                      lambda s: f"{s[InferenceCounter.CHUNKS_PUBLISHED]} chunks, "
                                                f"{s[InferenceCounter.FRAMES_DROPPED]} frames dropped",
                                      warn_when=(InferenceCounter.FRAMES_DROPPED, BACKEND_FAILURES))
        self._worker = Worker("g3t_inference_worker", self._process, p["queue_size"], self._on_worker_error,
                              on_done=self._status.publish)

        qos = input_qos(p["input_qos"], p["input_qos_depth"])
        # Created in this order so that the executor serves IMU, camera_info and depth before the
        # colour images waiting for them.
        if p["use_imu"]:
            imu_qos = input_qos(p["input_qos"], max(p["input_qos_depth"], IMU_QOS_DEPTH))
            self.create_subscription(Imu, "imu", self._on_imu, imu_qos,
                                     event_callbacks=self._input_events("imu"))
        if not intrinsics.from_parameters:
            self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, qos,
                                     event_callbacks=self._input_events("camera_info"))
        if p["use_depth"]:
            self.create_subscription(Image, "depth", self._on_depth, qos,
                                     event_callbacks=self._input_events("depth"))
        self.create_subscription(Image if raw else CompressedImage, "image", self._on_image, qos,
                                 event_callbacks=self._input_events("image"))
        self._offload = ServiceOffload(self)
        self._offload.create_service(Trigger, "~/flush", self._on_flush)
        self.create_timer(0.05, self._on_pairing_timer, clock=steady_clock())
        self.create_timer(1.0, lambda: self._status.publish(diagnostics=True), clock=steady_clock())
        apply_live(self, INFERENCE_PARAMS)
        every = f"{p['keyframe_every']} images" if p["keyframe_every"] else f"{p['keyframe_interval_s']} s"
        self.get_logger().info(
            f"backend {p['backend']}, chunks of {p['chunk_size']} keyframes (overlap {p['overlap']}), "
            f"keyframe every {every}, loops {'on' if p['loops'] else 'off'}, input QoS {p['input_qos']}, "
            f"transport stride {p['transport_stride']}")

    # ------------------------------------------------------------------ executor thread
    def _on_image(self, msg) -> None:
        self._camera_frame = msg.header.frame_id
        with self._lock:
            self._inputs.image(msg)
            self._queue_released()

    def _on_depth(self, msg) -> None:
        with self._lock:
            self._inputs.depth(msg)
            self._queue_released()

    def _on_imu(self, msg) -> None:
        with self._lock:
            self._inputs.imu(msg)
            self._queue_released()

    def _on_camera_info(self, msg) -> None:
        with self._lock:
            self._inputs.camera_info(msg)

    def _on_pairing_timer(self) -> None:
        """Release timed-out pairings; publish the status when input arrived since the last one
        (the input callbacks do not publish it: a paced player learns of new input within 50 ms)."""
        with self._lock:
            self._queue_released()
            received = [self.counters[name] for name in RECEIVED]
        if received != [self._status.last.get(name, 0) for name in RECEIVED]:
            self._status.publish()

    def _input_events(self, name: str):
        """QoS events of the input subscription ``name``: a publisher whose QoS cannot match (e.g. a
        best-effort camera while ``input_qos`` is reliable) sends nothing; logged and counted."""
        def incompatible(policy: str) -> None:
            with self._lock:
                self._skip(NodeCounter.QOS_INCOMPATIBLE,
                           f"a publisher on {self.resolve_topic_name(name)} offers QoS incompatible with "
                           f"input_qos {self.p['input_qos']} ({policy}): it sends this node nothing")

        return subscription_events(incompatible)

    def _queue_released(self, flush: bool = False) -> None:
        """Called with the lock held: queue the keyframes the inputs release."""
        for frame in self._inputs.release(flush=flush):
            dropped = self._worker.put(frame)
            if dropped is not None:
                self._skip(InferenceCounter.FRAMES_DROPPED,
                           f"keyframe queue full ({self._worker.capacity}): dropped the oldest keyframe "
                           f"{dropped.stamp_ns} ns; the backend is slower than the input")
            self.counters.add(InferenceCounter.FRAMES_QUEUED)

    # ------------------------------------------------------------------ ServiceOffload thread
    def _on_flush(self, request, response):
        """Messages still queued for the input callbacks may complete the pending images: wait
        until the inputs have been quiet for ``flush_quiet_s`` (at most pairing_timeout_s), then
        predict the last partial chunk and answer once it is published."""
        deadline = time.monotonic() + self.p["pairing_timeout_s"]
        while time.monotonic() < deadline and self._worker.running:
            with self._lock:
                self._queue_released()
                if (not self._inputs.pending
                        or time.monotonic() - self._inputs.last_input >= self.p["flush_quiet_s"]):
                    break
            time.sleep(0.02)
        with self._lock:
            self._queue_released(flush=True)
        flushed = self._worker.run_in_turn(lambda: self._publish(self.pipeline.flush()), FLUSH_TIMEOUT_S)
        response.success = flushed
        response.message = json.dumps(self.status())
        return response

    # ------------------------------------------------------------------ worker thread
    def _process(self, frame: Frame) -> None:
        self._publish(self.pipeline.push(frame))
        with self._lock:
            self.counters.add(InferenceCounter.FRAMES_PROCESSED)

    def _on_worker_error(self, frame: Frame | None, exc: Exception) -> None:
        self.get_logger().error(f"pipeline failed on a keyframe: {type(exc).__name__}: {exc}")
        with self._lock:
            self.counters.add(NodeCounter.WORKER_ERRORS)

    def _publish(self, preds: list[ChunkPrediction]) -> None:
        for pred in preds:
            pred.info.setdefault("camera_frame_id", self._camera_frame)  # for the mapper's TF
            self._chunks.publish(pred)
            with self._lock:
                self.counters.add(InferenceCounter.LOOP_CHUNKS_PUBLISHED if pred.kind == "loop"
                                  else InferenceCounter.CHUNKS_PUBLISHED)
            self.get_logger().info(f"{pred.kind} chunk {pred.chunk_id}: {pred.num_frames} frames "
                                   f"{pred.size_hw[1]}x{pred.size_hw[0]} ({pred.frame} frame)")
        self._chunks.publish_places(self.pipeline.take_places())
        if preds and self._resume_path is not None:
            self._save_resume_point()

    # ------------------------------------------------------------------ resume point
    def _resume(self, state_dir: str) -> pathlib.Path | None:
        """The resume point file in ``state_dir`` (None when off); continue from it when present."""
        if not state_dir:
            return None
        path = pathlib.Path(state_dir) / RESUME_FILE
        if path.exists():
            try:
                next_chunk_id, keyframes = load_resume_point(path)
            except ResumePointError as exc:
                self.get_logger().error(f"{exc}: starting afresh")
            else:
                self.pipeline.resume(next_chunk_id, keyframes)
                self.get_logger().info(f"resumed from {path}: next chunk {next_chunk_id}, {len(keyframes)} "
                                       "overlap keyframes")
        return path

    def _save_resume_point(self) -> None:
        try:
            save_resume_point(self._resume_path, *self.pipeline.resume_point())
        except OSError as exc:
            with self._lock:
                self._skip(NodeCounter.STATE_WRITE_ERRORS,
                           f"resume point not written to {self._resume_path}: {exc}")

    # ------------------------------------------------------------------ status and shutdown
    def status(self) -> dict:
        with self._lock:
            out = dict(self.counters)
            out.update(self._worker.stats())
            out["pending_pairing"] = self._inputs.pending
            out["worker_seconds"] = round(self._worker.busy_seconds, 3)
        out.update({f"pipeline_{k}": v for k, v in self.pipeline.stats.items()})
        out[BACKEND_FAILURES] = out.get(f"pipeline_{BACKEND_FAILURES}", 0)
        return out

    def close(self) -> None:
        self._worker.close()
        self._offload.close()


def main(argv=None) -> int:
    # The worker thread holds the GIL for long stretches; hand it to the executor thread more
    # often (default 5 ms) so that input callbacks keep up with a 100-500 Hz IMU.
    sys.setswitchinterval(0.0005)
    return spin_node(InferenceNode, argv, TUM_INPUTS)


if __name__ == "__main__":
    sys.exit(main())
