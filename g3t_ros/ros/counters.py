"""The nodes' event counters: every name in one place, and a mapping that holds only those names.

Each name is a member of a :class:`CounterName` enum whose value is the key published in the
status JSON and on ``/diagnostics`` (members are ``str``: ``InferenceCounter.SIZE_CHANGES ==
"size_changes"``).  :class:`Counts` refuses any other key, so a misspelt counter fails where it
is counted instead of starting a counter that nobody reads.
"""
from __future__ import annotations

import enum
from collections.abc import Iterable, Iterator, MutableMapping


class CounterName(str, enum.Enum):
    """Base of the counter-name enums; a member formats as its published name."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


class NodeCounter(CounterName):
    """Counted by both nodes."""

    WORKER_ERRORS = "worker_errors"  # exceptions in the worker thread (logged)
    STATE_WRITE_ERRORS = "state_write_errors"  # state_dir files not written
    QOS_INCOMPATIBLE = "qos_incompatible"  # publishers whose QoS cannot match an input subscription


class PairingCounter(CounterName):
    """Reported by g3t_ros.ros.pairing.FramePairer."""

    DEPTH_UNMATCHED = "depth_unmatched"
    IMAGES_WITHOUT_DEPTH = "images_without_depth"
    IMAGES_WITHOUT_IMU = "images_without_imu"
    PAIRING_TIMEOUTS = "pairing_timeouts"
    PAIRING_OVERFLOW = "pairing_overflow"


class InferenceCounter(CounterName):
    """The inference node's inputs, queue and output."""

    IMAGES_RECEIVED = "images_received"
    IMAGES_UNDECODABLE = "images_undecodable"
    SIZE_CHANGES = "size_changes"
    NO_INTRINSICS = "no_intrinsics"
    DEPTH_RECEIVED = "depth_received"
    DEPTH_UNDECODABLE = "depth_undecodable"
    DEPTH_SIZE_MISMATCH = "depth_size_mismatch"
    IMU_RECEIVED = "imu_received"
    IMU_INVALID = "imu_invalid"
    CAMERA_INFO_INVALID = "camera_info_invalid"
    STAMPS_IN_FUTURE = "stamps_in_future"
    STAMPS_NOT_INCREASING = "stamps_not_increasing"  # colour images
    DEPTH_STAMPS_NOT_INCREASING = "depth_stamps_not_increasing"
    IMU_STAMPS_NOT_INCREASING = "imu_stamps_not_increasing"
    FRAMES_QUEUED = "frames_queued"
    FRAMES_DROPPED = "frames_dropped"
    FRAMES_PROCESSED = "frames_processed"
    CHUNKS_PUBLISHED = "chunks_published"
    LOOP_CHUNKS_PUBLISHED = "loop_chunks_published"


class MapperCounter(CounterName):
    """The mapper node's chunks."""

    CHUNKS_RECEIVED = "chunks_received"
    CHUNKS_MAPPED = "chunks_mapped"
    CHUNKS_REJECTED = "chunks_rejected"
    CHUNKS_INVALID = "chunks_invalid"
    CHUNKS_DROPPED = "chunks_dropped"
    CHUNKS_REDELIVERED = "chunks_redelivered"
    CHUNKS_RESET = "chunks_reset"  # queued, not yet mapped, when ~/reset emptied the map
    PARTS_DISCARDED = "parts_discarded"
    PARTS_TIMED_OUT = "parts_timed_out"
    MAPS_PUBLISHED = "maps_published"
    PLACES_RECEIVED = "places_received"
    PLACES_INVALID = "places_invalid"  # g3t/places messages that do not fit the contract
    PLACES_DROPPED = "places_dropped"  # waited too long for the worker (the inbox was full)


class Counts(MutableMapping):
    """Integer counters under a closed set of names, all starting at 0.

    Keys are the plain names; a CounterName member and its value address the same counter.
    A name outside the set raises KeyError, and counters cannot be removed."""

    def __init__(self, *name_sets: Iterable[str]):
        self._counts = {str(name): 0 for names in name_sets for name in names}

    def add(self, name: str, n: int = 1) -> int:
        """Count ``n`` more under ``name``; the new total."""
        self[name] += n
        return self[name]

    def __getitem__(self, name: str) -> int:
        self._check(name)
        return self._counts[name]

    def __setitem__(self, name: str, value: int) -> None:
        self._check(name)
        self._counts[name] = value

    def __delitem__(self, name: str) -> None:
        raise TypeError("counters cannot be removed")

    def __iter__(self) -> Iterator[str]:
        return iter(self._counts)

    def __len__(self) -> int:
        return len(self._counts)

    def _check(self, name: str) -> None:
        if name not in self._counts:
            raise KeyError(f"no counter named {name!r}")
