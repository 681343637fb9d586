"""The part of a bag to play or convert: its topics, a start offset and a duration.

``BagSelection(path, topics=..., start_s=..., duration_s=...)`` opens the bag and checks the
selection (unknown topics, a start past the end) before anything else runs; ``messages()`` is one
pass over the selected raw messages in bag-time order, as often as it is called (``--loop``),
with ROS 1 chunks decompressed ahead on a thread pool (``g3t_ros.io.readahead``).
"""
from __future__ import annotations

import contextlib
import pathlib
from collections.abc import Collection, Iterator

from g3t_ros.io import readahead
from g3t_ros.io.bags import _describe, _read_errors, bag_format, open_reader
from g3t_ros.io.errors import BagReadError, MissingTopicsError


class BagSelection:
    """An open bag and what to read of it.

    topics: topic names (None = all); start_s: seconds after the bag's first message (>= 0,
    before its last); duration_s: seconds of bag from there (None = to the end); workers:
    decompression threads (None = the usable cores, 0 = decompress on the reading thread).
    Raises SourceNotFoundError / BagReadError / MissingTopicsError for a bad bag or topic and
    ValueError for a bad start or duration.  ``requested_topics`` keeps ``topics`` as given.
    """

    def __init__(self, path: str | pathlib.Path, *, topics: list[str] | None = None, start_s: float = 0.0,
                 duration_s: float | None = None, workers: int | None = None) -> None:
        self.path = pathlib.Path(path)
        self.fmt = bag_format(self.path)
        self.workers = workers
        self.requested_topics = topics
        self.reader = open_reader(self.path)
        try:
            self.connections = self._select(topics)
            self.start_ns, self.stop_ns = self._range(start_s, duration_s)
        except BaseException:
            self.reader.close()
            raise

    def _select(self, topics: list[str] | None) -> list:
        have = sorted({c.topic for c in self.reader.connections})
        unknown = [t for t in topics or () if t not in have]
        if unknown:
            raise MissingTopicsError(f"{self.path}: no topic {', '.join(unknown)}; "
                                     f"the bag has: {', '.join(have) or 'none'}")
        return [c for c in self.reader.connections if topics is None or c.topic in topics]

    def _range(self, start_s: float, duration_s: float | None) -> tuple[int, int | None]:
        if self.reader.message_count == 0:
            raise BagReadError(f"{self.path}: the bag holds no messages")
        if not 0 <= start_s < self.bag_seconds:
            raise ValueError(f"start {start_s:g} s is outside the bag, which holds {self.bag_seconds:.3f} s")
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {duration_s:g}")
        start_ns = self.reader.start_time + round(start_s * 1e9)
        return start_ns, None if duration_s is None else start_ns + round(duration_s * 1e9)

    @property
    def bag_seconds(self) -> float:
        """From the bag's first to its last message (the whole bag, not the selection)."""
        return (self.reader.end_time - self.reader.start_time) * 1e-9

    @property
    def seconds(self) -> float:
        """Seconds of bag the selection spans (start to stop or the bag's end)."""
        end = self.reader.end_time if self.stop_ns is None else min(self.stop_ns, self.reader.end_time)
        return (end - self.start_ns) * 1e-9

    def messages(self, topics: Collection[str] | None = None,
                 stats: readahead.ReadAheadStats | None = None) -> Iterator[tuple]:
        """(connection, bag time ns, raw bytes) of the selection (only ``topics`` of it, when
        given) in bag-time order; damage found on the way raises BagReadError.  ``stats``: see
        ``readahead.messages``."""
        connections = [c for c in self.connections if topics is None or c.topic in topics]
        if not connections:  # (rosbags reads every connection when given none)
            return
        count = 0
        try:
            with contextlib.closing(readahead.messages(self.reader, connections, self.start_ns, self.stop_ns,
                                                       workers=self.workers, stats=stats)) as messages:
                for message in messages:
                    yield message
                    count += 1
        except _read_errors() as err:
            raise BagReadError(f"{self.path}: bag unreadable after {count} messages ({_describe(err)})") from None

    def close(self) -> None:
        if self.reader.stack is not None:
            self.reader.close()
