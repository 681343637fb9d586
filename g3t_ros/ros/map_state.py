"""The mapper node's map: one Mapper shared by the worker thread and the services behind a lock,
and, with ``state_dir`` set, its crash-safe state there (g3t_ros.mapping.durable: every chunk
journaled on arrival, a snapshot every ``snapshot_every`` mapped chunks, atomic writes).

Stamps are int nanoseconds (source image stamps).  A state file that cannot be written is passed
to ``report_write_error(text)`` and the node goes on (that chunk or snapshot is not kept).
"""
from __future__ import annotations

import pathlib
import threading
import time
from typing import Callable

import numpy as np

from g3t_ros.allocator import release_free_heap
from g3t_ros.chunk import ChunkPrediction
from g3t_ros.io.nav2_map import OccupancyGrid
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.durable import DurableState
from g3t_ros.mapping.grid import GridConfig
from g3t_ros.mapping.mapper import ChunkReport, Mapper, MapperConfig


class MapState:
    def __init__(self, config: MapperConfig, state_dir: str, resume: bool, snapshot_every: int,
                 report_write_error: Callable[[str], None]):
        self._report_write_error = report_write_error
        self._lock = threading.Lock()  # the mapper and the durable state's snapshots of it
        self.durable: DurableState | None = None
        if state_dir:
            self.durable = DurableState(state_dir, snapshot_every)
            if not resume:
                self.durable.clear()
            self.mapper = self.durable.recover(config)
        else:
            self.mapper = Mapper(config)
        stamps = self.mapper.store.stamps()
        self.newest_stamp = int(stamps.max()) if stamps.size else 0  # of the mapped chunks (0: none)
        self.stats = dict(self.mapper.stats)  # the mapper's, after its newest change
        self.chunk_seconds = {"chunk_seconds_last": 0.0, "chunk_seconds_max": 0.0}  # wall time of ``add``

    def redelivered(self, chunk_id: int) -> bool:
        """The chunk is already held (journaled or in the snapshot restored at start-up)."""
        return self.durable is not None and self.durable.seen(chunk_id)

    def journal(self, pred: ChunkPrediction) -> int:
        """Journal a received chunk; its journal number (0: no state_dir, or the write failed)."""
        if self.durable is None:
            return 0
        try:
            return self.durable.record(pred)
        except OSError as exc:
            self._report_write_error(f"chunk {pred.chunk_id} not journaled: {exc}")
            return 0

    def discard(self, pred: ChunkPrediction, seq: int) -> None:
        """Forget a journaled chunk that is dropped unmapped."""
        if seq:
            self.durable.discard(seq, pred.chunk_id)

    def add(self, pred: ChunkPrediction, seq: int) -> ChunkReport:
        """Map a chunk (journal number ``seq``, 0: none), then snapshot when one is due."""
        started = time.perf_counter()
        with self._lock:
            report = self.mapper.add_chunk(pred)
            if report.accepted:
                self.newest_stamp = max(self.newest_stamp, int(pred.stamps.max()))
            self.stats = dict(self.mapper.stats)
            seconds = round(time.perf_counter() - started, 4)
            if seq:
                self._snapshot(seq)
        release_free_heap()  # a chunk's map-sized temporaries go back to the kernel, not into RSS
        self.chunk_seconds = {"chunk_seconds_last": seconds,
                              "chunk_seconds_max": max(seconds, self.chunk_seconds["chunk_seconds_max"])}
        return report

    def add_places(self, places: list) -> None:
        """Keep keyframes' places with the map (``Mapper.add_places``)."""
        if places:
            with self._lock:
                self.mapper.add_places(places)

    def trajectory(self) -> Trajectory:
        with self._lock:
            return self.mapper.trajectory()

    def map_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return self.mapper.map_cloud()

    def grid(self) -> OccupancyGrid:
        """The occupancy grid placed by the current chunk poses (cached parts reused)."""
        with self._lock:
            return self.mapper.grid()

    def set_grid_config(self, grid: GridConfig) -> None:
        """New grid parameters (the grid is then built afresh at the next ``grid()``)."""
        with self._lock:
            self.mapper.set_grid_config(grid)

    def save(self, out: pathlib.Path) -> int:
        """Final batch optimisation, then map.ply, trajectory.txt, chunks.json and the mapper state
        (``state/``) written to ``out``; the number of poses saved.  Raises OSError, RuntimeError or
        ValueError when it cannot."""
        with self._lock:
            self.mapper.optimize()
            self.mapper.export(out)
            self.mapper.save(out / "state")
            self.stats = dict(self.mapper.stats)
            return len(self.mapper.store.stamps())

    def reset(self) -> None:
        """An empty map, and an empty state_dir."""
        with self._lock:
            self.mapper.reset()
            if self.durable is not None:
                self.durable.clear()
            self.newest_stamp = 0
            self.stats = dict(self.mapper.stats)

    def _snapshot(self, seq: int) -> None:
        """Called with the lock held once journal entry ``seq`` is mapped."""
        try:
            self.durable.handled(self.mapper, seq)
        except OSError as exc:
            self._report_write_error(f"mapper snapshot not written: {exc}")
