"""The mapper node's input: the three messages of a chunk matched into one (free of ROS types).

``/g3t/chunk/points``, ``/g3t/chunk/poses`` and ``/g3t/chunk/info`` arrive in any order; their
shared header (frame_id ``g3t_chunk_<id>``, stamp = first frame's stamp; for info the JSON's
chunk_id and stamps[0]) keys them.  A message whose key cannot be read is ``parts_discarded``;
parts still incomplete ``timeout_s`` (wall clock) after the first arrived are
``parts_timed_out``.  Not locked: the node calls it with its lock held.
"""
from __future__ import annotations

import json
import time
from typing import Any, Callable

from g3t_ros.ros.convert import MessageError, chunk_id_of, stamp_to_ns
from g3t_ros.ros.counters import MapperCounter

PARTS = ("points", "poses", "info")
ChunkKey = tuple[int, int]  # (chunk id, first stamp in ns)


def chunk_key(part: str, msg) -> ChunkKey:
    """The key of one part; MessageError, ValueError, KeyError, IndexError or TypeError if unreadable."""
    if part == "info":
        info = json.loads(msg.data)
        return int(info["chunk_id"]), int(info["stamps"][0])
    return chunk_id_of(msg.header.frame_id), stamp_to_ns(msg.header.stamp)


class ChunkParts:
    def __init__(self, report: Callable[[MapperCounter, str], object], timeout_s: float,
                 clock: Callable[[], float] = time.monotonic):
        self._report, self._timeout_s, self._clock = report, timeout_s, clock
        self._waiting: dict[ChunkKey, dict[str, Any]] = {}  # part -> message
        self._arrived: dict[ChunkKey, float] = {}  # clock() of each key's first part

    def __len__(self) -> int:
        """Chunks with some parts waiting for the others."""
        return len(self._waiting)

    def add(self, part: str, msg) -> tuple[ChunkKey, dict[str, Any]] | None:
        """Take one part; (key, {part: message}) once the chunk's three parts are here."""
        try:
            key = chunk_key(part, msg)
        except (MessageError, ValueError, KeyError, IndexError, TypeError) as exc:
            self._report(MapperCounter.PARTS_DISCARDED, f"chunk {part} message discarded: {exc}")
            return None
        parts = self._waiting.setdefault(key, {})
        self._arrived.setdefault(key, self._clock())
        parts[part] = msg
        if len(parts) < len(PARTS):
            return None
        del self._waiting[key], self._arrived[key]
        return key, parts

    def expire(self) -> None:
        """Discard the parts that waited longer than ``timeout_s``."""
        now = self._clock()
        for key in [k for k, arrived in self._arrived.items() if now - arrived > self._timeout_s]:
            parts = sorted(self._waiting.pop(key))
            del self._arrived[key]
            self._report(MapperCounter.PARTS_TIMED_OUT, f"chunk {key[0]}: only {', '.join(parts)} arrived "
                                                        f"within {self._timeout_s} s; discarded")

    def clear(self) -> int:
        """Forget every incomplete chunk; how many parts were waiting."""
        parts = sum(len(p) for p in self._waiting.values())
        self._waiting.clear()
        self._arrived.clear()
        return parts
