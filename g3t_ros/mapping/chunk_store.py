"""The chunk store: what the mapper keeps of every accepted chunk, indexed by source stamp.

Every chunk keeps its stamps, camera poses (chunk frame) and gravity rotations for good (the
trajectory needs them; about 200 bytes a frame).  Its *alignment data* are the pointmaps and
confidences subsampled on a fixed pixel grid (every ``align_stride``-th row and column, the same
grid in every chunk, so pixels still correspond): what later chunks align to, the next
sequential chunk to the newest chunk's last frames, a loop chunk to the old chunks holding the
frames around its old end.

Memory budget (``max_bytes`` > 0; the keyframe archive's scheme, see ``KeyframeArchive``):
whenever the alignment data exceed it, the *old* chunks (every chunk older than the newest
``keep_recent`` sequential ones, which stay at full fidelity) are thinned one level further,
all alike, so that every place stays alignable as long as possible:

* level 1: a frame held by several chunks keeps its pointmap only in its preferred holder (the
  newest sequential chunk holding it, where the trajectory takes its pose from; loop chunks,
  whose frames all lie in sequential chunks, so lose theirs);
* level k >= 2: a thinning factor 2^(k-1), spent first on the pixel grid (every 2nd, 4th, ...
  grid row and column, as long as a frame keeps at least ``min_frame_points`` pixels, so that
  one frame alone can still carry an alignment), the rest on frames: only frames whose rank
  among all stored stamps (about their keyframe index) is a multiple of what remains keep their
  pointmap (like the archive's spacing: old places stay covered evenly).

A chunk is thinned once per level; memory stays bounded by about ``max_bytes`` unless the
recent chunks alone exceed it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from g3t_ros.chunk import ChunkPrediction


@dataclass
class StoredChunk:
    """One accepted chunk.  Arrays are in its chunk frame, see ``g3t_ros.chunk``.

    ``points`` / ``conf`` hold the alignment data of the frames ``kept`` (indices into
    ``stamps``) on every ``grid``-th pixel of the align grid; ``level`` is the store's thinning
    level the chunk was last thinned to (0: as predicted)."""

    chunk_id: int
    kind: str
    frame: str
    metric: bool
    stamps: np.ndarray          # (N,) int64 ns
    T_chunk_cam: np.ndarray     # (N, 4, 4)
    R_grav_cam: np.ndarray      # (N, 3, 3)
    points: np.ndarray          # (M, h, w, 3) float32, strided pointmaps of the kept frames
    conf: np.ndarray            # (M, h, w) float32
    info: dict = field(default_factory=dict)
    kept: np.ndarray | None = None  # (M,) int64, indices into stamps; None = every frame
    grid: int = 1
    level: int = 0

    def __post_init__(self) -> None:
        if self.kept is None:
            self.kept = np.arange(len(self.stamps), dtype=np.int64)

    @classmethod
    def from_prediction(cls, pred: ChunkPrediction, stride: int) -> "StoredChunk":
        return cls(int(pred.chunk_id), pred.kind, pred.frame, bool(pred.metric),
                   np.asarray(pred.stamps, dtype=np.int64).copy(),
                   np.asarray(pred.T_chunk_cam, dtype=np.float64).copy(),
                   np.asarray(pred.R_grav_cam, dtype=np.float64).copy(),
                   np.ascontiguousarray(pred.points[:, ::stride, ::stride], dtype=np.float32),
                   np.ascontiguousarray(pred.conf[:, ::stride, ::stride], dtype=np.float32),
                   dict(pred.info))

    @property
    def nbytes(self) -> int:
        """Bytes of the alignment data."""
        return self.points.nbytes + self.conf.nbytes

    def meta(self) -> dict:
        """JSON-serialisable scalars (the arrays are saved separately)."""
        return {"chunk_id": self.chunk_id, "kind": self.kind, "frame": self.frame,
                "metric": self.metric, "info": self.info, "grid": self.grid, "level": self.level}


class ChunkStore:
    """Accepted chunks by id, plus an index from source stamp to the chunks holding it, with
    the alignment-data budget of the module docstring (``max_bytes`` = 0: keep everything)."""

    def __init__(self, max_bytes: int = 0, keep_recent: int = 2, min_frame_points: int = 200) -> None:
        if max_bytes < 0 or keep_recent < 1 or min_frame_points < 0:
            raise ValueError(f"need max_bytes >= 0, keep_recent >= 1, min_frame_points >= 0, got "
                             f"{max_bytes}, {keep_recent}, {min_frame_points}")
        self.max_bytes, self.keep_recent, self.min_frame_points = int(max_bytes), keep_recent, min_frame_points
        self.chunks: dict[int, StoredChunk] = {}
        self._by_stamp: dict[int, list[int]] = {}
        self._nbytes = 0
        self.level = 0
        # frame pointmaps dropped / moved to a coarser grid (once per move) by the budget
        self.counts = {"frames_dropped": 0, "frames_coarsened": 0}

    def __len__(self) -> int:
        return len(self.chunks)

    def __contains__(self, chunk_id: int) -> bool:
        return int(chunk_id) in self.chunks

    @property
    def nbytes(self) -> int:
        """Bytes of the alignment data held."""
        return self._nbytes

    def add(self, chunk: StoredChunk, thin: bool = True) -> None:
        """Store ``chunk``; then, with ``thin``, enforce the budget (``thin=False`` restores a
        saved state as it was)."""
        self.chunks[chunk.chunk_id] = chunk
        for stamp in chunk.stamps.tolist():
            self._by_stamp.setdefault(stamp, []).append(chunk.chunk_id)
        self._nbytes += chunk.nbytes
        while thin and self.max_bytes and self._nbytes > self.max_bytes:
            freed, exhausted = self._thin_old()
            if not freed:
                if exhausted:
                    break
                self.level += 1

    def shared(self, chunk: StoredChunk):
        """For every stored chunk holding alignment data of frames of ``chunk`` (a new, unthinned
        chunk), in order of id: (id, new points, new conf, old points, old conf) of those frames
        on the same pixels (the old chunk's grid)."""
        ids = sorted({cid for s in chunk.stamps.tolist() for cid in self._by_stamp.get(s, ())})
        for cid in ids:
            old = self.chunks[cid]
            _, idx_new, rows_old = np.intersect1d(chunk.stamps, old.stamps[old.kept], return_indices=True)
            if idx_new.size:
                g = old.grid
                yield (cid, chunk.points[idx_new, ::g, ::g], chunk.conf[idx_new, ::g, ::g],
                       old.points[rows_old], old.conf[rows_old])

    def preferred_holder(self, stamp: int) -> int:
        """The newest sequential chunk holding ``stamp`` (the newest holder when only loop chunks do)."""
        holders = self._by_stamp[int(stamp)]
        sequential = [c for c in holders if self.chunks[c].kind == "sequential"]
        return max(sequential or holders)

    def stamps(self) -> np.ndarray:
        """Every stamp held by some chunk, sorted."""
        return np.array(sorted(self._by_stamp), dtype=np.int64)

    # ------------------------------------------------------------------ budget
    def _target(self, chunk: StoredChunk) -> tuple[int, int]:
        """(grid step, frame spacing) of an old chunk at the current level (>= 1)."""
        factor = 2 ** (self.level - 1)
        grid, h, w = chunk.grid, chunk.points.shape[1], chunk.points.shape[2]
        while grid < factor and h * w > 1 and -(-h // 2) * -(-w // 2) >= self.min_frame_points:
            grid, h, w = grid * 2, -(-h // 2), -(-w // 2)
        return grid, factor // grid

    def _thin_old(self) -> tuple[int, bool]:
        """Thin the old chunks not yet at the current level; (bytes freed, True when no higher
        level could free more: no old chunks, or each keeps only the frame of rank 0)."""
        sequential = sorted(c for c, ch in self.chunks.items() if ch.kind == "sequential")
        if self.level == 0 or len(sequential) <= self.keep_recent:
            return 0, len(sequential) <= self.keep_recent
        newest_kept = sequential[-self.keep_recent]
        all_stamps = self.stamps()
        freed, exhausted = 0, True
        for cid, chunk in self.chunks.items():
            if cid >= newest_kept:
                continue
            grid, spacing = self._target(chunk)
            exhausted &= spacing > len(all_stamps)
            if chunk.level < self.level:
                freed += self._thin_chunk(chunk, grid, spacing, all_stamps)
        return freed, exhausted

    def _thin_chunk(self, chunk: StoredChunk, grid: int, spacing: int, all_stamps: np.ndarray) -> int:
        stamps = chunk.stamps[chunk.kept]
        keep = np.searchsorted(all_stamps, stamps) % spacing == 0
        keep &= np.array([self.preferred_holder(s) == chunk.chunk_id for s in stamps.tolist()], dtype=bool)
        step = grid // chunk.grid
        before = chunk.nbytes
        chunk.points = np.ascontiguousarray(chunk.points[keep, ::step, ::step])
        chunk.conf = np.ascontiguousarray(chunk.conf[keep, ::step, ::step])
        chunk.kept, chunk.grid, chunk.level = chunk.kept[keep], grid, self.level
        self.counts["frames_dropped"] += int((~keep).sum())
        self.counts["frames_coarsened"] += int(keep.sum()) if step > 1 else 0
        self._nbytes += chunk.nbytes - before
        return before - chunk.nbytes
