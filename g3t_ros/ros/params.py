"""Parameters of both nodes, built from the declarations of the configs they run (``g3t_ros.settings``).

inference_node: ``BackendChoice``, ``PipelineConfig`` (with its ``LoopConfig`` as ``loop_*``) and
``InferenceNodeOptions``; mapper_node: ``MapperConfig`` and ``MapperNodeOptions``.  The shipped
``config/g3t.yaml`` is ``render_yaml()`` (``g3t params``; a test keeps it current), and
``g3t map`` / ``g3t replay --params-file`` read such a file with ``read_params_file``.

Nodes call :func:`declare` at start-up; every invalid value is reported at once in a single
ParameterError, and the node exits with that message instead of running half-configured.
"""
from __future__ import annotations

import json
import pathlib
import re
import textwrap
from dataclasses import dataclass
from typing import Any, Callable

import yaml

from g3t_ros.backends.choice import BackendChoice, backend_params_problems
from g3t_ros.inference.pipeline import PipelineConfig
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.settings import (
    Setting,
    at_least,
    from_flat,
    non_empty,
    non_negative,
    one_of,
    positive,
    problems,
    setting,
    settings_of,
    validate,
)

QOS_CHOICES = ("sensor_data", "reliable", "lossless")
INFERENCE_NODE, MAPPER_NODE = "inference_node", "mapper_node"
# Chunks arrive strided by the inference node's transport_stride (4): aligning on every received
# pixel uses the pixels the offline mapper's align_stride 4 uses.
MAPPER_NODE_OVERRIDES = {"align_stride": 1}


FRAME_PREFIX_DOC = ("Put before every frame id the node publishes (e.g. robot1/ gives robot1/map and "
                    "robot1/g3t_chunk_<id>), for several robots in one TF tree; empty: none.")


class ParameterError(ValueError):
    """One or more parameters have invalid values."""


def _intrinsics(v: list) -> str | None:
    if len(v) != 4:
        return "must hold 4 numbers [fx, fy, cx, cy]"
    if v == [0.0] * 4 or (v[0] > 0 and v[1] > 0):
        return None
    return "needs fx, fy > 0 (or all zeros to use camera or camera_info)"


_ROBOT_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
RESERVED_ROBOTS = ("prior", "session")  # the fleet's names of a prior map and of this namespace's robot


def _robot_names(names: list) -> str | None:
    bad = [n for n in names if not _ROBOT_NAME.match(n) or n in RESERVED_ROBOTS]
    if bad:
        return (f"holds {bad}: robot namespaces are relative ROS names (robot1, fleet/robot2), not "
                f"{' or '.join(RESERVED_ROBOTS)}")
    return None if len(set(names)) == len(names) else "names a robot twice"


