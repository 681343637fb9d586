"""Pairing colour images with depth images and accelerometer windows by stamp (no message_filters).

Messages of different topics arrive in any relative order; each topic's stamps increase.  A colour
image at stamp t is released once nothing better can still arrive for it:

* depth: the newest depth stamp is >= t (a later depth would be farther from t), then the
  nearest depth within ``depth_tol_ns`` is taken, or none;
* accelerometer: the newest sample stamp is >= t + ``imu_half_window_ns``; the window
  [t - w, t + w] is averaged (``g3t_ros.io.association.accel_window``);
* or the stream it waits for has gone quiet: nothing arrived on it for ``timeout_s`` (wall
  clock) since the image did.  A stream that keeps delivering, however late its stamps (a slow
  but complete replay), is waited for: its stamps decide, the wall clock only gives up on
  messages that never come.  At most ``max_pending_s`` of colour stamps wait (a stream lagging
  further is released as is, counted as ``pairing_overflow``).

Images are released in stamp order.  A depth image that no colour image within the tolerance
claimed is reported as ``depth_unmatched`` once it can no longer be claimed; images released
without depth / accelerometer data, or because a stream went quiet, are reported too.
``report(name, text)`` receives each event, named by a ``PairingCounter`` (default: count it
in ``counters``).
Payloads are opaque (the node stores undecoded messages and decodes only what it uses).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from g3t_ros.io.association import accel_window
from g3t_ros.ros.counters import Counts, PairingCounter

_KEEP_NS = 2_000_000_000  # depth / accelerometer history kept beyond what pending images need
MAX_PENDING_S = 10.0  # default bound on the colour stamps waiting for a lagging stream


@dataclass
class Paired:
    stamp_ns: int
    image: Any
    depth: Any | None  # the depth payload, or None
    accel: np.ndarray | None  # (3,) window mean, accelerometer axes
    accel_samples: np.ndarray | None  # (M, 3)
    timed_out: bool  # released because a stream it waited for went quiet


@dataclass
class _Depth:
    stamp_ns: int
    payload: Any
    claimed: bool = False


class FramePairer:
    def __init__(self, depth_tol_ns: int, imu_half_window_ns: int, timeout_s: float, use_depth: bool = True,
                 use_imu: bool = True, clock: Callable[[], float] = time.monotonic,
                 report: Callable[[str, str], object] | None = None, max_pending_s: float = MAX_PENDING_S):
        self.depth_tol_ns = int(depth_tol_ns)
        self.imu_half_window_ns = int(imu_half_window_ns)
        self.timeout_s = float(timeout_s)
        self.max_pending_ns = int(max_pending_s * 1e9)
        self.use_depth, self.use_imu = use_depth, use_imu
        self._clock = clock
        self._pending: deque[tuple[int, Any, float]] = deque()  # (stamp, payload, arrival time)
        self._depths: deque[_Depth] = deque()
        self._accel_stamps: deque[int] = deque()
        self._accel_values: deque[np.ndarray] = deque()
        self._depth_arrived = self._accel_arrived = -float("inf")  # wall time of each stream's newest message
        self.counters = Counts(PairingCounter)
        self._report = report or self._count

    def _count(self, name: PairingCounter, text: str) -> None:
        self.counters.add(name)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def add_image(self, stamp_ns: int, payload: Any) -> None:
        """Queue a colour image (callers reject non-increasing stamps before this)."""
        self._pending.append((int(stamp_ns), payload, self._clock()))

    def add_depth(self, stamp_ns: int, payload: Any) -> None:
        self._depths.append(_Depth(int(stamp_ns), payload))
        self._depth_arrived = self._clock()

    def add_accel(self, stamp_ns: int, accel: np.ndarray) -> None:
        self._accel_stamps.append(int(stamp_ns))
        self._accel_values.append(np.asarray(accel, dtype=np.float64))
        self._accel_arrived = self._clock()

    def release(self, flush: bool = False) -> list[Paired]:
        """Images that are ready, in stamp order (``flush``: all pending ones, e.g. at shutdown)."""
        out = []
        now = self._clock()
        while self._pending:
            stamp, payload, arrived = self._pending[0]
            depth_ready = self._depth_settled(stamp) or self._quiet(self._depth_arrived, arrived, now)
            imu_ready = self._imu_settled(stamp) or self._quiet(self._accel_arrived, arrived, now)
            overflow = self._pending[-1][0] - stamp > self.max_pending_ns
            if not (flush or overflow or (depth_ready and imu_ready)):
                break
            self._pending.popleft()
            settled = self._depth_settled(stamp) and self._imu_settled(stamp)
            timed_out = not flush and not overflow and not settled
            if overflow and not flush:
                self._report(PairingCounter.PAIRING_OVERFLOW, f"image at {stamp} ns waited for "
                             f"{self.max_pending_ns / 1e9:g} s of colour stamps: a depth / IMU stream lags "
                             "further; used as is")
            out.append(self._pair(stamp, payload, timed_out))
        self._prune()
        return out

    def _quiet(self, stream_arrived: float, image_arrived: float, now: float) -> bool:
        """Nothing arrived on a stream for ``timeout_s`` since the image did: it is not coming."""
        return now - max(stream_arrived, image_arrived) >= self.timeout_s

    def _depth_settled(self, stamp: int) -> bool:
        return not self.use_depth or (bool(self._depths) and self._depths[-1].stamp_ns >= stamp)

    def _imu_settled(self, stamp: int) -> bool:
        return not self.use_imu or (bool(self._accel_stamps)
                                    and self._accel_stamps[-1] >= stamp + self.imu_half_window_ns)

    def _pair(self, stamp: int, payload: Any, timed_out: bool) -> Paired:
        if timed_out:
            self._report(PairingCounter.PAIRING_TIMEOUTS, f"image at {stamp} ns: its depth / IMU stream was "
                         f"quiet for {self.timeout_s} s; used as is")
        depth = None
        near = [d for d in self._depths if abs(d.stamp_ns - stamp) <= self.depth_tol_ns]
        for d in near:
            d.claimed = True
        if near:
            depth = min(near, key=lambda d: abs(d.stamp_ns - stamp)).payload
        elif self.use_depth:
            self._report(PairingCounter.IMAGES_WITHOUT_DEPTH, f"image at {stamp} ns: no depth within "
                         f"{self.depth_tol_ns / 1e6:g} ms; used without depth")
        accel, samples = None, None
        if self.use_imu and self._accel_stamps:
            accel, samples = accel_window(np.fromiter(self._accel_stamps, np.int64, len(self._accel_stamps)),
                                          np.stack(self._accel_values), stamp, self.imu_half_window_ns)
        if self.use_imu and accel is None:
            self._report(PairingCounter.IMAGES_WITHOUT_IMU, f"image at {stamp} ns: no accelerometer sample "
                         f"within {self.imu_half_window_ns / 1e6:g} ms; used without gravity")
        # Depths older than this image minus the tolerance can no longer be claimed.
        while self._depths and self._depths[0].stamp_ns < stamp - self.depth_tol_ns:
            self._drop_depth()
        return Paired(stamp, payload, depth, accel, samples, timed_out)

    def _drop_depth(self) -> None:
        d = self._depths.popleft()
        if not d.claimed:
            self._report(PairingCounter.DEPTH_UNMATCHED, f"depth image at {d.stamp_ns} ns has no colour "
                         f"image within {self.depth_tol_ns / 1e6:g} ms: not used")

    def _prune(self) -> None:
        """Bound the histories while no image needs them (e.g. depth with no colour stream)."""
        if self._depths:
            if self._pending:
                horizon = self._pending[0][0] - self.depth_tol_ns
            else:
                horizon = self._depths[-1].stamp_ns - _KEEP_NS
            while self._depths and self._depths[0].stamp_ns < horizon:
                self._drop_depth()
        if self._accel_stamps:
            newest = self._accel_stamps[-1]
            horizon = (self._pending[0][0] if self._pending else newest) - self.imu_half_window_ns - _KEEP_NS
            while self._accel_stamps and self._accel_stamps[0] < horizon:
                self._accel_stamps.popleft()
                self._accel_values.popleft()
