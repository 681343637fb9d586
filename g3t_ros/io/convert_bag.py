"""``g3t convert-bag IN OUT``: a ROS 1 bag with bz2 chunks (the official TUM bags) rewritten once,
uncompressed or lz4 (as ``rosbag decompress``) or as a ROS 2 bag, so that it plays without
decompressing bz2 on the way.

The input's chunks are decompressed on all usable cores (``g3t_ros.io.readahead``) while this
thread writes the messages with rosbags' writers, in bag-time order, each at its bag time.  ROS 1
output keeps every message's bytes and connection (type, definition, md5sum, callerid,
latching).  ROS 2 output holds the CDR of each message (rosbags' byte-wise ``ros1_to_cdr``, which
drops the ROS 1 header ``seq``), ``tf/tfMessage`` as ``tf2_msgs/msg/TFMessage``, sqlite3 or MCAP
storage, zstd per message; a topic whose type differs between ROS 1 and ROS 2 beyond the header
(e.g. visualization_msgs/Marker) or is unknown to ROS 2 is left out and reported.

Compression by format: ros1 none|lz4 (bz2 is what this undoes), ros2 none|zstd.
"""
from __future__ import annotations

import pathlib
import shutil
import time
from dataclasses import dataclass, field

from g3t_ros.io import readahead
from g3t_ros.io.bag_layout import ROS1, ROS2, STORAGES, TF_TYPES, typestore
from g3t_ros.io.errors import BagReadError, BagWriteError

COMPRESSIONS = {ROS1: ("none", "lz4"), ROS2: ("none", "zstd")}
MB = 1e6


@dataclass
class ConvertStats:
    """One conversion: what was written and how fast the input was decompressed."""

    messages: int = 0
    message_bytes: int = 0  # of the messages as read (ROS 1 serialisation)
    seconds: float = 0.0  # wall time from opening the input to the closed output
    workers: int = 0  # decompression threads (the usable cores)
    decompressed: readahead.ReadAheadStats = field(default_factory=readahead.ReadAheadStats)  # input chunks
    skipped_topics: dict[str, str] = field(default_factory=dict)  # topic -> reason (ROS 2 output)

    @property
    def floor_seconds(self) -> float:
        """The decompression's CPU time spread over every worker: the time no conversion beats."""
        return self.decompressed.cpu_seconds / self.workers

    def summary(self, out: pathlib.Path) -> str:
        d = self.decompressed
        text = f"{out}: {self.messages} messages ({self.message_bytes / MB:.1f} MB) in {self.seconds:.2f} s"
        if d.chunks == 0:
            text += "; the input had no compressed chunks"
        else:
            text += (f"; {d.chunks} compressed chunks, {d.compressed_bytes / MB:.1f} MB -> "
                     f"{d.payload_bytes / MB:.1f} MB of payload, {d.payload_bytes / MB / self.seconds:.1f} MB/s; "
                     f"decompression {d.cpu_seconds:.2f} "
                     f"CPU-s on {self.workers} threads (one core {d.payload_bytes / MB / d.cpu_seconds:.1f} MB/s): "
                     f"{self.seconds / self.floor_seconds:.2f}x its floor of {self.floor_seconds:.2f} s")
        return text + "".join(f"\n  left out {t}: {why}" for t, why in self.skipped_topics.items())


