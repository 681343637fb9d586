"""Stamp pairing of colour, depth and accelerometer streams (g3t_ros.ros.pairing), no DDS."""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.ros.pairing import FramePairer

pytestmark = pytest.mark.ros
MS = 1_000_000


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make(clock=None, **kw):
    args = dict(depth_tol_ns=20 * MS, imu_half_window_ns=50 * MS, timeout_s=0.5, clock=clock or FakeClock())
    args.update(kw)
    return FramePairer(**args)


def test_image_waits_for_the_depth_that_arrives_after_it_and_takes_the_nearest():
    p = make(use_imu=False)
    p.add_depth(990 * MS, "d990")
    p.add_image(1000 * MS, "i1000")
    assert p.release() == []  # a nearer depth may still come
    p.add_depth(1004 * MS, "d1004")
    (out,) = p.release()
    assert (out.stamp_ns, out.image, out.depth, out.timed_out) == (1000 * MS, "i1000", "d1004", False)
    assert p.counters["depth_unmatched"] == 0  # d990 was within tolerance, so it was claimed


def test_depth_beyond_tolerance_is_not_used_and_unclaimed_depth_is_counted():
    p = make(use_imu=False)
    p.add_depth(900 * MS, "early")  # no colour image within 20 ms
    p.add_image(1000 * MS, "i")
    p.add_depth(1030 * MS, "late")
    (out,) = p.release()
    assert out.depth is None
    assert p.counters["images_without_depth"] == 1
    assert p.counters["depth_unmatched"] == 1  # "early" can no longer be claimed; "late" still can
    p.add_image(1033 * MS, "j")
    p.add_depth(1040 * MS, "next")
    assert p.release()[0].depth == "late"


def test_accelerometer_window_mean_and_release_order():
    p = make(use_depth=False)
    for k in range(0, 21):  # 100 Hz samples from 950 to 1150 ms, value = k
        p.add_accel((950 + 10 * k) * MS, np.array([k, 0.0, 9.81]))
    p.add_image(1000 * MS, "a")
    p.add_image(1100 * MS, "b")
    p.add_image(1200 * MS, "c")  # needs samples up to 1250 ms
    out = p.release()
    assert [o.image for o in out] == ["a", "b"]
    np.testing.assert_allclose(out[0].accel, [5.0, 0.0, 9.81])  # samples 950..1050 ms -> k = 0..10
    assert out[0].accel_samples.shape == (11, 3)
    assert p.pending == 1


def test_timeout_releases_an_image_whose_depth_never_comes():
    clock = FakeClock()
    p = make(clock=clock)
    p.add_image(1000 * MS, "i")
    assert p.release() == []
    clock.t = 0.6
    (out,) = p.release()
    assert out.timed_out and out.depth is None and out.accel is None
    assert p.counters == {"depth_unmatched": 0, "images_without_depth": 1, "images_without_imu": 1,
                          "pairing_timeouts": 1, "pairing_overflow": 0}


def test_a_slow_but_complete_stream_is_waited_for_by_its_stamps():
    """Depth arrives 2 s of stamps behind the colour images and at 0.3 s wall intervals (a replay at a
    third of real time): every image waits, longer than timeout_s, and gets its own depth."""
    clock = FakeClock()
    p = make(clock=clock, use_imu=False)
    released = []
    for k in range(40):  # colour at 10 Hz of stamps, 0.3 s wall apart; depth 20 frames (2 s) behind
        clock.t = 0.3 * k
        p.add_image(k * 100 * MS, f"i{k}")
        p.add_depth((k - 20) * 100 * MS + 3 * MS, f"d{k - 20}")
        released += p.release()
    assert [r.image for r in released] == [f"i{k}" for k in range(20)]  # i20 waits for a depth after it
    assert all(r.depth == f"d{r.image[1:]}" and not r.timed_out for r in released)
    assert p.counters["pairing_timeouts"] == p.counters["images_without_depth"] == 0


def test_a_stream_that_goes_quiet_releases_its_pending_images_without_it():
    clock = FakeClock()
    p = make(clock=clock, use_imu=False)
    p.add_depth(0, "d0")
    for k in range(1, 4):
        p.add_image(k * 100 * MS, f"i{k}")
    clock.t = 0.4
    assert p.release() == []  # the depth stream delivered 0.4 s ago: still waiting
    clock.t = 0.55
    out = p.release()
    assert [o.image for o in out] == ["i1", "i2", "i3"] and all(o.timed_out and o.depth is None for o in out)
    assert p.counters["pairing_timeouts"] == 3 and p.counters["images_without_depth"] == 3


def test_colour_that_runs_ahead_of_a_lagging_stream_is_bounded():
    clock = FakeClock()
    p = make(clock=clock, use_imu=False, max_pending_s=1.0)
    released = []
    for k in range(30):  # depth keeps arriving, but 2.5 s of stamps behind the colour
        clock.t = 0.05 * k
        p.add_image(k * 100 * MS, f"i{k}")
        p.add_depth(max(0, k - 25) * 100 * MS, f"d{k}") if k >= 25 else p.add_depth(-1000 * MS + k, "old")
        released += p.release()
    assert p.pending <= 11  # at most 1 s of colour stamps waits
    assert p.counters["pairing_overflow"] >= 18


def test_depth_stream_without_colour_is_bounded_and_counted():
    p = make(use_imu=False)
    for k in range(100):  # 10 s of depth at 10 Hz, no colour at all
        p.add_depth(k * 100 * MS, k)
        p.release()
    assert p.counters["depth_unmatched"] >= 75
    assert len(p._depths) <= 21
