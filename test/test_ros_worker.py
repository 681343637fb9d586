"""The nodes' worker thread and bounded queue (g3t_ros.ros.worker), no DDS: drop policy, calls in
turn, errors, drain and close, with known answers."""
from __future__ import annotations

import threading

import pytest

from g3t_ros.ros.worker import Worker

pytestmark = pytest.mark.ros
WAIT_S = 10.0


def wait_queued(worker: Worker, n: int) -> None:
    """Until ``n`` entries (items and calls) wait in the worker's queue."""
    for _ in range(int(WAIT_S / 0.001)):
        if len(worker._queue) >= n:
            return
        threading.Event().wait(0.001)
    raise AssertionError(f"fewer than {n} entries queued")


class Recorder:
    """handle() for a Worker: records items; blocks on item ``hold`` until ``release`` is set."""

    def __init__(self, hold=None):
        self.handled, self.errors, self.hold = [], [], hold
        self.started, self.release = threading.Event(), threading.Event()

    def __call__(self, item):
        if item == self.hold:
            self.started.set()
            assert self.release.wait(WAIT_S)
        if item == "bad":
            raise RuntimeError("bad item")
        self.handled.append(item)

    def on_error(self, item, exc):
        self.errors.append((item, str(exc)))


@pytest.fixture
def blocked():
    """A worker of capacity 2 busy with item 0 until ``rec.release`` is set."""
    rec = Recorder(hold=0)
    worker = Worker("test_worker", rec, 2, rec.on_error)
    assert worker.put(0) is None
    assert rec.started.wait(WAIT_S)
    yield worker, rec
    rec.release.set()
    worker.close()


def test_a_full_queue_drops_its_oldest_item_and_keeps_the_newest(blocked):
    worker, rec = blocked
    assert [worker.put(k) for k in (1, 2, 3, 4)] == [None, None, 1, 2]
    assert worker.stats() == {"queue_length": 2, "queue_size": 2, "busy": True}
    rec.release.set()
    assert worker.drain(WAIT_S)
    assert rec.handled == [0, 3, 4]
    assert worker.stats() == {"queue_length": 0, "queue_size": 2, "busy": False}


def test_a_call_in_turn_runs_after_the_queued_items_and_is_never_dropped(blocked):
    worker, rec = blocked
    worker.put(1)
    answer = []
    call = lambda: rec.handled.append("call")  # noqa: E731
    caller = threading.Thread(target=lambda: answer.append(worker.run_in_turn(call, WAIT_S)))
    caller.start()
    wait_queued(worker, 2)  # item 1 and the call
    assert worker.stats()["queue_length"] == 1  # calls are not counted
    assert [worker.put(k) for k in (2, 3)] == [None, 1]  # the oldest *item* goes, the call stays
    rec.release.set()
    caller.join(WAIT_S)
    assert answer == [True]
    assert worker.drain(WAIT_S)
    assert rec.handled == [0, "call", 2, 3]


def test_an_exception_goes_to_on_error_and_the_thread_goes_on():
    rec = Recorder()
    done = []
    worker = Worker("test_worker", rec, 4, rec.on_error, on_done=lambda: done.append(len(rec.handled)))
    try:
        for item in ("a", "bad", "b"):
            worker.put(item)
        assert worker.drain(WAIT_S)
        assert worker.run_in_turn(lambda: 1 / 0, WAIT_S)  # a failing call still answers
    finally:
        worker.close()
    assert rec.handled == ["a", "b"]
    assert rec.errors == [("bad", "bad item"), (None, "division by zero")]
    assert done == [1, 1, 2, 2]  # after every item and call
    assert worker.busy_seconds > 0


def test_drain_times_out_while_busy_and_clear_forgets_the_waiting_items(blocked):
    worker, rec = blocked
    worker.put(1)
    worker.put(2)
    assert not worker.drain(0.05)
    assert worker.clear() == 2  # what it forgot, for the caller to count
    assert worker.stats()["queue_length"] == 0
    rec.release.set()
    assert worker.drain(WAIT_S)
    assert rec.handled == [0]


def test_close_answers_a_waiting_call_with_false_and_handles_nothing_more(blocked):
    worker, rec = blocked
    worker.put(1)
    answer = []
    caller = threading.Thread(target=lambda: answer.append(worker.run_in_turn(lambda: None, WAIT_S)))
    caller.start()
    wait_queued(worker, 2)
    closer = threading.Thread(target=worker.close)
    closer.start()
    while worker.running:  # stopped while item 0 is still being handled
        threading.Event().wait(0.001)
    rec.release.set()
    closer.join(WAIT_S)
    caller.join(WAIT_S)
    assert answer == [False]
    assert rec.handled == [0]
    assert not worker.run_in_turn(lambda: None, WAIT_S)  # refused at once once stopped
    assert worker.drain(0.0)


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        Worker("test_worker", lambda item: None, 0, lambda item, exc: None)
