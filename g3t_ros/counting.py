"""Counted, rate-limited warnings for skipped or dropped input (shared by the pipeline and the nodes).

``logger`` is anything with ``warning(text)``: a ``logging.Logger`` or an rclpy node's logger.
"""
from __future__ import annotations

import time


class CountingWarner:
    """Counts skipped / dropped input per kind and logs it: the first time, then at most once per
    ``period_s`` per kind (with the running count), so a flood of one problem hides no other."""

    def __init__(self, logger, counters: dict, period_s: float = 5.0):
        self._logger, self.counters, self._period_s, self._clock = logger, counters, period_s, time.monotonic
        self._last: dict[str, float] = {}

    def __call__(self, key: str, text: str) -> int:
        self.counters[key] = self.counters.get(key, 0) + 1
        now = self._clock()
        if now - self._last.get(key, -self._period_s) >= self._period_s:
            self._last[key] = now
            self._logger.warning(f"{text} [{key}: {self.counters[key]} so far]")
        return self.counters[key]