def check_options(out: pathlib.Path, fmt: str, compression: str, storage: str) -> None:
    """Raise ValueError for an output the format cannot hold (one line saying what would)."""
    if fmt not in COMPRESSIONS:
        raise ValueError(f"format must be {ROS1} or {ROS2}, got {fmt!r}")
    if compression not in COMPRESSIONS[fmt]:
        holders = [f for f, allowed in COMPRESSIONS.items() if compression in allowed]
        hint = f" ({compression} needs --format {holders[0]})" if holders else ""
        raise ValueError(f"a {fmt} bag holds {' or '.join(COMPRESSIONS[fmt])} compression, not {compression}{hint}")
    if storage not in STORAGES:
        raise ValueError(f"ROS 2 storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    if fmt == ROS1 and out.suffix != ".bag":
        raise ValueError(f"a ros1 output must end in .bag: {out}")
    if fmt == ROS2 and out.suffix == ".bag":
        raise ValueError(f"a ros2 output is a folder; drop the .bag suffix: {out}")


def convert_bag(src: str | pathlib.Path, out: str | pathlib.Path, *, fmt: str = ROS1, compression: str = "none",
                storage: str = "sqlite3") -> ConvertStats:
    """Convert the ROS 1 bag ``src`` to ``out`` (see the module docstring); a failed conversion
    leaves no output.  Raises InputError (bad input, existing output) or ValueError (options)."""
    from g3t_ros.io.bag_selection import BagSelection

    src, out = pathlib.Path(src), pathlib.Path(out)
    check_options(out, fmt, compression, storage)
    if src.suffix != ".bag":
        raise BagReadError(f"{src}: convert-bag reads ROS 1 bags (.bag files)")
    if out.exists():
        raise BagWriteError(f"{out} exists already, not overwriting")
    started = time.monotonic()
    selection = BagSelection(src)
    stats, writer = ConvertStats(workers=readahead.usable_cores()), None
    try:
        writer = (_Ros1Out(out, compression) if fmt == ROS1
                  else _Ros2Out(out, compression, storage, stats.skipped_topics))
        for conn, bag_ns, raw in selection.messages(stats=stats.decompressed):
            if writer.write(conn, bag_ns, raw):
                stats.messages += 1
                stats.message_bytes += len(raw)
        writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        selection.close()
    stats.seconds = time.monotonic() - started
    return stats


class _Ros1Out:
    """ROS 1 output: every connection as in the input, the message bytes as they are."""

    def __init__(self, out: pathlib.Path, compression: str) -> None:
        from rosbags.rosbag1 import Writer

        self.path, self.writer, self.connections = out, Writer(out), {}
        if compression == "lz4":
            self.writer.set_compression(Writer.CompressionFormat.LZ4)
        self.writer.open()

    def write(self, conn, bag_ns: int, raw) -> bool:
        if conn.id not in self.connections:
            self.connections[conn.id] = self.writer.add_connection(
                conn.topic, conn.msgtype, msgdef=conn.msgdef.data, md5sum=conn.digest,
                callerid=conn.ext.callerid, latching=conn.ext.latching)
        self.writer.write(self.connections[conn.id], bag_ns, raw)
        return True

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        if self.writer.bio is not None:
            self.writer.bio.close()
        self.path.unlink(missing_ok=True)


class _Ros2Out:
    """ROS 2 output: CDR of each message; a topic that does not convert is left out (``skipped``)."""

    def __init__(self, out: pathlib.Path, compression: str, storage: str, skipped: dict[str, str]) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self.path, self.store, self.skipped, self.connections = out, typestore(ROS2), skipped, {}
        self.writer = Writer(out, version=9,
                             storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
        if compression == "zstd":
            self.writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        self.writer.open()

    def write(self, conn, bag_ns: int, raw) -> bool:
        """Whether the message was written (not on a left-out topic)."""
        from rosbags.serde import SerdeError

        if conn.topic in self.skipped:
            return False
        if conn.msgtype not in self.store.fielddefs:
            self.skipped[conn.topic] = f"type {conn.msgtype} is unknown to ROS 2"
            return False
        try:
            cdr = self.store.ros1_to_cdr(raw, conn.msgtype)
        except SerdeError as err:
            if conn.topic in self.connections:  # converted before: this message is damaged
                raise BagReadError(f"message on {conn.topic} at {bag_ns} ns does not convert to CDR ({err})") from None
            self.skipped[conn.topic] = f"type {conn.msgtype} differs between ROS 1 and ROS 2 ({err})"
            return False
        if conn.topic not in self.connections:
            msgtype = TF_TYPES[ROS2] if conn.msgtype == TF_TYPES[ROS1] else conn.msgtype
            self.connections[conn.topic] = self.writer.add_connection(conn.topic, msgtype, typestore=self.store)
        self.writer.write(self.connections[conn.topic], bag_ns, cdr)
        return True

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.abort()
        shutil.rmtree(self.path, ignore_errors=True)
