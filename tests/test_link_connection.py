"""Connection: opens when the policy says so, counts and logs failures and losses."""

from __future__ import annotations

import serial

from balancer_daemon.link_connection import Connection
from balancer_daemon.link_counters import LinkCounters
from balancer_daemon.link_events import EventLog
from balancer_daemon.reconnect import ReconnectPolicy


class Port:
    in_waiting = 0

    def read(self, n):
        return b""

    def write(self, data):
        return len(data)

    def close(self):
        pass


def _conn(opener):
    counters, events = LinkCounters(), EventLog()
    return Connection("loop://x", 115200, opener, ReconnectPolicy(0.1, 1.0), counters, events), counters, events


def test_failures_back_off_then_an_open_succeeds():
    results = [serial.SerialException("busy"), ValueError("bad url"), None]

    def opener(url, baud):
        r = results.pop(0)
        if r is not None:
            raise r
        return Port()

    c, counters, events = _conn(opener)
    assert c.open_if_due(0.0) is False              # busy: next at 0.1
    assert c.open_if_due(0.05) is False and results[0] is not None   # not due: not tried
    assert c.open_if_due(0.1) is False              # bad url: next at 0.3
    assert c.open_if_due(0.31) is True and c.port is not None
    assert (counters.open_failures, counters.opens) == (2, 1)
    kinds = [e.kind.value for e in events.drain()]
    assert kinds == ["open_failed", "reconnect_attempt", "open_failed", "reconnect_attempt",
                     "opened"]


def test_a_lost_port_is_dropped_and_reopened_later_and_close_is_final():
    c, counters, events = _conn(lambda url, baud: Port())
    assert c.open_if_due(0.0)
    c.lost(1.0, OSError("unplugged"))
    assert c.port is None and counters.device_errors == 1
    assert "unplugged" in events.drain()[-1].detail
    assert not c.open_if_due(1.05) and c.open_if_due(1.1)
    assert c.close() is True and c.close() is False
    assert not c.open_if_due(100.0)


def test_wait_readable_on_a_port_without_a_descriptor_naps_on_the_clock(clock):
    """No port: one sleep to the deadline; an open port with no descriptor (a URL handler, the
    lock-step cable): a nap of NAP_S at most, then 'may have bytes'; a past deadline: no wait."""
    from balancer_daemon.link_connection import NAP_S

    conn, _, _ = _conn(lambda url, baud: Port())
    assert conn.wait_readable(clock, 0.25) is False and clock.now() == 0.25
    assert conn.open_if_due(clock.now())
    assert conn.wait_readable(clock, 1.0) is True and clock.now() == 0.25 + NAP_S
    t = clock.now()
    assert conn.wait_readable(clock, t - 0.1) is False and clock.now() == t


class _FdPort(Port):
    """An open port on one end of a pipe."""

    def __init__(self, fd):
        self.fd = fd

    def fileno(self):
        return self.fd


class _SteppingClock:
    """Moves ``step_s`` on each reading: a spin ends without real time passing."""

    def __init__(self, step_s):
        self.t, self.step_s, self.reads = 0.0, step_s, 0

    def now(self):
        self.t += self.step_s
        self.reads += 1
        return self.t


def _pipe_conn():
    import os

    from balancer_daemon.link_port import LinkPort

    r, w = os.pipe()
    c, counters, _ = _conn(lambda url, baud: None)
    c.port = LinkPort(_FdPort(r), counters)
    c.port._fd = r
    return c, r, w


def test_a_spin_window_polls_until_it_ends_and_sees_bytes_at_once():
    import os

    c, r, w = _pipe_conn()
    try:
        clock = _SteppingClock(1e-5)
        # nothing comes: polled through the window [0, 1 ms], which is also the deadline
        assert c.wait_readable(clock, 0.001, spin=(0.0, 0.001)) is False
        assert clock.t >= 0.001 and clock.reads >= 100
        os.write(w, b"\x00")
        clock = _SteppingClock(1e-5)
        assert c.wait_readable(clock, 0.001, spin=(0.0, 0.001)) is True
        assert clock.reads <= 2 and c.port.readable
    finally:
        os.close(r)
        os.close(w)


def test_bytes_already_waiting_end_the_blocking_part_before_the_window():
    import os

    c, r, w = _pipe_conn()
    try:
        os.write(w, b"\x00")
        clock = _SteppingClock(1e-6)
        # the window opens in 1 s: the select before it returns at once on the bytes
        assert c.wait_readable(clock, 2.0, spin=(1.0, 1.5)) is True and clock.t < 0.001
    finally:
        os.close(r)
        os.close(w)

