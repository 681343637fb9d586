"""``g3t/places``: one keyframe's place as a sensor_msgs/PointCloud2 (std types only).

Layout (little-endian, unorganised: height 1, width = keypoints M, point_step 48, row_step 48 M):

| field | offset | datatype | count |
| --- | --- | --- | --- |
| x, y, z | 0, 4, 8 | FLOAT32 | 1 each: the keypoint's point in the chunk's gravity frame (metres for metric backends) |
| descriptor | 12 | UINT8 | 32: its ORB descriptor |
| word0, word1 | 44, 46 | UINT16 | 1 each: its retrieval words (``g3t_ros.places.words``) |

header.stamp = the keyframe's source stamp; header.frame_id = ``<frame_prefix>g3t_chunk_<id>``, the
chunk whose gravity frame holds the points (the chunk topics' frame).  A message that does not fit
(missing or mistyped fields, a size that does not match, a frame that names no chunk, non-finite
points, words that are not the descriptors' words) raises ``MessageError``.
"""
from __future__ import annotations

import array

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from g3t_ros.places.place import Place, PlaceError
from g3t_ros.ros.convert import MessageError, chunk_frame_id, chunk_id_of, make_header, stamp_to_ns

PLACE_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("descriptor", "u1", (32,)),
                        ("word0", "<u2"), ("word1", "<u2")])
_FIELDS = [("x", 0, PointField.FLOAT32, 1), ("y", 4, PointField.FLOAT32, 1), ("z", 8, PointField.FLOAT32, 1),
           ("descriptor", 12, PointField.UINT8, 32), ("word0", 44, PointField.UINT16, 1),
           ("word1", 46, PointField.UINT16, 1)]


def place_msg(place: Place, frame_prefix: str = "") -> PointCloud2:
    """A Place -> its PointCloud2 (see the module docstring)."""
    cloud = np.empty(place.count, PLACE_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = place.xyz_chunk[:, 0], place.xyz_chunk[:, 1], place.xyz_chunk[:, 2]
    cloud["descriptor"] = place.desc
    cloud["word0"], cloud["word1"] = place.words[:, 0], place.words[:, 1]
    msg = PointCloud2(header=make_header(place.stamp_ns, chunk_frame_id(place.chunk_id, frame_prefix)), height=1,
                      width=place.count, is_bigendian=False, point_step=PLACE_DTYPE.itemsize,
                      row_step=PLACE_DTYPE.itemsize * place.count, is_dense=True,
                      fields=[PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in _FIELDS])
    msg.data = array.array("B", cloud.tobytes())  # rclpy takes an array.array without a per-byte check
    return msg


def place_from_msg(msg) -> Place:
    """A ``g3t/places`` PointCloud2 -> a validated Place; MessageError when it does not fit."""
    fields = {(f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields}
    missing = [name for name, *spec in _FIELDS if (name, *spec) not in fields]
    if missing:
        raise MessageError(f"places message lacks field(s) {missing} at the g3t/places layout; has "
                           f"{sorted(f.name for f in msg.fields)}")
    if msg.is_bigendian or int(msg.point_step) != PLACE_DTYPE.itemsize or int(msg.height) != 1:
        raise MessageError(f"places message must be little-endian, height 1, point_step {PLACE_DTYPE.itemsize}; "
                           f"got big-endian {bool(msg.is_bigendian)}, height {msg.height}, point_step {msg.point_step}")
    n = int(msg.width)
    if len(msg.data) != n * PLACE_DTYPE.itemsize:
        raise MessageError(f"places message holds {len(msg.data)} bytes, {n} keypoints need {n * PLACE_DTYPE.itemsize}")
    cloud = np.frombuffer(bytes(msg.data), dtype=PLACE_DTYPE)
    xyz = np.ascontiguousarray(np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1))
    words = np.ascontiguousarray(np.stack([cloud["word0"], cloud["word1"]], axis=1))
    try:
        return Place(stamp_to_ns(msg.header.stamp), chunk_id_of(msg.header.frame_id), xyz,
                     np.ascontiguousarray(cloud["descriptor"]), words).validate()
    except PlaceError as err:
        raise MessageError(str(err)) from None
