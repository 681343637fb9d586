"""Crash-safe mapper state: a journal of every received chunk plus periodic snapshots.

Layout of a state directory::

    journal/<seq:08d>-<chunk_id>.npz   one received chunk (ChunkPrediction arrays), in arrival order
    snapshots/<seq:08d>/state/         Mapper.save after the chunk with journal number seq was handled
    snapshots/<seq:08d>/seen.json      ids of every chunk handled up to seq (accepted or rejected)

Every file and snapshot is first written under a ``.tmp-`` name, flushed to disk and then renamed
into place (``os.replace``), so a crash at any moment leaves either the old or the new version,
never a partial one; leftover ``.tmp-`` entries are removed on the next start.  Recovery loads the
newest snapshot that loads (falling back to the one before) and feeds the journal entries written
after it to the mapper again in their arrival order, so the restored mapper has handled exactly
the chunks the crashed one had received.  Journal entries older than the second-newest snapshot
are deleted, which bounds the journal to about ``2 * snapshot_every`` chunks.
"""
from __future__ import annotations

import json
import logging
import os
import pathlib
import shutil
import threading
import zipfile

import numpy as np

from g3t_ros.chunk import ChunkPrediction
from g3t_ros.io.atomic import fsync_dir, write_atomic

log = logging.getLogger(__name__)

_ARRAYS = ("stamps", "points", "conf", "colors", "T_chunk_cam", "R_grav_cam", "intrinsics")
_OPTIONAL = ("depth", "depth_conf")
_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError)
KEPT_SNAPSHOTS = 2


def save_chunk(path: pathlib.Path, pred: ChunkPrediction) -> None:
    """One chunk as an ``.npz``, written atomically."""
    arrays = {name: getattr(pred, name) for name in _ARRAYS}
    arrays.update({name: getattr(pred, name) for name in _OPTIONAL if getattr(pred, name) is not None})
    meta = {"chunk_id": int(pred.chunk_id), "kind": pred.kind, "frame": pred.frame, "metric": bool(pred.metric),
            "info": pred.info}
    arrays["meta"] = np.array(json.dumps(meta, default=str))
    write_atomic(path, lambda f: np.savez(f, **arrays))


def load_chunk(path: pathlib.Path) -> ChunkPrediction:
    """Inverse of ``save_chunk``; raises ``MapperStateError`` for an unreadable file."""
    from g3t_ros.mapping.persistence import MapperStateError

    try:
        with np.load(path) as npz:
            meta = json.loads(str(npz["meta"]))
            arrays = {name: npz[name] for name in _ARRAYS + _OPTIONAL if name in npz.files}
        return ChunkPrediction(chunk_id=meta["chunk_id"], kind=meta["kind"], frame=meta["frame"],
                               metric=meta["metric"], info=meta["info"], **arrays).validate()
    except _UNREADABLE as err:
        raise MapperStateError(f"{path}: not a readable chunk ({type(err).__name__}: {err})") from err


