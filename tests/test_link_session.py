"""Session: the link's state machine, handshake, resets and timers (link_session.py)."""

from __future__ import annotations

from balancer_daemon.link_connection import Connection
from balancer_daemon.link_counters import LinkCounters
from balancer_daemon.link_events import EventLog
from balancer_daemon.link_session import LinkState, Session
from balancer_daemon.link_tx import Transmitter
from balancer_daemon.reconnect import ReconnectPolicy
from firmware_protocol import (PROTOCOL_VERSION, Ball, Boot, FrameDecoder, Heartbeat,
                               Hello, Identify, Servo)
from link_frames import identify  # tests/link_frames.py


class Port:
    in_waiting = 0

    def __init__(self):
        self.tx = bytearray()

    def read(self, n):
        return b""

    def write(self, data):
        self.tx += data
        return len(data)

    def close(self):
        pass


def ball(seq: int) -> Ball:
    return Ball(sensor_time_us=seq * 5000, x_m=0.0, y_m=0.0, ball_present=True, beam_count=16,
                seq=seq)


class Setup:
    def __init__(self, handshake_timeout_s=0.5, link_lost_after_s=0.2):
        self.port = Port()
        self.counters, self.events = LinkCounters(), EventLog()
        self.reconnect = ReconnectPolicy(0.05, 2.0)
        self.conn = Connection("loop://x", 115200, lambda url, baud: self.port, self.reconnect,
                               self.counters, self.events)
        self.tx = Transmitter(self.conn, self.counters, lambda now, exc: None, 0.25)
        self.session = Session(self.tx, self.conn, self.counters, self.events, self.reconnect,
                               handshake_timeout_s, link_lost_after_s)
        self.conn.open_if_due(0.0)
        self.events.drain()

    def sent(self) -> list[type]:
        out = [type(m) for m in FrameDecoder().feed(bytes(self.port.tx))]
        self.port.tx.clear()
        return out

    def kinds(self) -> list[str]:
        return [e.kind.value for e in self.events.drain()]


def test_hello_until_identify_matches_then_ready():
    s = Setup(handshake_timeout_s=0.5)
    se = s.session
    assert se.state is LinkState.CLOSED
    se.start(0.0)
    assert se.state is LinkState.HANDSHAKING and s.sent() == [Hello]
    se.run_timers(0.4)
    assert s.sent() == []
    se.run_timers(0.5)                                   # not answered in time: again
    assert s.sent() == [Hello] and s.counters.hellos_sent == 2
    assert se.accept(0.6, ball(1)) is False and s.counters.ignored_rx == 1   # not ours yet
    assert se.accept(0.7, identify(seq=2)) is True
    assert se.state is LinkState.READY and se.identify == identify(seq=2)
    assert s.counters.handshakes == 1 and s.kinds()[-1] == "ready"
    assert se.accept(0.71, ball(3)) is True and se.last_rx_s == 0.71


def test_a_firmware_of_another_protocol_is_refused_for_good():
    s = Setup()
    se = s.session
    se.start(0.0)
    assert se.accept(0.01, identify(protocol_version=PROTOCOL_VERSION + 1)) is False
    assert se.mismatch is not None and se.state is LinkState.CLOSED and s.conn.port is None
    assert s.kinds() == ["protocol_mismatch"]


def test_a_dropped_identify_of_another_version_is_a_mismatch_only_while_handshaking():
    frame = bytes([PROTOCOL_VERSION + 1, Identify.TYPE_ID, 0, 0])
    s = Setup()
    s.session.on_drop("version", frame)
    assert s.session.mismatch is None                    # closed: not a handshake answer
    s.session.start(0.0)
    s.session.on_drop("crc", frame)
    assert s.session.mismatch is None
    s.session.on_drop("version", frame)
    assert s.session.mismatch is not None


def test_boot_while_ready_is_a_reset_and_hello_goes_out_at_once():
    s = Setup()
    se = s.session
    se.start(0.0)
    se.accept(0.01, identify(seq=0))
    s.sent()
    assert se.accept(0.02, Boot(reset_cause=1, firmware_build=7, seq=0)) is True
    assert se.state is LinkState.HANDSHAKING and s.counters.firmware_resets == 1
    assert s.sent() == [Hello]
    assert se.accept(0.03, Boot(reset_cause=1, firmware_build=7, seq=0)) is False  # expected now
    assert s.counters.firmware_resets == 1 and s.sent() == [Hello]


def test_silence_while_ready_starts_over_and_a_quiet_host_keeps_the_link_alive():
    s = Setup(link_lost_after_s=0.2)
    se = s.session
    se.start(0.0)
    se.accept(0.0, identify(seq=0))
    s.sent()
    se.accept(0.1, ball(1))
    se.run_timers(0.3)                                   # 0.2 s of silence: not yet
    assert se.state is LinkState.READY and s.sent() == [Heartbeat]
    se.run_timers(0.31)
    assert se.state is LinkState.HANDSHAKING and s.counters.link_losses == 1
    assert s.sent() == [Hello] and s.kinds()[-1] == "link_lost"


def test_host_frames_echoed_back_are_ignored():
    s = Setup()
    s.session.start(0.0)
    s.session.accept(0.0, identify(seq=0))
    assert s.session.accept(0.1, Servo(0.0, 0.0)) is False and s.counters.ignored_rx == 1
    assert s.counters.frames_rx == 1
