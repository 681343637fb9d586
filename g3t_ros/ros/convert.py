"""numpy <-> ROS 2 message conversions used by both nodes (no cv_bridge, no sensor_msgs_py).

Conventions: stamps are int nanoseconds; poses are 4x4 float64 homogeneous matrices ``T_a_b``
(x_a = T_a_b @ x_b); colour arrays are (H, W, 3) uint8 RGB; depth arrays are (H, W) float32
metres with NaN = no reading.

Chunk messages (the contract of ``/g3t/chunk/*``, see the README's topic table):

* ``/g3t/chunk/points`` sensor_msgs/PointCloud2, organised, height = N*h, width = w (rows of
  frame i are ``i*h .. (i+1)*h-1``), fields x, y, z, confidence (float32) and rgb (float32
  holding the bytes of uint32 ``r<<16 | g<<8 | b``), little-endian, point_step 20.
* ``/g3t/chunk/poses`` nav_msgs/Path, one PoseStamped per frame: T_chunk_cam, stamp = source
  image stamp.
* ``/g3t/chunk/info`` std_msgs/String, JSON (see :func:`chunk_info_json`).

All three share one header: frame_id ``g3t_chunk_<id>``, stamp = first frame's stamp.
"""
from __future__ import annotations

import array
import json
import re

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header, String

from g3t_ros.chunk import ChunkPrediction, ChunkValidationError
from g3t_ros.geometry.rotations import pose_from_tq, tq_from_pose
from g3t_ros.io.cameras import opencv_distortion
from g3t_ros.io.encodings import decode_image, encode_image
from g3t_ros.io.errors import ImageDecodeError

CHUNK_FRAME_PREFIX = "g3t_chunk_"
_CHUNK_FRAME_RE = re.compile(rf"^(.*){CHUNK_FRAME_PREFIX}(\d+)$")  # after the nodes' frame_prefix
NS_PER_S = 1_000_000_000
INFO_VERSION = 1

CHUNK_FIELDS = ("x", "y", "z", "confidence", "rgb")
CHUNK_PART_TYPES = {"points": PointCloud2, "poses": Path, "info": String}  # the three messages of a chunk
MAP_FIELDS = ("x", "y", "z", "rgb")


class MessageError(ValueError):
    """A message cannot be converted (wrong layout, missing fields, inconsistent sizes)."""


# ---------------------------------------------------------------- stamps and headers

def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> int nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    """int nanoseconds (>= 0) -> builtin_interfaces/Time."""
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def make_header(stamp_ns: int, frame_id: str):

    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def chunk_frame_id(chunk_id: int, frame_prefix: str = "") -> str:
    """``<frame_prefix>g3t_chunk_<id>`` (the frame_prefix parameter, e.g. "robot1/")."""
    return f"{frame_prefix}{CHUNK_FRAME_PREFIX}{int(chunk_id)}"


def chunk_id_of(frame_id: str) -> int:
    """Inverse of :func:`chunk_frame_id` (any frame prefix); raises MessageError for any other name."""
    match = _CHUNK_FRAME_RE.match(frame_id)
    if not match:
        raise MessageError(f"frame_id {frame_id!r} does not name a chunk ([prefix]{CHUNK_FRAME_PREFIX}<id>)")
    return int(match.group(2))


def _uint8_array(buffer: bytes | memoryview) -> array.array:
    return array.array("B", bytes(buffer))


# ---------------------------------------------------------------- images and sensors