@dataclass(frozen=True)
class InferenceNodeOptions:
    """The inference node's own options: inputs, pairing, queueing, outputs, resume."""

    image_transport: str = setting("raw", "raw: sensor_msgs/Image on `image`; compressed: "
                                   "sensor_msgs/CompressedImage (JPEG/PNG) on `image`.", one_of("raw", "compressed"))
    use_depth: bool = setting(True, "Subscribe to `depth` (sensor_msgs/Image 32FC1 metres or 16UC1 millimetres, "
                              "registered to the colour image).")
    use_imu: bool = setting(True, "Subscribe to `imu` (sensor_msgs/Imu); its accelerometer gives gravity.")
    input_qos: str = setting("sensor_data", "QoS of the input subscriptions: sensor_data (best effort, keep last), "
                             "reliable (keep last: the oldest unread sample is overwritten when the node falls "
                             "behind) or lossless (reliable + keep all: a reliable publisher such as the bag player "
                             "waits for the node).", one_of(*QOS_CHOICES))
    input_qos_depth: int = setting(10, "History depth of the sensor_data / reliable input subscriptions (IMU: at "
                                   "least 500, 1 s at 500 Hz).", at_least(1))
    depth_tolerance_s: float = setting(0.02, "Largest |depth stamp - image stamp| for a depth image to pair with a "
                                       "colour image.", non_negative)
    imu_window_s: float = setting(0.05, "Accelerometer samples within +- this window of the image stamp are "
                                  "averaged.", positive)
    pairing_timeout_s: float = setting(0.5, "An image waits for its depth / IMU as long as those streams deliver "
                                       "(their stamps decide); once a stream has been quiet for this many "
                                       "wall-clock seconds, the image is used without it (counted).", positive)
    flush_quiet_s: float = setting(0.3, "`~/flush` first waits until no input arrived for this many seconds (at "
                                   "most pairing_timeout_s), so that messages still in flight complete the pending "
                                   "images; 0 = flush at once (a caller that knows every message arrived, as "
                                   "`g3t replay` does).", non_negative, live=True)
    intrinsics: list = setting([0.0, 0.0, 0.0, 0.0], "Colour camera [fx, fy, cx, cy] in pixels (pinhole); all "
                               "zeros = from `camera` or `camera_info`.", _intrinsics)
    require_intrinsics: bool = setting(True, "Skip (and count) images while no intrinsics are known.")
    queue_size: int = setting(40, "Bounded keyframe queue between the callbacks and the worker thread; when full "
                              "the oldest queued keyframe is dropped and counted.", at_least(1))
    transport_stride: int = setting(4, "Publish every n-th pixel (rows and columns) of the chunk pointmaps.",
                                    at_least(1))
    gravity_frame_id: str = setting("g3t_gravity", "header.frame_id of g3t/camera_to_gravity (after frame_prefix).",
                                    non_empty)
    frame_prefix: str = setting("", FRAME_PREFIX_DOC)
    chunk_history: int = setting(20, "Chunks kept by the RELIABLE + TRANSIENT_LOCAL chunk publishers and sent "
                                 "again to a subscriber that (re)joins, e.g. a restarted mapper (about 9.6 MB each "
                                 "for 25 frames of 640x480 at transport_stride 4).", at_least(1))
    state_dir: str = setting("", "Directory for the node's resume point (next chunk id and the overlap keyframes of "
                             "the last chunk, written atomically after every chunk); a restarted node goes on from "
                             "it. Empty: off.")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class MapperNodeOptions:
    """The mapper node's own options: outputs, queueing, crash-safe state."""

    map_frame_id: str = setting("map", "frame_id of g3t/map, g3t/path, g3t/pose and g3t/grid (z-up; after "
                                "frame_prefix).", non_empty)
    odom_frame: str = setting("", "Where tf2 exists (a ROS 2 workspace): the robot's odometry frame; when the "
                              "camera's frame (the images' header.frame_id) is known in TF under it, the mapper "
                              "broadcasts map -> odom. Empty, or without that TF: map -> the camera's frame.")
    frame_prefix: str = setting("", FRAME_PREFIX_DOC)
    save_dir: str = setting("g3t_map", "Directory that ~/save_map writes map.ply, trajectory.txt, chunks.json, "
                            "map.pgm / map.yaml and the mapper state (state/) to.", non_empty, live=True)
    map_every: int = setting(1, "Publish g3t/map after every n-th mapped chunk (and after every loop chunk).",
                             at_least(1), live=True)
    queue_size: int = setting(100, "Bounded queue of received chunks waiting for the mapper; when full the oldest "
                              "is dropped and counted.", at_least(1))
    pairing_timeout_s: float = setting(10.0, "Seconds a chunk's points / poses / info wait for the other parts "
                                       "before they are discarded (counted).", positive)
    state_dir: str = setting("", "Directory of the crash-safe state: every received chunk is journaled on arrival "
                             "and the mapper is snapshotted every snapshot_every chunks (atomic writes). Empty: "
                             "off.")
    resume: bool = setting(True, "With state_dir: start from the state found there (false: clear it first).")
    snapshot_every: int = setting(10, "With state_dir: write a mapper snapshot after every n-th chunk (a restart "
                                  "replays at most about 2 n journaled chunks).", at_least(1))
    robots: list = setting([], "Robot namespaces to merge into one map, relative to this node's (e.g. [robot1, "
                           "robot2]: their <robot>/g3t/chunk/* and <robot>/g3t/places): one mapper each, merged by "
                           "place matching into the first robot's frame. Empty: this namespace's robot alone.",
                           _robot_names, items=str)
    prior_map: str = setting("", "An earlier run folder (its state/, as save_map and g3t map write it) or a mapper "
                             "state directory: the robots relocalise against it by place matching and map in its "
                             "frame. Empty: none.")

    def __post_init__(self) -> None:
        validate(self)


INFERENCE_PARAMS: tuple[Setting, ...] = (settings_of(BackendChoice) + settings_of(PipelineConfig)
                                         + settings_of(InferenceNodeOptions))