class DurableState:
    """Journal and snapshots of one mapper in ``directory``; see the module docstring.

    ``record`` is called when a chunk arrives (before it is queued), ``handled`` after the
    mapper has processed it, ``discard`` when it was dropped unprocessed.  Thread-safe.
    """

    def __init__(self, directory: str | pathlib.Path, snapshot_every: int = 10):
        if snapshot_every < 1:
            raise ValueError("snapshot_every must be >= 1")
        self.directory = pathlib.Path(directory)
        self.snapshot_every = snapshot_every
        self._journal = self.directory / "journal"
        self._snapshots = self.directory / "snapshots"
        self._lock = threading.Lock()
        self._seen: set[int] = set()
        self._next_seq = 1
        self._snapshot_seq = 0
        self.stats = {"interrupted_writes_removed": 0, "journal_replayed": 0, "journal_unreadable": 0,
                      "snapshots_written": 0, "snapshots_unreadable": 0, "snapshot_seq": 0, "recovered_chunks": 0}

    # ------------------------------------------------------------------ start-up
    def clear(self) -> None:
        """Forget every saved chunk and snapshot."""
        with self._lock:
            shutil.rmtree(self._journal, ignore_errors=True)
            shutil.rmtree(self._snapshots, ignore_errors=True)
            self._seen.clear()
            self._next_seq, self._snapshot_seq = 1, 0

    def recover(self, config):
        """The mapper as it was at the crash: newest loadable snapshot plus the journal after it
        (a fresh ``Mapper(config)`` when the directory holds nothing).  A snapshot's own
        configuration wins over ``config`` (logged when they differ)."""
        from g3t_ros.mapping.mapper import Mapper
        from g3t_ros.mapping.persistence import MapperStateError

        for d in (self._journal, self._snapshots):
            d.mkdir(parents=True, exist_ok=True)
            for tmp in d.glob(".tmp-*"):  # a write interrupted by the crash
                if tmp.is_dir():
                    shutil.rmtree(tmp)
                else:
                    tmp.unlink()
                self.stats["interrupted_writes_removed"] += 1
        mapper, seq = Mapper(config), 0
        for snap in sorted(self._snapshot_dirs(), reverse=True):
            try:
                mapper = Mapper.load(snap / "state")
                seen = set(json.loads((snap / "seen.json").read_text()))
                seq = int(snap.name)
                break
            except (MapperStateError, *_UNREADABLE) as err:
                self.stats["snapshots_unreadable"] += 1
                log.warning("snapshot %s not usable (%s); trying an older one", snap, err)
        else:
            seen = set()
        if seq and mapper.config != config:
            log.warning("the saved state's mapper configuration differs from the node's; the saved one is used")
        for seq_i, path in self._entries():
            if seq_i <= seq:
                continue
            try:
                pred = load_chunk(path)
            except MapperStateError as err:
                self.stats["journal_unreadable"] += 1
                log.warning("%s; skipped (the chunk is taken again if it is delivered again)", err)
                path.unlink()
                continue
            mapper.add_chunk(pred)
            seen.add(int(pred.chunk_id))
            self.stats["journal_replayed"] += 1
        entries = self._entries()
        with self._lock:
            self._seen = seen
            self._next_seq = max([seq] + [s for s, _ in entries]) + 1
            self._snapshot_seq = seq
            self.stats["snapshot_seq"] = seq
            self.stats["recovered_chunks"] = len(seen)
        return mapper

    # ------------------------------------------------------------------ while running
    def seen(self, chunk_id: int) -> bool:
        """True when a chunk with this id was already received (journaled or in a snapshot)."""
        with self._lock:
            return int(chunk_id) in self._seen

    def record(self, pred: ChunkPrediction) -> int:
        """Journal a received chunk; returns its journal number (raises OSError when it cannot)."""
        with self._lock:
            seq = self._next_seq
            self._next_seq += 1
            self._seen.add(int(pred.chunk_id))
        try:
            save_chunk(self._journal / f"{seq:08d}-{int(pred.chunk_id)}.npz", pred)
        except OSError:
            with self._lock:
                self._seen.discard(int(pred.chunk_id))
            raise
        return seq

    def discard(self, seq: int, chunk_id: int) -> None:
        """Forget a journaled chunk that was dropped before the mapper saw it."""
        (self._journal / f"{seq:08d}-{int(chunk_id)}.npz").unlink(missing_ok=True)
        with self._lock:
            self._seen.discard(int(chunk_id))

    def handled(self, mapper, seq: int) -> bool:
        """The mapper has processed every chunk up to journal number ``seq``: write a snapshot
        when ``snapshot_every`` chunks have been handled since the last one.  Returns True when
        one was written.  Call with the mapper not being modified."""
        with self._lock:
            if seq - self._snapshot_seq < self.snapshot_every:
                return False
            seen = sorted(self._seen_up_to(seq))
        self._write_snapshot(mapper, seq, seen)
        return True

    def _seen_up_to(self, seq: int) -> set[int]:
        later = {int(p.stem.split("-")[1]) for s, p in self._entries() if s > seq}
        return self._seen - later

    def _write_snapshot(self, mapper, seq: int, seen: list[int]) -> None:
        tmp = self._snapshots / f".tmp-{seq:08d}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        mapper.save(tmp / "state")  # flushed to disk by the save
        write_atomic(tmp / "seen.json", lambda f: f.write(json.dumps(seen).encode()))
        os.replace(tmp, self._snapshots / f"{seq:08d}")
        fsync_dir(self._snapshots)
        with self._lock:
            self._snapshot_seq = seq
            self.stats["snapshots_written"] += 1
            self.stats["snapshot_seq"] = seq
        snaps = sorted(self._snapshot_dirs())
        for old in snaps[:-KEPT_SNAPSHOTS]:
            shutil.rmtree(old, ignore_errors=True)
        keep_after = int(snaps[-KEPT_SNAPSHOTS].name) if len(snaps) >= KEPT_SNAPSHOTS else 0
        for s, path in self._entries():
            if s <= keep_after:
                path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ listing
    def _snapshot_dirs(self) -> list[pathlib.Path]:
        return [d for d in self._snapshots.iterdir() if d.is_dir() and d.name.isdigit()] \
            if self._snapshots.is_dir() else []

    def _entries(self) -> list[tuple[int, pathlib.Path]]:
        if not self._journal.is_dir():
            return []
        out = []
        for path in self._journal.glob("[0-9]*-*.npz"):
            seq, _, cid = path.stem.partition("-")
            if seq.isdigit() and cid.lstrip("-").isdigit():
                out.append((int(seq), path))
        return sorted(out)