def image_to_numpy(msg) -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) uint8 RGB or (H, W) float32 metres (depth encodings).

    Raises g3t_ros.io.errors.UnsupportedEncodingError / ImageDecodeError for bad input."""
    return decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data, bool(msg.is_bigendian))


def numpy_to_image(pixels: np.ndarray, encoding: str, stamp_ns: int, frame_id: str = ""):
    """(H, W, 3) uint8 RGB or (H, W) metres -> sensor_msgs/Image in ``encoding``."""
    data, step = encode_image(pixels, encoding)
    return Image(header=make_header(stamp_ns, frame_id), height=int(pixels.shape[0]),
                 width=int(pixels.shape[1]), encoding=encoding, is_bigendian=0, step=step,
                 data=_uint8_array(data))


def compressed_to_numpy(msg, depth: bool = False) -> np.ndarray:
    """sensor_msgs/CompressedImage (JPEG/PNG, decoded with cv2.imdecode) -> numpy.

    Colour: (H, W, 3) uint8 RGB.  ``depth=True``: a 16-bit PNG in millimetres (the
    compressedDepth convention without its 12-byte header is not supported) -> (H, W) float32
    metres, NaN where 0.
    """


    buf = np.frombuffer(msg.data, dtype=np.uint8)
    pixels = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR) if buf.size else None
    if pixels is None:
        raise ImageDecodeError(f"cannot decode compressed image of format {msg.format!r} ({buf.size} bytes)")
    if depth:
        if pixels.ndim != 2 or pixels.dtype != np.uint16:
            raise ImageDecodeError(f"compressed depth must be a 16-bit single-channel PNG, got {pixels.dtype} "
                                   f"{pixels.shape}")
        metres = pixels.astype(np.float32) / np.float32(1000.0)
        metres[pixels == 0] = np.nan
        return metres
    return np.ascontiguousarray(pixels[..., ::-1])


def numpy_to_compressed(rgb: np.ndarray, stamp_ns: int, frame_id: str = "", fmt: str = "jpeg"):
    """(H, W, 3) uint8 RGB -> sensor_msgs/CompressedImage (``fmt`` 'jpeg' or 'png')."""
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise MessageError(f"cv2.imencode failed for format {fmt!r}")
    return CompressedImage(header=make_header(stamp_ns, frame_id), format=fmt, data=_uint8_array(buf.tobytes()))


def camera_info_to_K(msg) -> np.ndarray:
    """sensor_msgs/CameraInfo -> (3, 3) float64 K; raises MessageError for an uncalibrated (zero) K."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0):
        raise MessageError(f"camera_info has no valid intrinsics (K = {K.ravel().tolist()})")
    return K


def camera_info_to_distortion(msg) -> np.ndarray | None:
    """sensor_msgs/CameraInfo -> OpenCV distortion or None (``io.cameras.opencv_distortion``);
    MessageError for a model or coefficient count it does not take."""
    try:
        return opencv_distortion(msg.d, msg.distortion_model)
    except ValueError as err:
        raise MessageError(f"camera_info: {err}") from None


def imu_to_accel(msg) -> np.ndarray:
    """sensor_msgs/Imu -> (3,) float64 linear acceleration (specific force, m/s^2, IMU axes)."""
    a = msg.linear_acceleration
    return np.array([a.x, a.y, a.z], dtype=np.float64)


# ---------------------------------------------------------------- poses and paths

def pose_msg(T: np.ndarray):
    """(4, 4) rigid pose -> geometry_msgs/Pose (rotation part must be orthonormal)."""
    t, q = tq_from_pose(T)
    return Pose(position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def pose_to_matrix(pose) -> np.ndarray:
    """geometry_msgs/Pose -> (4, 4) float64."""
    p, o = pose.position, pose.orientation
    return pose_from_tq(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))


def pose_stamped(T: np.ndarray, stamp_ns: int, frame_id: str):

    return PoseStamped(header=make_header(stamp_ns, frame_id), pose=pose_msg(T))


def rotation_stamped(R: np.ndarray, stamp_ns: int, frame_id: str):
    """(3, 3) rotation -> PoseStamped with zero position (``/g3t/camera_to_gravity``)."""
    T = np.eye(4)
    T[:3, :3] = R
    return pose_stamped(T, stamp_ns, frame_id)


