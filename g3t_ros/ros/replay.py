"""Replay a bag through the inference and mapper nodes over DDS (``g3t replay``).

Starts ``inference_node`` and ``mapper_node`` as separate processes (``use_sim_time``, TUM
remappings), plays the bag into them with the player node (bag stamps, ``/clock``; ``--rate 0``,
the default, plays as fast as the pipeline keeps up without dropping), records every ``/g3t/*``
topic to ``DIR/recording/`` (ROS 2 bag, MCAP storage: open it in Foxglove), flushes the last
chunk, calls the mapper's ``~/save_map`` (``DIR/map.ply``, ``trajectory.txt``, ``chunks.json``,
``state/``), and when the bag carries ground truth (TUM ``/tf`` world -> kinect) or
``--groundtruth`` is given writes ``groundtruth.txt``, the metrics and ``report.md`` with figures.
Node logs: ``DIR/logs/``.  The replay's processes use g3t_ros's Fast DDS profile
(``g3t_ros.ros.dds_profile``) unless the user has their own.
"""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import threading
import time

OUTPUTS = ("trajectory.txt", "map.ply", "chunks.json", "state", "recording", "metrics.json", "logs", "report.md")


class ReplayError(RuntimeError):
    """The replay could not run to the end (a node died, a service did not answer)."""


# ---------------------------------------------------------------------- node processes

def node_command(node: str, params: dict, params_file: str | pathlib.Path | None = None) -> list[str]:
    """The command line of a node process: ``params_file`` first, then ``params`` (which win)."""
    cmd = [sys.executable, "-m", f"g3t_ros.ros.{node}", "--ros-args"]
    if params_file:
        cmd += ["--params-file", str(pathlib.Path(params_file).resolve())]
    for name, value in params.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ",".join(repr(v if isinstance(v, int) else float(v)) for v in value) + "]"
        elif isinstance(value, str):
            text = "'" + value.replace("'", "''") + "'"  # a YAML string, whatever it looks like
        else:
            text = str(value)
        cmd += ["-p", f"{name}:={text}"]
    return cmd


class NodeProcess:
    def __init__(self, node: str, params: dict, log_dir: pathlib.Path, params_file: str | None = None):
        self.name = node
        self.log_path = log_dir / f"{node}.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(node_command(node, params, params_file), env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def cpu_seconds(self) -> float | None:
        """User + system CPU seconds of the node process so far (Linux /proc); None elsewhere."""
        return process_cpu_seconds(self.proc.pid)

    def check(self) -> None:
        if self.proc.poll() is not None:
            tail = self.log_path.read_text().strip().splitlines()[-5:]
            raise ReplayError(f"{self.name} exited with {self.proc.returncode}: " + " | ".join(tail))

    def stop(self, timeout_s: float = 15.0) -> int:
        from g3t_ros.ros.runtime import interrupt_and_wait

        code = interrupt_and_wait(self.proc, timeout_s)
        self._log.close()
        return code


def process_cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (from /proc); None when unreadable."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def cpu_snapshot(procs: list[NodeProcess]) -> dict[str, float | None]:
    """CPU seconds so far of the node processes and of this one ("replay")."""
    return {**{p.name: p.cpu_seconds() for p in procs}, "replay": process_cpu_seconds(os.getpid())}


# ---------------------------------------------------------------------- the replay

def bag_intrinsics(bag: pathlib.Path):
    """The K that the offline tools use for this bag (camera_info, or the calibrated TUM preset
    when the bag's camera_info holds the ROS default and its name names the Kinect)."""
    from g3t_ros.io.bags import read_bag

    for frame in read_bag(bag, horizon_s=0.2):
        return frame.K
    return None


def bag_groundtruth(bag: pathlib.Path):
    """Ground-truth T_world_cam at the colour stamps from the bag's /tf, or None."""
    import numpy as np

    from g3t_ros.io.bags import read_bag
    from g3t_ros.io.trajectory import Trajectory

    stamps, poses = [], []
    for frame in read_bag(bag):
        if frame.T_world_cam_gt is not None:
            stamps.append(frame.stamp_ns)
            poses.append(frame.T_world_cam_gt)
    return Trajectory(np.array(stamps, np.int64), np.array(poses)) if stamps else None


