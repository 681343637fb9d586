"""Parameters of both nodes: one declaration each (name, default, description, check).

``config/g3t.yaml`` lists exactly these defaults under ``ros__parameters`` (a test keeps the two
in step).  Nodes call :func:`declare` at start-up; every invalid value is reported at once in a
single ParameterError, and the node exits with that message instead of running half-configured.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Callable


class ParameterError(ValueError):
    """One or more parameters have invalid values."""


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    description: str
    check: Callable[[Any], str | None] | None = None  # returns a problem, or None when valid


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _at_least(n):
    return lambda v: None if v >= n else f"must be >= {n}"


def _one_of(*choices):
    return lambda v: None if v in choices else f"must be one of {', '.join(map(repr, choices))}"


def _json_object(v):
    try:
        return None if isinstance(json.loads(v), dict) else "must be a JSON object"
    except json.JSONDecodeError as exc:
        return f"is not valid JSON ({exc})"


def _intrinsics(v):
    v = list(v)
    if len(v) != 4:
        return "must hold 4 numbers [fx, fy, cx, cy]"
    if v == [0.0] * 4 or (v[0] > 0 and v[1] > 0):
        return None
    return "needs fx, fy > 0 (or all zeros to use camera_info)"


def _camera(v):
    from g3t_ros.io.cameras import resolve_camera

    if not v:
        return None
    try:
        resolve_camera(v)
    except ValueError as exc:
        return str(exc)
    return None


def _non_empty(v):
    return None if v.strip() else "must not be empty"


QOS_CHOICES = ("sensor_data", "reliable", "lossless")

INFERENCE_PARAMS: tuple[Param, ...] = (
    Param("backend", "rgbd", "Chunk backend: rgbd (depth + accelerometer + visual odometry), g3t or vggt "
          "(network, needs backend_params.checkpoint), or module:Class of a g3t_ros.backends.Backend subclass.",
          _non_empty),
    Param("backend_params", "{}", "JSON object of keyword arguments for the backend, e.g. "
          '{"checkpoint": "/path/model.pt", "device": "cuda"}.', _json_object),
    Param("chunk_size", 25, "Keyframes per sequential chunk.", _at_least(2)),
    Param("overlap", 7, "Keyframes shared by consecutive chunks (used to align them).", _at_least(1)),
    Param("keyframe_every", 0, "Use every k-th image as a keyframe (0: one whenever keyframe_interval_s of stamps "
          "passed); the others are not decoded.", _non_negative),
    Param("keyframe_interval_s", 0.15, "With keyframe_every 0: seconds of image stamps between keyframes (every 5th "
          "image at 30 Hz, every 2nd at 10 Hz).", _non_negative),
    Param("min_chunk_fraction", 0.3, "A sequential chunk with fewer than ceil(this x chunk_size) keyframes left "
          "(keyframes without depth / intrinsics, or that the backend cannot track, are left out) is skipped and "
          "counted.", lambda v: None if 0.0 <= v <= 1.0 else "must be in [0, 1]"),
    Param("loops", True, "Detect loops and predict loop chunks."),
    Param("loop_chunk_size", 3, "Keyframes taken around each end of a detected loop.", _at_least(1)),
    Param("loop_min_gap_keyframes", 30, "Minimum keyframe distance between the two ends of a loop.", _at_least(1)),
    Param("loop_similarity_threshold", 0.5, "Appearance cosine similarity that makes a loop candidate.", _positive),
    Param("image_transport", "raw", "raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage "
          "(JPEG/PNG) on `image`.", _one_of("raw", "compressed")),
    Param("use_depth", True, "Subscribe to `depth` (sensor_msgs/Image 32FC1 metres or 16UC1 millimetres, "
          "registered to the colour image)."),
    Param("use_imu", True, "Subscribe to `imu` (sensor_msgs/Imu); its accelerometer gives gravity."),
    Param("input_qos", "sensor_data", "QoS of the input subscriptions: sensor_data (best effort, keep last), "
          "reliable (keep last: the oldest unread sample is overwritten when the node falls behind) or lossless "
          "(reliable + keep all: a reliable publisher such as the bag player waits for the node).",
          _one_of(*QOS_CHOICES)),
    Param("input_qos_depth", 10, "History depth of the sensor_data / reliable input subscriptions (IMU: at least 500, "
          "1 s at 500 Hz).",
          _at_least(1)),
    Param("depth_tolerance_s", 0.02, "Largest |depth stamp - image stamp| for a depth image to pair with a colour image.",
          _non_negative),
    Param("imu_window_s", 0.05, "Accelerometer samples within +- this window of the image stamp are averaged.",
          _positive),
    Param("pairing_timeout_s", 0.5, "An image waits for its depth / IMU as long as those streams deliver (their "
          "stamps decide); once a stream has been quiet for this many wall-clock seconds, the image is used without "
          "it (counted).", _positive),
    Param("flush_quiet_s", 0.3, "`~/flush` first waits until no input arrived for this many seconds (at most "
          "pairing_timeout_s), so that messages still in flight complete the pending images; 0 = flush at once "
          "(a caller that knows every message arrived, as `g3t replay` does).", _non_negative),
    Param("camera", "", "Camera preset (freiburg1, freiburg2, freiburg3, g3t_synth) or the path of a camera.yaml: "
          "its intrinsics (unless `intrinsics` is set), lens distortion, accelerometer mounting and rolling shutter "
          "for the backend (unless backend_params sets them). Empty: K and distortion from `camera_info`.",
          _camera),
    Param("intrinsics", [0.0, 0.0, 0.0, 0.0], "Colour camera [fx, fy, cx, cy] in pixels (pinhole); all zeros = "
          "from `camera` or `camera_info`.", _intrinsics),
    Param("require_intrinsics", True, "Skip (and count) images while no intrinsics are known.", None),
    Param("queue_size", 40, "Bounded keyframe queue between the callbacks and the worker thread; when full the "
          "oldest queued keyframe is dropped and counted.", _at_least(1)),
    Param("archive_max_mb", 256.0, "Memory budget of the compressed keyframe archive loop chunks are built from; over it, "
          "old keyframes are thinned evenly (every 2nd, 4th, ... kept); 0 = keep all.", _non_negative),
    Param("transport_stride", 4, "Publish every n-th pixel (rows and columns) of the chunk pointmaps.", _at_least(1)),
    Param("gravity_frame_id", "g3t_gravity", "header.frame_id of /g3t/camera_to_gravity.", _non_empty),
    Param("chunk_history", 20, "Chunks kept by the RELIABLE + TRANSIENT_LOCAL chunk publishers and sent again to a "
          "subscriber that (re)joins, e.g. a restarted mapper (about 9.6 MB each for 25 frames of 640x480 at "
          "transport_stride 4).", _at_least(1)),
    Param("state_dir", "", "Directory for the node's resume point (next chunk id and the overlap keyframes of the "
          "last chunk, written atomically after every chunk); a restarted node goes on from it. Empty: off."),
)

MAPPER_PARAMS: tuple[Param, ...] = (
    # -- g3t_ros.mapping.mapper.MapperConfig (same names and defaults, except align_stride)
    Param("mode", "auto", "Pose graph: ga (Sim_y(3), 5 DoF, GA-Procrustes), sim3 (Sim(3), 7 DoF, Procrustes) or auto "
          "(ga for gravity chunks, sim3 for camera chunks).", _one_of("ga", "sim3", "auto")),
    Param("fix_scale", "auto", "Hold every chunk's scale at 1: true, false, or auto (for metric chunks).",
          _one_of("auto", "true", "false")),
    Param("voxel_size", 0.02, "Voxel edge of the fused map (map metres).", _positive),
    Param("map_conf_rel", 0.5, "A pixel enters the map when conf > max(map_conf_min, map_conf_rel x median conf).",
          _non_negative),
    Param("map_conf_min", 0.0, "Absolute confidence floor for map pixels.", _non_negative),
    Param("align_stride", 1, "Pixel-grid subsampling of the *received* pointmaps for alignment; 1 with the "
          "inference node's transport_stride 4 aligns on the pixels the offline mapper (align_stride 4) uses.",
          _at_least(1)),
    Param("align_store_max_mb", 256.0, "Memory budget (MiB) of the stored alignment pointmaps; over it, old chunks "
          "are thinned (duplicate frames, then pixels, then frames; counted); 0 = keep all.", _non_negative),
    Param("align_conf_rel", 0.1, "Alignment keeps pixels with conf above this fraction of the median.", _non_negative),
    Param("align_huber_delta", 0.1,
          "Huber threshold of the IRLS alignment (metres; the chunk's own units for non-metric backends).",
          _positive),
    Param("align_min_points", 200, "Fewest valid shared points for an alignment to be accepted.", _at_least(3)),
    Param("align_min_inlier_fraction", 0.3, "Smallest inlier fraction for an alignment to be accepted.",
          _non_negative),
    Param("align_max_residual_rel", 0.1, "Largest residual RMS / point spread for an alignment to be accepted.",
          _positive),
    Param("align_translation", "points", "Translation of a chunk alignment: points (the points' centroid, the "
          "paper's Algorithm 1/2) or cameras (the centre of the shared cameras, so a gravity tilt between chunks "
          "pivots about the cameras; for cameras that mostly rotate in place).", _one_of("points", "cameras")),
    Param("sigma_floor", 1e-3, "Smallest edge noise sigma of the pose graph.", _positive),
    Param("sigma_reference_points", 1000, "Point count at which an edge gets its diagnostic sigma.", _at_least(1)),
    Param("loop_kernel", "cauchy", "Robust kernel of edges touching a loop chunk (a GTSAM M-estimator name).",
          _non_empty),
    Param("loop_kernel_param", 3.0, "Parameter of the loop kernel (whitened units).", _positive),
    Param("batch_after_loop", True, "Full batch Levenberg-Marquardt after a chunk that adds a loop edge."),
    Param("segment_anchor_sigma", 1.0, "Prior sigma anchoring a new, disconnected segment.", _positive),
    Param("relinearize_threshold", 0.01, "iSAM2 relinearisation threshold.", _positive),
    Param("batch_max_iterations", 30, "Levenberg-Marquardt iterations of a batch solve.", _at_least(1)),
    # -- the node itself
    Param("map_frame_id", "map", "frame_id of /g3t/map, /g3t/path and /g3t/pose (z-up).", _non_empty),
    Param("save_dir", "g3t_map", "Directory that ~/save_map writes map.ply, trajectory.txt, chunks.json and the "
          "mapper state (state/) to.", _non_empty),
    Param("map_every", 1, "Publish /g3t/map after every n-th mapped chunk (and after every loop chunk).",
          _at_least(1)),
    Param("queue_size", 100, "Bounded queue of received chunks waiting for the mapper; when full the oldest is "
          "dropped and counted.", _at_least(1)),
    Param("pairing_timeout_s", 10.0, "Seconds a chunk's points / poses / info wait for the other parts before they "
          "are discarded (counted).", _positive),
    Param("state_dir", "", "Directory of the crash-safe state: every received chunk is journaled on arrival and the "
          "mapper is snapshotted every snapshot_every chunks (atomic writes). Empty: off."),
    Param("resume", True, "With state_dir: start from the state found there (false: clear it first)."),
    Param("snapshot_every", 10, "With state_dir: write a mapper snapshot after every n-th chunk (a restart replays "
          "at most about 2 n journaled chunks).", _at_least(1)),
)
MAPPER_NODE_ONLY = ("map_frame_id", "save_dir", "map_every", "queue_size", "pairing_timeout_s", "state_dir", "resume",
                    "snapshot_every")


def problems(specs: tuple[Param, ...], values: dict) -> list[str]:
    """Every problem with ``values`` (one line each); empty when all are valid."""
    out = []
    for p in specs:
        value = values[p.name]
        if isinstance(p.default, bool) != isinstance(value, bool):
            out.append(f"{p.name}={value!r} must be a boolean" if isinstance(p.default, bool)
                       else f"{p.name}={value!r} must not be a boolean")
            continue
        problem = p.check(value) if p.check else None
        if problem:
            out.append(f"{p.name}={value!r} {problem}")
    return out


def declare(node, specs: tuple[Param, ...]) -> dict:
    """Declare ``specs`` on ``node`` (with descriptions), read and validate them.

    Returns {name: value}; raises ParameterError listing every invalid value."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterException

    values, bad = {}, []
    for p in specs:
        try:
            node.declare_parameter(p.name, p.default, ParameterDescriptor(description=p.description))
        except ParameterException as exc:  # wrong type given on the command line or in YAML
            bad.append(f"{p.name}: {exc}")
            values[p.name] = p.default
            continue
        value = node.get_parameter(p.name).value
        values[p.name] = list(value) if isinstance(p.default, list) else value
    bad += problems(specs, values)
    if bad:
        raise ParameterError(f"invalid parameters of {node.get_name()}: " + "; ".join(bad))
    return values


def defaults(specs: tuple[Param, ...]) -> dict:
    return {p.name: p.default for p in specs}


def mapper_config_values(values: dict) -> dict:
    """The MapperConfig keyword arguments among the mapper node's parameter values."""
    out = {k: v for k, v in values.items() if k not in MAPPER_NODE_ONLY}
    out["fix_scale"] = {"auto": None, "true": True, "false": False}[out["fix_scale"]]
    return out
