"""SensorClock: u32 timestamps unwrapped, late frames refused, the host/firmware offset."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from firmware_protocol import Ball

from balancer_daemon.estimator.sensor_clock import CLOCK_DRIFT_PPM, CLOCK_RESYNC_S, SensorClock


def stamp(c: SensorClock, now: float, raw_us: int) -> float | None:
    """The sensor time :meth:`SensorClock.receive` gives a ball frame stamped ``raw_us``."""
    return c.receive(now, Ball(raw_us, 0.0, 0.0, True, 1))[0]


def test_timestamps_unwrap_across_the_u32_wrap_and_late_frames_change_nothing():
    c = SensorClock(latency_s=0.005)
    start = 0xFFFF_FFFF - 4999                      # 5 ms before the wrap
    assert stamp(c, 1.0, start) == 0.0 and c.restarted
    assert stamp(c, 1.005, (start + 5000) & 0xFFFF_FFFF) == pytest.approx(0.005)
    assert stamp(c, 1.010, (start + 10000) & 0xFFFF_FFFF) == pytest.approx(0.010)
    assert c.prev_t_s == pytest.approx(0.005) and not c.restarted
    assert stamp(c, 1.011, (start + 10000) & 0xFFFF_FFFF) is None     # duplicate
    assert stamp(c, 1.012, (start + 5000) & 0xFFFF_FFFF) is None      # out of order
    assert c.t_s == pytest.approx(0.010)


def test_offset_is_the_earliest_arrival_and_decays_slowly():
    c = SensorClock(latency_s=0.005)
    stamp(c, 10.0, 0)
    assert c.offset_s == pytest.approx(0.005 - 10.0)
    # a frame that arrives 2 ms later than the bound does not move the offset down...
    stamp(c, 10.007, 5000)
    off = c.offset_s
    assert off == pytest.approx(0.005 - 10.0 - CLOCK_DRIFT_PPM * 1e-6 * 0.007)
    # ...one that arrives earlier than the offset allows moves it up at once
    stamp(c, 10.0095, 10000)
    assert c.offset_s == pytest.approx(0.010 + 0.005 - 10.0095)


def test_a_clock_step_restarts_the_offset_and_a_nan_host_time_is_ignored():
    c = SensorClock(latency_s=0.005)
    stamp(c, 10.0, 0)
    stamp(c, 10.0 + 0.005 + 2 * CLOCK_RESYNC_S, 5000)    # the host clock jumped forward
    assert c.restarted and c.offset_s == pytest.approx(0.005 + 0.005 - 10.0 - 0.005 - 2 * CLOCK_RESYNC_S)
    off = c.offset_s
    assert stamp(c, float("nan"), 10000) == pytest.approx(0.010)
    assert c.offset_s == off and not c.restarted
    c.reset()
    assert c.offset_s is None and c.t_s == 0.0


def test_receive_reads_numbers_and_refuses_what_is_not():
    c = SensorClock(latency_s=0.005)
    assert c.receive(1.0, Ball(5000, 0.01, -0.02, True, 3)) == (0.0, 0.01, -0.02, True)
    duck = SimpleNamespace(sensor_time_us=2**32 + 10000, x_m="0.5", y_m=1, ball_present=1)
    # wrapped to u32 (5 ms after the first), converted
    assert c.receive(1.005, duck) == (pytest.approx(0.005), 0.5, 1.0, True)
    t = c.t_s
    for bad in (SimpleNamespace(sensor_time_us="x", x_m=0.0, y_m=0.0, ball_present=True),
                SimpleNamespace(sensor_time_us=1, x_m=None, y_m=0.0, ball_present=True),
                object()):
        assert c.receive(1.01, bad) is None
    assert c.t_s == t                     # an unreadable frame leaves the timeline alone
    assert c.receive(1.02, Ball(10000, 0.0, 0.0, False, 0)) == (None, 0.0, 0.0, False)   # late


def test_first_tells_the_first_restart_from_a_clock_step():
    c = SensorClock(latency_s=0.005)
    stamp(c, 10.0, 0)
    assert c.restarted and c.first
    stamp(c, 10.0 + 0.005 + 2 * CLOCK_RESYNC_S, 5000)     # a clock step
    assert c.restarted and not c.first
    c.reset()
    stamp(c, 20.0, 70000)
    assert c.restarted and c.first