class _Watch:
    """Latest JSON status of each node (filled by subscriptions); ``changed`` is notified on
    each status message and answered service call, so that the replay's waits end at once."""

    def __init__(self, node):
        from std_msgs.msg import String

        from g3t_ros.ros.runtime import reliable_qos, subscription_events
        from g3t_ros.ros.topics import INFERENCE_STATUS, MAPPER_STATUS

        self.inference: dict = {}
        self.mapper: dict = {}
        self.changed = threading.Condition()
        for key, topic in (("inference", INFERENCE_STATUS), ("mapper", MAPPER_STATUS)):
            node.create_subscription(String, topic, lambda m, key=key: self._set(key, m), reliable_qos(10),
                                     event_callbacks=subscription_events())

    def _set(self, name: str, msg) -> None:
        status = json.loads(msg.data)
        with self.changed:
            setattr(self, name, status)
            self.changed.notify_all()

    def notify(self, _future=None) -> None:
        with self.changed:
            self.changed.notify_all()


def _call(node, service: str, procs, timeout_s: float, watch: _Watch) -> str:
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, service)
    deadline = time.monotonic() + timeout_s
    while not client.wait_for_service(timeout_sec=0.2):
        for p in procs:
            p.check()
        if time.monotonic() > deadline:
            raise ReplayError(f"service {service} not available")
    future = client.call_async(Trigger.Request())
    future.add_done_callback(watch.notify)
    _wait_until(future.done, procs, max(0.0, deadline - time.monotonic()), f"{service} to answer", watch.changed)
    result = future.result()
    if not result.success:
        raise ReplayError(f"{service} failed: {result.message}")
    return result.message


# What the replay sets on the nodes: bag time; the player delivers every stream, so the
# inference node waits for it (lossless, long pairing timeout); flush is called once the node
# has received every played message.
REPLAY_INFERENCE_PARAMS = {"use_sim_time": True, "input_qos": "lossless", "pairing_timeout_s": 10.0,
                           "flush_quiet_s": 0.0}


