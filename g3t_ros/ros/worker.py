"""A node's worker thread and its bounded work queue (shared by both nodes, free of ROS).

The executor thread only takes messages; what is slow (a backend, the mapper) runs here.
``put(item)`` queues an item for ``handle(item)``, called on the thread in arrival order.

Drop policy: when ``capacity`` items wait, ``put`` drops the oldest waiting item to make room
and returns it (the caller counts and logs it): a node that falls behind a live stream keeps the
newest data.  ``run_in_turn(fn)`` queues a call that runs after everything queued before it; it
is never dropped and not counted in ``queue_length``.  An exception in ``handle`` or such a call goes
to ``on_error(item, exc)`` (item None for a call) and the thread goes on; ``on_done()`` runs
after each item or call, outside the lock.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable

DRAIN_TIMEOUT_S = 120.0  # longest the nodes' services (save_map, reset) wait for the queued work

class _InTurn:
    """A ``run_in_turn`` call in the queue."""

    def __init__(self, fn: Callable[[], None]):
        self.fn = fn
        self.done = threading.Event()


class Worker:
    def __init__(self, name: str, handle: Callable[[Any], None], capacity: int,
                 on_error: Callable[[Any, Exception], None], on_done: Callable[[], None] = lambda: None):
        if capacity < 1:
            raise ValueError(f"worker queue capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._handle, self._on_error, self._on_done = handle, on_error, on_done
        self._queue: deque = deque()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # queued, handled or stopping
        self._current = None  # the item or call being handled
        self._running = True
        self._busy_seconds = 0.0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def busy_seconds(self) -> float:
        """Wall time spent handling items and calls so far."""
        with self._lock:
            return self._busy_seconds

    def stats(self) -> dict:
        """Taken together: queue_length (items waiting; not the one being handled, nor queued calls),
        queue_size (the capacity) and busy (an item or call is being handled)."""
        with self._lock:
            return {"queue_length": len(self._waiting()), "queue_size": self.capacity,
                    "busy": self._current is not None}

    @property
    def running(self) -> bool:
        with self._lock:
            return self._running

    def put(self, item) -> Any | None:
        """Queue ``item``; the oldest waiting item it displaced (see the drop policy), or None."""
        with self._lock:
            dropped = None
            if len(self._waiting()) >= self.capacity:
                index = next(i for i, queued in enumerate(self._queue) if not isinstance(queued, _InTurn))
                dropped = self._queue[index]
                del self._queue[index]
            self._queue.append(item)
            self._changed.notify_all()
        return dropped

    def run_in_turn(self, fn: Callable[[], None], timeout_s: float) -> bool:
        """Run ``fn()`` on the thread after the items queued so far; True once it ran (also when it
        raised), False after ``timeout_s`` or when the worker stops first."""
        call = _InTurn(fn)
        with self._lock:
            if not self._running:
                return False
            self._queue.append(call)
            self._changed.notify_all()
        return call.done.wait(timeout=timeout_s) and self.running

    def drain(self, timeout_s: float) -> bool:
        """Wait until nothing is queued or being handled; False after ``timeout_s``.  True at once
        when the worker has stopped."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while (self._queue or self._current is not None) and self._running:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(timeout=remaining)
        return True

    def clear(self) -> int:
        """Forget the waiting items (queued calls stay); how many were forgotten."""
        with self._lock:
            calls = [item for item in self._queue if isinstance(item, _InTurn)]
            forgotten = len(self._queue) - len(calls)
            self._queue.clear()
            self._queue.extend(calls)
        return forgotten

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop after the item being handled (the waiting ones are not handled); callers still
        waiting in ``run_in_turn`` get False."""
        with self._lock:
            self._running = False
            self._changed.notify_all()
            calls = [item for item in (self._current, *self._queue) if isinstance(item, _InTurn)]
        self._thread.join(timeout=timeout_s)
        for call in calls:
            call.done.set()

    def _waiting(self) -> list:
        """Called with the lock held: the queued items, oldest first, without the calls."""
        return [item for item in self._queue if not isinstance(item, _InTurn)]

    def _loop(self) -> None:
        while True:
            with self._lock:
                while self._running and not self._queue:
                    self._changed.wait()
                if not self._running:
                    return
                item = self._current = self._queue.popleft()
            started = time.perf_counter()
            try:
                if isinstance(item, _InTurn):
                    item.fn()
                else:
                    self._handle(item)
            except Exception as exc:  # noqa: BLE001 - a bug in the work must not kill the thread silently
                self._on_error(None if isinstance(item, _InTurn) else item, exc)
            finally:
                with self._lock:
                    self._current = None
                    self._busy_seconds += time.perf_counter() - started
                    self._changed.notify_all()
                if isinstance(item, _InTurn):
                    item.done.set()
            self._on_done()