MAPPER_PARAMS: tuple[Setting, ...] = (settings_of(MapperConfig, overrides=MAPPER_NODE_OVERRIDES)
                                      + settings_of(MergeConfig) + settings_of(MapperNodeOptions))
NODE_PARAMS = {INFERENCE_NODE: INFERENCE_PARAMS, MAPPER_NODE: MAPPER_PARAMS}


def config_of(cls: type, values: dict[str, Any]) -> Any:
    """The ``cls`` config held by a node's parameter ``values`` (the other parameters ignored)."""
    return from_flat(cls, _among(cls, values))


def _among(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    names = {s.name for s in settings_of(cls)}
    return {k: v for k, v in values.items() if k in names}


def defaults(specs: tuple[Setting, ...]) -> dict[str, Any]:
    return {s.name: s.default for s in specs}


def declare(node, specs: tuple[Setting, ...]) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` (with descriptions; read-only unless the setting is ``live``,
    so that ``ros2 param set`` on one fails instead of silently changing nothing), read and
    validate them (each one's check, then the checks across parameters, such as
    ``backend_params`` against the backend's options).

    Returns {name: value}; raises ParameterError listing every invalid value."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterException, ParameterUninitializedException
    from rclpy.parameter import Parameter

    values, bad = {}, []
    for s in specs:
        descriptor = ParameterDescriptor(description=s.doc, read_only=not s.live)
        # a list of names may be empty, which ROS cannot type by its value: declared as a string array
        initial = Parameter.Type.STRING_ARRAY if isinstance(s.default, list) and s.items is str else s.default
        try:
            node.declare_parameter(s.name, initial, descriptor)
        except ParameterException as exc:  # wrong type given on the command line or in YAML
            bad.append(f"{s.name}: {exc}")
            values[s.name] = s.default
            continue
        try:
            value = node.get_parameter(s.name).value
        except ParameterUninitializedException:  # a string array nobody set (or set to [] in a file)
            value = s.default
        values[s.name] = list(value) if isinstance(s.default, list) else value
    bad += problems(specs, values) + backend_params_problems(values)
    if bad:
        raise ParameterError(f"invalid parameters of {node.get_name()}: " + "; ".join(bad))
    return values


def apply_live(node, specs: tuple[Setting, ...], then: Callable[[str], None] | None = None,
               check: Callable[[dict], list[str]] | None = None) -> None:
    """Let a running ``node`` take new values of its ``live`` settings: a set-parameters callback
    (call after ``declare``) checks every value of the request first, each one's own check and
    then ``check(values)`` on all of the node's values with the new ones (the checks across
    parameters), and refuses the whole request with the reasons when one is bad; otherwise each
    value goes into ``node.p`` (the node's parameter dict, which is read where a value is used),
    is logged, and ``then(name)`` runs (on the executor thread: it must not block).  Read-only
    parameters are refused by rclpy itself."""
    from rcl_interfaces.msg import SetParametersResult

    live = {s.name: s for s in specs if s.live}

    def on_set(parameters) -> SetParametersResult:
        requested = [(live[p.name], list(p.value) if isinstance(live[p.name].default, list) else p.value)
                     for p in parameters if p.name in live]
        bad = [f"{s.name}={value!r} {problem}" for s, value in requested if (problem := s.problem(value))]
        if not bad and check is not None:
            bad = check({**node.p, **{s.name: value for s, value in requested}})
        if bad:
            return SetParametersResult(successful=False, reason="; ".join(bad))
        for s, value in requested:
            node.p[s.name] = value
            node.get_logger().info(f"{s.name} set to {value!r}")
            if then is not None:
                then(s.name)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


# -- parameter files ---------------------------------------------------------------------------
YAML_HEADER = """\
# Parameters of the g3t_ros nodes with their defaults (ros2 run ... --ros-args --params-file config/g3t.yaml;
# also g3t map / g3t replay --params-file).  Generated by `g3t params` from the declarations in the code
# (g3t_ros.settings); `ros2 param describe` shows the same descriptions.  The sections apply to the nodes
# in any namespace (-r __ns:=/robot1).  Parameters are read-only once a node runs, except those marked live.
# The inputs of inference_node are the relative topics image, depth, camera_info and imu (TUM names by
# default; remap with -r image:=/my/camera/image_raw).  Backend options: the section of the chosen backend
# (rgbd, g3t or vggt); backend_params (JSON) overrides them.
"""


def render_yaml() -> str:
    """Both nodes' parameters with their defaults and descriptions, as a ROS 2 parameter file:
    sections ``/**/inference_node`` and ``/**/mapper_node``, which apply in any namespace (a plain
    ``inference_node:`` key applies at the root namespace only), dotted names (``rgbd.*``) as
    nested sections, the live ones marked."""
    lines = [YAML_HEADER.rstrip("\n")]
    for node, specs in NODE_PARAMS.items():
        lines += [f"/**/{node}:", "  ros__parameters:"]
        section = ""
        for s in specs:
            group, _, name = s.name.rpartition(".")
            indent = "      " if group else "    "
            if group != section:
                section = group
                if group:
                    lines.append(f"    {group}:")
            doc = s.doc + (" [live: may be set while the node runs]" if s.live else "")
            lines += textwrap.wrap(doc, 110 - len(indent), initial_indent=f"{indent}# ",
                                   subsequent_indent=f"{indent}# ")
            lines.append(f"{indent}{name}: {json.dumps(s.default)}")
    return "\n".join(lines) + "\n"


def flat_parameters(values: dict, prefix: str = "") -> dict[str, Any]:
    """A ros__parameters mapping with nested sections as dotted names (``rgbd: {dense: x}`` is
    ``rgbd.dense``, as ROS 2 reads it)."""
    out = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        out.update(flat_parameters(value, f"{name}.") if isinstance(value, dict) else {name: value})
    return out


def read_params_file(path: str | pathlib.Path) -> dict[str, dict[str, Any]]:
    """{node name: {parameter: value}} of a ROS 2 parameter file for the g3t_ros nodes (sections
    named by the node, in any namespace: ``inference_node``, ``/inference_node``,
    ``/**/inference_node``, ``/robot1/inference_node``; ``/**`` for both); unknown parameter
    names raise ParameterError naming them."""
    try:
        doc = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: not a ROS 2 parameter file (a mapping of node names)")
    out: dict[str, dict[str, Any]] = {node: {} for node in NODE_PARAMS}
    for key, section in doc.items():
        name = str(key).rstrip("/").rpartition("/")[2]
        targets = list(NODE_PARAMS) if name in ("**", "*") else [name] if name in NODE_PARAMS else []
        values = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else None
        if not isinstance(values, dict):
            raise ParameterError(f"{path}: section {key!r} has no ros__parameters mapping")
        values = flat_parameters(values)
        for node in targets:
            known = {s.name for s in NODE_PARAMS[node]}
            unknown = sorted(set(values) - known) if name not in ("**", "*") else []
            if unknown:
                raise ParameterError(f"{path}: unknown {node} parameter(s): {', '.join(unknown)}")
            out[node].update({k: v for k, v in values.items() if k in known})
    return out


def config_problems(cls: type) -> Callable[[dict], list[str]]:
    """A ``check`` for ``apply_live``: what building the ``cls`` config from the values refuses
    (its checks across fields, such as a grid band whose bottom is above its top)."""
    def check(values: dict) -> list[str]:
        try:
            config_of(cls, values)
        except ValueError as exc:
            return [str(exc)]
        return []

    return check


def offline_values(node_values: dict[str, dict[str, Any]]) -> tuple[dict, dict, dict]:
    """The BackendChoice, PipelineConfig and MapperConfig values among the nodes' parameters (as
    ``read_params_file`` returns them), for running both sides in one process (``g3t map``).  The
    mapper node's align_stride counts transported pixels: offline it is align_stride x
    transport_stride.  The nodes' own options do not apply offline and are left out."""
    inference, mapper = node_values[INFERENCE_NODE], dict(node_values[MAPPER_NODE])
    if "align_stride" in mapper:
        mapper["align_stride"] *= inference.get("transport_stride", InferenceNodeOptions().transport_stride)
    return _among(BackendChoice, inference), _among(PipelineConfig, inference), _among(MapperConfig, mapper)


def merge_values(node_values: dict[str, dict[str, Any]]) -> dict:
    """The MergeConfig values among the mapper node's parameters (``read_params_file``), for a
    later session mapped without ROS (``g3t map --prior-map``)."""
    return _among(MergeConfig, node_values[MAPPER_NODE])
