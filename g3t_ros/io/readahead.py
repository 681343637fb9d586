"""Chunk read-ahead for ROS 1 bags: compressed chunks decompressed on a thread pool ahead of a
rosbags ``messages()`` pass.

rosbags' ROS 1 reader walks its index (the selected connections' entries merged by time) and
decompresses a chunk, on the calling thread, each time the walk enters it: 25-35 MB/s of bz2
payload on one core of the project's machine.  ``messages(reader, ...)`` works out from the same index which chunks that
walk will enter, in which order, and has ``workers`` threads read and decompress them (bz2 and
lz4 release the GIL), at most ``CHUNKS_AHEAD_PER_WORKER * workers`` chunks ahead.  For the
duration of the pass the reader's chunk table hands rosbags each chunk already decompressed;
messages, their order and the errors of damaged data stay rosbags' own (a chunk that does not
decompress raises rosbags' ReaderError naming its byte offset).  ROS 2 bags and bags without
compressed chunks are read as they are.
"""
from __future__ import annotations

import concurrent.futures
import heapq
import os
import time
from collections import deque
from collections.abc import Collection, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

# chunks in flight or decompressed but not yet read, per worker (rosbags' writer closes a chunk
# past 1 MiB: one 640x480 colour + depth pair, about 2 MB, in a TUM-layout bag)
CHUNKS_AHEAD_PER_WORKER = 4


@dataclass
class ReadAheadStats:
    """What the workers decompressed for a pass (chunks the pass used)."""

    chunks: int = 0
    compressed_bytes: int = 0
    payload_bytes: int = 0  # decompressed
    cpu_seconds: float = 0.0  # the workers' thread CPU time spent decompressing


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask)."""
    return len(os.sched_getaffinity(0))


def messages(reader, connections: Collection = (), start: int | None = None, stop: int | None = None, *,
             workers: int | None = None, stats: ReadAheadStats | None = None) -> Iterator[tuple]:
    """``reader.messages(connections, start, stop)`` of an open ``rosbags.highlevel.AnyReader``,
    with the compressed chunks of its ROS 1 bags decompressed ahead on ``workers`` threads
    (default: ``usable_cores()``; 0 = no read-ahead).  Stamps in ns.  ``stats`` (when given)
    accumulates what the workers decompressed."""
    from rosbags.rosbag1 import Reader as Reader1

    workers = usable_cores() if workers is None else workers
    bags = [bag for bag in reader.readers if isinstance(bag, Reader1) and _has_compressed_chunks(bag)]
    if workers <= 0 or not bags:
        yield from reader.messages(connections, start, stop)
        return
    with concurrent.futures.ThreadPoolExecutor(workers,
                                               thread_name_prefix="g3t_bag_chunks") as pool, ExitStack() as stack:
        for bag in bags:
            # the connections AnyReader hands this bag's reader, in the same order
            own = [c for c in connections if c.owner is bag] if connections else bag.connections
            if own:
                stack.enter_context(_prefetched(bag, _chunk_visits(bag, own, start, stop), pool,
                                                CHUNKS_AHEAD_PER_WORKER * workers, stats or ReadAheadStats()))
        yield from reader.messages(connections, start, stop)


def _has_compressed_chunks(bag) -> bool:
    from rosbags.rosbag1.reader import decompressors

    return any(chunk.decompressor is not decompressors["none"] for chunk in bag.chunks.values())


def _chunk_visits(bag, connections, start: int | None, stop: int | None) -> list[int]:
    """Positions of the chunks ``bag.messages(connections, start, stop)`` decompresses, in order
    (it reads a chunk again when its walk comes back to it, and not when it is already loaded)."""
    visits, current = [], bag.current_chunk[0]
    for entry in heapq.merge(*(bag.indexes[c.id] for c in connections)):
        if start is not None and entry.time < start:
            continue
        if stop is not None and entry.time >= stop:
            break
        if entry.chunk_pos != current:
            visits.append(entry.chunk_pos)
            current = entry.chunk_pos
    return visits


@contextmanager
def _prefetched(bag, visits: list[int], pool, ahead: int, stats: ReadAheadStats):
    """While open, ``bag.chunks`` serves the chunks of ``visits`` decompressed by ``pool``."""
    from rosbags.rosbag1.reader import Chunk, ReaderError

    original, plan, pending = bag.chunks, iter(visits), deque()
    fd = os.open(bag.path, os.O_RDONLY)  # the workers' own descriptor: rosbags seeks its file meanwhile

    def submit_next() -> None:
        pos = next(plan, None)
        if pos is not None:
            pending.append((pos, pool.submit(_read_chunk, fd, pos, original[pos], ReaderError)))

    def serve(pos: int):
        def decompressed(_: bytes) -> bytes:  # rosbags passes the 0 bytes it read at datapos
            planned, future = pending.popleft()
            submit_next()
            if planned != pos:
                raise ReaderError(f"chunk read-ahead out of step: rosbags entered the chunk at byte {pos}, "
                                  f"the index walk says byte {planned}")
            data, compressed_bytes, cpu_seconds = future.result()
            stats.chunks += 1
            stats.compressed_bytes += compressed_bytes
            stats.payload_bytes += len(data)
            stats.cpu_seconds += cpu_seconds
            return data
        return decompressed

    for _ in range(ahead):
        submit_next()
    bag.chunks = {pos: Chunk(0, chunk.datapos, serve(pos)) for pos, chunk in original.items()}
    try:
        yield
    finally:
        bag.chunks = original
        for _, future in pending:
            future.cancel()
        concurrent.futures.wait([future for _, future in pending])  # a running one: one chunk's time
        os.close(fd)


def _read_chunk(fd: int, pos: int, chunk, error: type[Exception]) -> tuple[bytes, int, float]:
    """(decompressed data, compressed size, CPU seconds) of the chunk record at byte ``pos``;
    damaged data raises ``error``."""
    data = os.pread(fd, chunk.datasize, chunk.datapos)
    if len(data) != chunk.datasize:
        raise error(f"chunk at byte {pos}: got only {len(data)} of its {chunk.datasize} bytes")
    started = time.thread_time()
    try:
        return chunk.decompressor(data), len(data), time.thread_time() - started
    except (OSError, EOFError, ValueError, RuntimeError) as err:  # bz2: OSError/ValueError, lz4: RuntimeError
        raise error(f"chunk at byte {pos} does not decompress: {err}") from None