def path_msg(stamps_ns: np.ndarray, T: np.ndarray, frame_id: str, header_stamp_ns: int | None = None):
    """(N,) stamps and (N, 4, 4) poses -> nav_msgs/Path; header stamp defaults to the first stamp."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    if header_stamp_ns is None:
        header_stamp_ns = int(stamps_ns[0]) if stamps_ns.size else 0
    return Path(header=make_header(header_stamp_ns, frame_id),
                poses=[pose_stamped(T_i, int(s), frame_id) for s, T_i in zip(stamps_ns, T)])


def occupancy_grid_msg(grid, frame_id: str, stamp_ns: int):
    """``g3t_ros.io.nav2_map.OccupancyGrid`` -> nav_msgs/OccupancyGrid: data row-major from the
    origin cell (row 0 = lowest y), -1 unknown, 0 free, 100 occupied; origin = the corner of cell
    (0, 0) at the floor's height (0 when unknown), rotated by the grid's yaw about z."""
    from nav_msgs.msg import MapMetaData, OccupancyGrid

    rows, cols = grid.cells.shape
    info = MapMetaData(map_load_time=ns_to_stamp(stamp_ns), resolution=float(grid.resolution), width=int(cols),
                       height=int(rows), origin=pose_msg(grid.T_map_grid(grid.floor_z or 0.0)))
    msg = OccupancyGrid(header=make_header(stamp_ns, frame_id), info=info)
    msg.data = array.array("b", np.ascontiguousarray(grid.cells, dtype=np.int8).tobytes())  # 30x faster than a list
    return msg


def path_to_arrays(msg) -> tuple[np.ndarray, np.ndarray]:
    """nav_msgs/Path -> ((N,) int64 stamps, (N, 4, 4) float64 poses)."""
    stamps = np.array([stamp_to_ns(p.header.stamp) for p in msg.poses], dtype=np.int64)
    T = np.array([pose_to_matrix(p.pose) for p in msg.poses]).reshape(-1, 4, 4)
    return stamps, T


# ---------------------------------------------------------------- point clouds

def _point_fields(names: tuple[str, ...]):

    return [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(names)]


def _cloud_dtype(names: tuple[str, ...]) -> np.dtype:
    return np.dtype({"names": list(names), "formats": ["<f4"] * len(names)})


def pack_rgb(colors: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 -> (...) float32 holding the bytes of uint32 r<<16 | g<<8 | b."""
    c = colors.astype(np.uint32)
    return ((c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]).view(np.float32)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(...) float32 packed colours -> (..., 3) uint8."""
    u = np.ascontiguousarray(packed, dtype=np.float32).view(np.uint32)
    return np.stack([(u >> 16) & 0xFF, (u >> 8) & 0xFF, u & 0xFF], axis=-1).astype(np.uint8)


def _cloud_msg(structured: np.ndarray, names: tuple[str, ...], stamp_ns: int, frame_id: str):

    height, width = structured.shape
    point_step = 4 * len(names)
    return PointCloud2(header=make_header(stamp_ns, frame_id), height=int(height), width=int(width),
                       fields=_point_fields(names), is_bigendian=False, point_step=point_step,
                       row_step=point_step * int(width), is_dense=False,
                       data=_uint8_array(np.ascontiguousarray(structured).tobytes()))


def cloud_to_structured(msg, names: tuple[str, ...]) -> np.ndarray:
    """PointCloud2 whose fields include ``names`` (float32 each) -> (height, width) structured array.

    Any field order, offsets and padding are accepted; raises MessageError for missing or
    non-float32 fields, big-endian data or a data size that does not match."""

    fields = {f.name: f for f in msg.fields}
    missing = [n for n in names if n not in fields]
    if missing:
        raise MessageError(f"PointCloud2 lacks field(s) {missing}; has {sorted(fields)}")
    bad = [n for n in names if fields[n].datatype != PointField.FLOAT32 or fields[n].count != 1]
    if bad:
        raise MessageError(f"PointCloud2 field(s) {bad} must be single FLOAT32")
    if msg.is_bigendian:
        raise MessageError("big-endian PointCloud2 is not supported")
    height, width, point_step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    offsets = sorted(int(fields[n].offset) for n in names)
    if offsets[0] < 0 or offsets[-1] + 4 > point_step:
        raise MessageError(f"PointCloud2 field offsets {offsets} do not fit in point_step {point_step}")
    if any(b - a < 4 for a, b in zip(offsets, offsets[1:])):
        raise MessageError(f"PointCloud2 fields {list(names)} overlap (offsets {offsets})")
    if row_step < point_step * width or len(msg.data) != row_step * height:
        raise MessageError(f"PointCloud2 data is {len(msg.data)} bytes, expected row_step {row_step} x height "
                           f"{height}"
                           f" with row_step >= point_step {point_step} x width {width}")
    dtype = np.dtype({"names": list(names), "formats": ["<f4"] * len(names),
                      "offsets": [int(fields[n].offset) for n in names], "itemsize": point_step})
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(height, row_step)[:, : point_step * width]
    return np.ascontiguousarray(rows).view(dtype).reshape(height, width)


def map_cloud_msg(xyz: np.ndarray, rgb: np.ndarray, stamp_ns: int, frame_id: str = "map"):
    """(M, 3) float32 points and (M, 3) uint8 colours -> unorganised PointCloud2 x, y, z, rgb."""
    cloud = np.empty((1, len(xyz)), _cloud_dtype(MAP_FIELDS))
    for axis, name in enumerate("xyz"):
        cloud[name][0] = xyz[:, axis]
    cloud["rgb"][0] = pack_rgb(rgb)
    return _cloud_msg(cloud, MAP_FIELDS, stamp_ns, frame_id)


def cloud_to_xyz_rgb(msg) -> tuple[np.ndarray, np.ndarray]:
    """PointCloud2 with x, y, z, rgb -> ((M, 3) float32, (M, 3) uint8), M = height*width."""
    cloud = cloud_to_structured(msg, MAP_FIELDS).reshape(-1)
    xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=-1)
    return xyz, unpack_rgb(cloud["rgb"])


def chunk_cloud_msg(pred: ChunkPrediction, stride: int = 1, frame_prefix: str = ""):
    """ChunkPrediction -> organised PointCloud2 (height N*h, width w) at every ``stride``-th pixel."""
    points = pred.points[:, ::stride, ::stride]
    n, h, w = points.shape[:3]
    cloud = np.empty((n, h, w), _cloud_dtype(CHUNK_FIELDS))
    for axis, name in enumerate("xyz"):
        cloud[name] = points[..., axis]
    cloud["confidence"] = pred.conf[:, ::stride, ::stride]
    cloud["rgb"] = pack_rgb(pred.colors[:, ::stride, ::stride])
    return _cloud_msg(cloud.reshape(n * h, w), CHUNK_FIELDS, int(pred.stamps[0]),
                      chunk_frame_id(pred.chunk_id, frame_prefix))


def chunk_poses_msg(pred: ChunkPrediction, frame_prefix: str = ""):
    """ChunkPrediction -> nav_msgs/Path of T_chunk_cam, header as the chunk cloud."""
    return path_msg(pred.stamps, pred.T_chunk_cam, chunk_frame_id(pred.chunk_id, frame_prefix), int(pred.stamps[0]))


def chunk_info_json(pred: ChunkPrediction, stride: int = 1) -> str:
    """The ``/g3t/chunk/info`` payload: a JSON object with

    version, chunk_id, kind ('sequential'|'loop'), frame ('gravity'|'camera'), metric (bool),
    stamps (N int ns), R_grav_cam (N row-major 3x3), intrinsics (N row-major 3x3 at the
    *transported* resolution), stride, size_hw (transported h, w), info (backend diagnostics).
    """
    K = np.array(pred.intrinsics, dtype=np.float64)
    K[:, :2, :] /= stride  # pixel centres at multiples of stride: u' = u / stride
    h, w = pred.points[:, ::stride, ::stride].shape[1:3]
    return json.dumps({
        "version": INFO_VERSION, "chunk_id": int(pred.chunk_id), "kind": pred.kind, "frame": pred.frame,
        "metric": bool(pred.metric), "stamps": [int(s) for s in pred.stamps],
        "R_grav_cam": np.asarray(pred.R_grav_cam, dtype=np.float64).reshape(-1, 9).tolist(),
        "intrinsics": K.reshape(-1, 9).tolist(), "stride": int(stride), "size_hw": [int(h), int(w)],
        "info": pred.info,
    }, default=_json_default)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def chunk_info_msg(pred: ChunkPrediction, stride: int = 1):

    return String(data=chunk_info_json(pred, stride))


def _info_matrices(info: dict, key: str, n: int, chunk_id: int) -> np.ndarray:
    """info[key] as (n, 3, 3) finite float64; MessageError otherwise."""
    try:
        M = np.asarray(info[key], dtype=np.float64).reshape(n, 3, 3)
    except (KeyError, TypeError, ValueError):
        raise MessageError(f"chunk {chunk_id}: info {key} must hold {n} row-major 3x3 matrices") from None
    if not np.all(np.isfinite(M)):
        raise MessageError(f"chunk {chunk_id}: info {key} holds NaN or inf")
    return M


def chunk_from_messages(points_msg, poses_msg, info_msg) -> ChunkPrediction:
    """The three chunk messages (same header) -> a validated ChunkPrediction (no depth).

    Raises MessageError when the messages do not belong together or do not fit the contract."""

    frame_id = points_msg.header.frame_id
    same_stamp = stamp_to_ns(poses_msg.header.stamp) == stamp_to_ns(points_msg.header.stamp)
    if poses_msg.header.frame_id != frame_id or not same_stamp:
        raise MessageError(f"chunk points ({frame_id}) and poses ({poses_msg.header.frame_id}) headers differ")
    chunk_id = chunk_id_of(frame_id)
    try:
        info = json.loads(info_msg.data)
    except json.JSONDecodeError as exc:
        raise MessageError(f"chunk info of {frame_id} is not JSON: {exc}") from None
    if info.get("chunk_id") != chunk_id:
        raise MessageError(f"chunk info is for chunk {info.get('chunk_id')}, points for {chunk_id}")
    try:
        stamps, T_chunk_cam = path_to_arrays(poses_msg)
    except ValueError as exc:  # scipy: zero-norm or NaN quaternion
        raise MessageError(f"chunk {chunk_id}: a pose has an invalid quaternion ({exc})") from None
    n = len(stamps)
    if n == 0 or not np.array_equal(stamps, np.asarray(info["stamps"], dtype=np.int64)):
        raise MessageError(f"chunk {chunk_id}: pose stamps do not match the info stamps")
    if np.any(np.diff(stamps) <= 0):
        raise MessageError(f"chunk {chunk_id}: frame stamps must increase, got {stamps.tolist()}")
    if points_msg.height * points_msg.width == 0:
        raise MessageError(f"chunk {chunk_id}: the cloud is empty ({points_msg.width}x{points_msg.height})")
    if points_msg.height % n:
        raise MessageError(f"chunk {chunk_id}: cloud height {points_msg.height} is not a multiple of {n} frames")
    h, w = points_msg.height // n, points_msg.width
    if "size_hw" in info and list(info["size_hw"]) != [h, w]:
        raise MessageError(f"chunk {chunk_id}: cloud frames are {w}x{h}, info size_hw says {info['size_hw']}")
    cloud = cloud_to_structured(points_msg, CHUNK_FIELDS).reshape(n, h, w)
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=-1)
    conf = np.ascontiguousarray(cloud["confidence"])
    if not np.all(np.isfinite(points[conf > 0])):
        raise MessageError(f"chunk {chunk_id}: points with confidence > 0 hold NaN or inf")
    try:
        return ChunkPrediction(
            chunk_id=chunk_id, kind=info["kind"], stamps=stamps, frame=info["frame"], points=points,
            conf=conf, colors=unpack_rgb(cloud["rgb"]), T_chunk_cam=T_chunk_cam,
            R_grav_cam=_info_matrices(info, "R_grav_cam", n, chunk_id),
            intrinsics=_info_matrices(info, "intrinsics", n, chunk_id),
            metric=bool(info["metric"]), info=dict(info.get("info", {})),
        ).validate()
    except (KeyError, ValueError, ChunkValidationError) as exc:
        raise MessageError(f"chunk {chunk_id}: {exc}") from None
