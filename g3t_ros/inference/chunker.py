"""Sequential chunking of keyframes: chunks of ``size`` keyframes overlapping by ``overlap``.

Chunk i covers keyframes [i * step, i * step + size) with step = size - overlap, so adjacent
chunks share ``overlap`` frames (matched by stamp downstream).
"""
from __future__ import annotations

from typing import Generic, TypeVar

T = TypeVar("T")


class Chunker(Generic[T]):
    """Buffers keyframes and releases complete chunks (lists of keyframes)."""

    def __init__(self, size: int = 25, overlap: int = 7):
        if size < 2:
            raise ValueError(f"chunk_size must be >= 2, got {size}")
        if not 0 <= overlap < size:
            raise ValueError(f"overlap must be in [0, chunk_size), got {overlap} for chunk_size {size}")
        self.size = size
        self.overlap = overlap
        self._buffer: list[T] = []
        self._fresh = 0  # keyframes in the buffer not yet part of any released chunk

    def __len__(self) -> int:
        """Keyframes buffered (at most ``size``)."""
        return len(self._buffer)

    @property
    def step(self) -> int:
        return self.size - self.overlap

    def push(self, keyframe: T) -> list[T] | None:
        """Add a keyframe; return a complete chunk when one fills up."""
        self._buffer.append(keyframe)
        self._fresh += 1
        if len(self._buffer) < self.size:
            return None
        chunk = list(self._buffer)
        self._buffer = self._buffer[self.step:] if self.overlap else []
        self._fresh = 0
        return chunk

    def flush(self) -> list[T] | None:
        """Release the last partial chunk if it holds keyframes no chunk has covered yet."""
        if self._fresh == 0 or len(self._buffer) < 2:
            return None
        chunk = list(self._buffer)
        self._buffer, self._fresh = [], 0
        return chunk

    def restart(self, keyframes: list[T], covered: bool = False) -> None:
        """Start the next chunk with ``keyframes``: after a cut (no overlap with anything), or with
        ``covered`` the overlap of an already released chunk (as right after ``push`` released it)."""
        self._buffer = list(keyframes)
        self._fresh = 0 if covered else len(self._buffer)

    @property
    def buffered(self) -> list[T]:
        """The keyframes the next chunk starts with."""
        return list(self._buffer)

    def reset(self) -> None:
        self._buffer, self._fresh = [], 0
