"""Clocks: the virtual clock moves only when told, the monotonic clock never goes back."""

from __future__ import annotations

import pytest

from balancer_daemon.clock import MonotonicClock, VirtualClock


def test_virtual_clock_advances_and_sleeps_without_sleeping():
    c = VirtualClock(10.0)
    assert c.now() == 10.0
    c.advance(0.25)
    assert c.now() == 10.25
    c.sleep_until(11.0)
    assert c.now() == 11.0
    c.sleep_until(5.0)            # a deadline in the past: no jump back
    assert c.now() == 11.0
    c.advance(0.0)
    assert c.now() == 11.0


def test_virtual_clock_refuses_to_go_back():
    c = VirtualClock()
    assert c.now() == 0.0
    with pytest.raises(ValueError):
        c.advance(-1e-9)
    with pytest.raises(ValueError):
        c.advance(float("nan"))


def test_monotonic_clock_is_monotonic_and_past_deadlines_return_at_once():
    c = MonotonicClock()
    a = c.now()
    c.sleep_until(a - 1.0)        # already past: must not block
    b = c.now()
    assert b >= a


def test_since_start_clock_counts_from_its_creation():
    from balancer_daemon.clock import MonotonicClock, SinceStartClock

    mono = MonotonicClock()
    before = mono.now()
    c = SinceStartClock()
    t0 = c.now()
    assert 0.0 <= t0 < 1.0 and t0 <= mono.now() - before + 1e-9
    c.sleep_until(t0)                       # already past: returns at once
    assert c.now() >= t0
