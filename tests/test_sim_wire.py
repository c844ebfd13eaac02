"""The emulated serial line: baud-rate timing, USB latency, order, the latency meter."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.sim.wire import LatencyMeter, Wire, WireQueue, frame_time_s


def test_a_ball_frame_takes_two_milliseconds_at_115200():
    assert frame_time_s(23, 115200) == pytest.approx(1.9965e-3, rel=1e-4)
    w = Wire(115200)
    assert w.send(1.0, 23) == pytest.approx(1.0 + 230 / 115200, abs=1e-6)   # on a whole us


def test_bytes_queue_behind_each_other_and_usb_latency_adds():
    w = Wire(115200, usb_latency_s=0.001)
    a = w.send(0.0, 23)
    b = w.send(0.0005, 23)                 # written while the first is still on the line
    assert a == pytest.approx(230 / 115200 + 0.001, abs=1e-6)
    assert b == pytest.approx(460 / 115200 + 0.001, abs=1e-6)
    c = w.send(1.0, 1)                     # an idle line starts at once
    assert c == pytest.approx(1.0 + 10 / 115200 + 0.001, abs=1e-6)


def test_no_emulation_is_instant_and_a_spike_never_reorders():
    spike = {"on": True}
    w = Wire(None, extra_latency=lambda t: 0.03 if spike["on"] else 0.0)
    assert w.send(0.0, 100) == pytest.approx(0.03)
    spike["on"] = False
    assert w.send(0.001, 5) == pytest.approx(0.03)      # does not overtake the delayed one
    assert w.send(0.05, 5) == pytest.approx(0.05)


def test_queue_delivers_in_order_at_arrival():
    q = WireQueue(Wire(10000))              # 1 ms per byte
    q.put(0.0, b"ab")
    q.put(0.0, b"c")
    assert q.take(0.0019) == b"" and q.next_arrival_s == pytest.approx(0.002)
    assert q.take(0.0025) == b"ab"
    assert q.take_timed(1.0) == [(pytest.approx(0.003), b"c")]
    assert q.next_arrival_s == math.inf and len(q) == 0


def test_latency_meter_pairs_each_ball_with_the_first_command_after_it():
    m = LatencyMeter()
    m.ball_sent(0.000)
    m.command_arrived(0.0003)
    m.command_arrived(0.0004)               # a second command answers nothing new
    m.ball_sent(0.005)                      # never answered
    m.ball_sent(0.010)
    m.command_arrived(0.0112)
    s = m.summary()
    assert s["balls_sent"] == 3 and s["frames_unanswered_pct"] == pytest.approx(100 / 3, abs=1e-3)
    assert s["latency_ms_p50"] == pytest.approx(0.3) and s["latency_ms_max"] == pytest.approx(1.2)
    assert LatencyMeter().summary()["latency_ms_p99"] is None


def test_on_a_slow_line_a_command_answers_the_ball_the_host_had_when_it_left():
    # BALL 2.0 ms on the line, SERVO 1.5 ms: a host answering each frame within 2 ms gets
    # latencies above the scan period, still paired with the right frame
    m = LatencyMeter(command_transit_s=0.0015)
    for k in range(4):
        t = 0.005 * k
        m.ball_sent(t)
        m.delivered_at(t + 0.002)
        if k == 1:
            continue                                   # the host missed this one
        m.command_arrived(t + 0.002 + 0.0019 + 0.0015)  # left 1.9 ms after it arrived
    m.ball_sent(0.020)
    m.lost()                                           # dropped on the line: unanswerable
    m.command_arrived(0.0232)                          # a timeout tick's command: no new ball
    s = m.summary()
    assert s["balls_sent"] == 5 and s["frames_unanswered_pct"] == pytest.approx(40.0)
    assert s["latency_ms_p50"] == pytest.approx(5.4) and s["latency_ms_max"] == pytest.approx(5.4)


def test_a_rig_late_for_its_scan_restamps_the_ball_when_it_really_left():
    m = LatencyMeter()
    m.ball_sent(0.010)
    m.sent_at(0.013)                         # the rig process woke 3 ms late
    m.delivered_at(0.013)
    m.command_arrived(0.0133)
    assert m.summary()["latency_ms_max"] == pytest.approx(0.3)


def test_balls_nobody_is_expected_to_answer_are_not_counted():
    m = LatencyMeter()
    m.ball_sent(0.0, expected=False)
    m.command_arrived(0.001)                # answers nothing: that ball was not pending
    m.ball_sent(0.005)
    assert m.summary()["balls_sent"] == 1 and m.summary()["frames_unanswered_pct"] == 100.0
    assert m.summary()["latency_ms_max"] is None


def test_arrivals_fall_on_whole_microseconds():
    w = Wire(115200)
    t = w.send(0.0, 17)                      # 1475.69 us on the line
    assert t == 0.001476 and round(t * 1e6) == t * 1e6
