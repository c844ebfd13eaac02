"""Transmitter: frames out, numbered by the port, whole or counted as dropped (link_tx.py)."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.link_connection import Connection
from balancer_daemon.link_counters import LinkCounters
from balancer_daemon.link_events import EventLog
from balancer_daemon.link_tx import Transmitter
from balancer_daemon.reconnect import ReconnectPolicy
from firmware_protocol import FrameDecoder, Heartbeat, Level, Servo


class Port:
    """Enough of a serial port: keeps what is written; ``fail`` makes writes raise."""

    in_waiting = 0

    def __init__(self):
        self.tx = bytearray()
        self.fail: BaseException | None = None

    def read(self, n):
        return b""

    def write(self, data):
        if self.fail is not None:
            raise self.fail
        self.tx += data
        return len(data)

    def close(self):
        pass


def _tx(keepalive_s=0.25):
    port, counters, lost = Port(), LinkCounters(), []
    conn = Connection("loop://x", 115200, lambda url, baud: port, ReconnectPolicy(0.1, 1.0),
                      counters, EventLog())
    tx = Transmitter(conn, counters, lambda now, exc: lost.append((now, exc)), keepalive_s)
    return tx, conn, port, counters, lost


def test_frames_go_out_numbered_by_the_port_and_the_time_is_kept():
    tx, conn, port, counters, _ = _tx()
    assert conn.open_if_due(0.0) and tx.last_tx_s == -math.inf
    assert tx.put(Servo(0.01, -0.02, seq=77), 1.0) and tx.put(Level(), 1.5)
    got = FrameDecoder().feed(bytes(port.tx))
    assert [type(m) for m in got] == [Servo, Level] and [m.seq for m in got] == [0, 1]
    assert (got[0].phi_x_rad, got[0].phi_y_rad) == pytest.approx((0.01, -0.02), abs=1e-4)
    assert tx.last_tx_s == 1.5 and counters.tx_dropped == 0


def test_without_a_port_the_frame_is_dropped_and_bad_values_are_refused_first():
    tx, conn, port, counters, lost = _tx()
    assert tx.put(Level(), 0.0) is False and counters.tx_dropped == 1
    with pytest.raises(ValueError):
        tx.put(Servo(math.nan, 0.0), 0.0)
    assert counters.tx_dropped == 1 and not lost and tx.last_tx_s == -math.inf


def test_a_failing_write_is_the_device_lost_never_an_exception():
    tx, conn, port, counters, lost = _tx()
    conn.open_if_due(0.0)
    err = OSError(5, "Input/output error")
    port.fail = err
    assert tx.put(Level(), 2.0) is False
    assert lost == [(2.0, err)] and counters.tx_dropped == 1 and tx.last_tx_s == -math.inf


def test_a_heartbeat_only_after_keepalive_s_of_nothing_sent():
    tx, conn, port, counters, _ = _tx(keepalive_s=0.25)
    conn.open_if_due(0.0)
    tx.put(Level(), 1.0)
    tx.keepalive(1.2)
    assert counters.heartbeats_sent == 0
    tx.keepalive(1.25)
    assert counters.heartbeats_sent == 1 and tx.last_tx_s == 1.25
    tx.keepalive(1.3)
    got = FrameDecoder().feed(bytes(port.tx))
    assert [type(m) for m in got] == [Level, Heartbeat] and counters.heartbeats_sent == 1