def replay(bag, out, *, inference_params: dict | None = None, mapper_params: dict | None = None,
           params_file: str | pathlib.Path | None = None, rate: float = 0.0, groundtruth=None,
           timeout_s: float = 1800.0, log=print, on_started=None) -> dict:
    """Run the whole replay (see the module docstring); returns the metrics dict also written to
    ``out/metrics.json``.  ``inference_params`` / ``mapper_params``: node parameters by name
    (g3t_ros.ros.params), over those of ``params_file`` and the defaults; without ``camera`` or
    ``intrinsics`` the camera comes from the bag (a camera.yaml beside it, the preset its name
    names, else its camera_info's K).  ``on_started(logs_dir)`` is called once the node
    processes run, before the bag plays (``g3t replay --view`` starts its viewer there).  Raises
    InputError for a bad bag, ParameterError for bad parameters, ReplayError when a node fails."""
    import rclpy

    from g3t_ros.io.bag_layout import TUM_TOPICS
    from g3t_ros.io.cameras import camera_spec_of_source
    from g3t_ros.io.trajectory import read_tum_trajectory, write_tum_trajectory
    from g3t_ros.ros.dds_profile import use_default_profile
    from g3t_ros.ros.params import (
        INFERENCE_NODE,
        INFERENCE_PARAMS,
        MAPPER_NODE,
        MAPPER_PARAMS,
        ParameterError,
        defaults,
        problems,
        read_params_file,
    )
    from g3t_ros.ros.player import BagPlayer
    from g3t_ros.ros.recorder import TopicRecorder
    from g3t_ros.ros.runtime import BackgroundSpinner
    from g3t_ros.ros.topics import CHUNK_INFO, CHUNK_POINTS, CHUNK_POSES, FLUSH, MAP, SAVE_MAP, TUM_BAG_TOPICS

    bag, out = pathlib.Path(bag), pathlib.Path(out)
    clash = [name for name in OUTPUTS if (out / name).exists()]
    if clash:
        raise ValueError(f"{out} holds the output of an earlier run ({', '.join(clash)}); choose another --out")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    from_file = read_params_file(params_file) if params_file else {INFERENCE_NODE: {}, MAPPER_NODE: {}}
    inference = {**defaults(INFERENCE_PARAMS), **from_file[INFERENCE_NODE], **(inference_params or {})}
    mapper = {**defaults(MAPPER_PARAMS), **from_file[MAPPER_NODE], **(mapper_params or {})}
    bad = problems(INFERENCE_PARAMS, inference) + problems(MAPPER_PARAMS, mapper)
    if bad:
        raise ParameterError("; ".join(bad))
    camera = inference["camera"] or camera_spec_of_source(bag)
    K = bag_intrinsics(bag)  # also validates the bag before any process starts
    intrinsics = inference["intrinsics"]
    if not camera and not any(intrinsics) and K is not None:
        intrinsics = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    inference_args = {**(inference_params or {}), **REPLAY_INFERENCE_PARAMS, "camera": camera or "",
                      "intrinsics": [float(v) for v in intrinsics]}
    mapper_args = {**(mapper_params or {}), "use_sim_time": True, "save_dir": str(out.resolve())}
    use_default_profile()  # for this process and the node processes (before rclpy.init)
    procs = [NodeProcess(MAPPER_NODE, mapper_args, out / "logs", params_file),
             NodeProcess(INFERENCE_NODE, inference_args, out / "logs", params_file)]
    rclpy.init()
    node = rclpy.create_node("g3t_replay")
    spinner = BackgroundSpinner(node)
    recorder = None
    try:
        if on_started is not None:
            on_started(out / "logs")
        received = {TUM_BAG_TOPICS["image"]: "images_received", TUM_BAG_TOPICS["depth"]: "depth_received",
                    TUM_BAG_TOPICS["imu"]: "imu_received"}
        player = BagPlayer(node, bag, rate=rate, image_topic=TUM_TOPICS.rgb, received_keys=received)
        for topic, reason in player.stats.skipped_topics.items():
            log(f"  not replayed: {topic} ({reason}; ground truth is read from the bag file directly)"
            if topic == TUM_TOPICS.tf else f"  not replayed: {topic} ({reason})")
        watch = _Watch(node)
        recorder = TopicRecorder(node, out / "recording", now_ns=lambda: player.current_ns)
        map_topic = node.resolve_topic_name(MAP)
        _wait_until(lambda: node.count_subscribers(CHUNK_POINTS) > 1 and watch.inference and watch.mapper
                    and all(node.count_publishers(t) > 0 for t in (CHUNK_INFO, CHUNK_POSES, MAP)),
                    procs, 60, "the nodes to start")
        inputs = [t for name, t in TUM_BAG_TOPICS.items() if t in player.topics
                  and not (name == "camera_info" and (camera or any(intrinsics)))]  # not subscribed then
        player.wait_for_subscribers(inputs)
        log(f"replaying {bag.name} ({player.duration_s:.1f} s, topics {', '.join(inputs)}) "
            f"{'as fast as the pipeline keeps up' if rate == 0 else f'at {rate:g}x'}")

        def progress(stats, bag_ns):
            for p in procs:
                p.check()
            s, m = watch.inference, watch.mapper
            log(f"  {stats.bag_seconds:6.1f}/{player.duration_s:.1f} s | {stats.images} images | "
                f"{s.get('frames_processed', 0)} keyframes | {s.get('chunks_published', 0)} chunks, "
                f"{s.get('loop_chunks_published', 0)} loops | {m.get('chunks_mapped', 0)} mapped | "
                f"{stats.realtime_factor:.1f}x real time")
            if time.monotonic() - started > timeout_s:
                raise TimeoutError(f"replay exceeded {timeout_s:.0f} s")

        play_started = time.monotonic()
        cpu_at_start = cpu_snapshot(procs)
        play = player.play(progress=progress)
        # Barrier: every played input message has reached the node before the stream is flushed.
        sent = {key: play.per_topic.get(topic, 0) for topic, key in received.items()}
        try:
            _wait_until(lambda: all(watch.inference.get(k, 0) >= n for k, n in sent.items()), procs, 60,
                        "the inference node to receive every played message", watch.changed)
        except ReplayError:
            log(f"  warning: inference node received {({k: watch.inference.get(k) for k in sent})} of {sent}")
        phases = {"play": time.monotonic() - play_started}
        flushed = json.loads(_call(node, FLUSH, procs, 300, watch))
        phases["flush"] = time.monotonic() - play_started - sum(phases.values())
        total = flushed["chunks_published"] + flushed["loop_chunks_published"]
        # every chunk complete at the mapper (not just some of its parts) before the map is saved
        _wait_until(lambda: watch.mapper.get("chunks_received", 0) >= total,
                    procs, 120, f"the mapper to receive {total} chunks", watch.changed)
        phases["mapper_catch_up"] = time.monotonic() - play_started - sum(phases.values())
        maps_before = recorder.counts.get(map_topic, 0)
        saved = _call(node, SAVE_MAP, procs, 600, watch)
        end_to_end_s = time.monotonic() - play_started
        cpu_at_end = cpu_snapshot(procs)
        phases["save_map"] = end_to_end_s - sum(phases.values())
        _wait_until(lambda: watch.mapper.get("chunks_received", 0) >= total and not watch.mapper.get("busy"),
                    procs, 30, "the mapper's final status")
        # the map save_map publishes (the saved one) is the last the recording holds: wait until a
        # map newer than the call has arrived and no other follows
        _wait_until(lambda: recorder.counts.get(map_topic, 0) > maps_before, procs, 30,
                    "the saved map to reach the recorder")
        settled = [recorder.counts[map_topic], time.monotonic()]

        def map_settled() -> bool:
            if recorder.counts[map_topic] != settled[0]:
                settled[:] = [recorder.counts[map_topic], time.monotonic()]
            return time.monotonic() - settled[1] > 0.5

        _wait_until(map_settled, procs, 30, "the recorded map to settle")
        recorded = recorder.close()
        inference_status, mapper_status = dict(watch.inference), dict(watch.mapper)
    finally:
        if recorder is not None:
            recorder.close()
        spinner.close()
        node.destroy_node()
        rclpy.try_shutdown()
        codes = {p.name: p.stop() for p in procs}
    log(f"  {saved}")
    if any(codes.values()):
        raise ReplayError(f"node exit codes {codes}; see {out / 'logs'}")
    metrics = {"replay": {"bag": str(bag), "bag_seconds": play.bag_seconds, "play_seconds": play.wall_seconds,
                          "end_to_end_seconds": end_to_end_s, "realtime_factor": play.bag_seconds / end_to_end_s,
                          "startup_seconds": play_started - started,
                          "phase_seconds": {k: round(v, 3) for k, v in phases.items()},
                          # CPU seconds each process used from the first played message to the saved map
                          "cpu_seconds": {k: round(cpu_at_end[k] - v, 2) for k, v in cpu_at_start.items()
                                          if v is not None and cpu_at_end[k] is not None},
                          "images": play.images, "messages": play.messages, "backend": inference["backend"],
                          "mode": mapper["mode"],
                          "rate": rate, "recorded": recorded},
               "inference": inference_status, "mapper": mapper_status}
    from g3t_ros.io.ply import read_ply

    metrics["replay"]["map_points"] = len(read_ply(out / "map.ply")[0])
    gt = read_tum_trajectory(groundtruth) if groundtruth else bag_groundtruth(bag)
    if gt is not None:
        write_tum_trajectory(out / "groundtruth.txt", gt.stamps_ns, gt.T_world_cam, header="ground truth T_world_cam")
    if gt is not None:
        from g3t_ros.eval.metrics import EvalError, evaluate_trajectories

        try:
            summary = evaluate_trajectories(read_tum_trajectory(out / "trajectory.txt"), gt, align="sim3")
            metrics["eval"] = {k: v for k, v in summary.items() if not isinstance(v, (list, dict))}
        except EvalError as exc:
            log(f"  accuracy not evaluated: {exc}")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1, default=str) + "\n")
    if gt is not None:
        _write_report(out, log)
    metrics["out"] = str(out)
    return metrics


def _write_report(out: pathlib.Path, log) -> None:
    """report.md + figures (g3t report); a failure there costs the figures, not the replay."""
    from g3t_ros.eval.report import write_report
    from g3t_ros.io.errors import InputError

    try:
        write_report(out)
    except (OSError, InputError, ValueError, TypeError, KeyError) as exc:
        log(f"  report not written: {exc}")


def _wait_until(predicate, procs, timeout_s: float, what: str, wake: threading.Condition | None = None) -> None:
    """Poll ``predicate`` (under ``wake``, which wakes the wait early when notified) every 50 ms
    at most, checking that the node processes live; ReplayError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    wake = wake or threading.Condition()
    with wake:
        while not predicate():
            for p in procs:
                p.check()
            if time.monotonic() > deadline:
                raise ReplayError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            wake.wait(timeout=0.05)
