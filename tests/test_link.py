"""Serial link: handshake, mismatch refusal, resets, counters, silence, and surviving the cable.

Time is a fake clock advanced by the test; nothing sleeps.  The cable is either an in-memory
fake port or a real pty (raw on both ends) behind a symlink that is unplugged and replugged.
"""

from __future__ import annotations

import errno
import os
import select
import tty

import pytest
import serial

from balancer_daemon.link import (
    KEEPALIVE_S,
    TX_QUEUE_LIMIT_BYTES,
    Link,
    LinkEvent,
    LinkState,
    ProtocolMismatch,
)
from firmware_protocol import (
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Ball,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Servo,
    Status,
    crc16,
    encode,
)
from cobs import cobs
from link_frames import identify  # tests/link_frames.py


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def sleep_until(self, t: float) -> None:  # for wait_ready: virtual time, no sleeping
        self.t = max(self.t, t)


class FakePort:
    """The part of serial.Serial the link uses, in memory, with injectable failures."""

    def __init__(self):
        self.rx = bytearray()  # bytes the "firmware" sent, waiting for the link
        self.tx = bytearray()  # bytes the link wrote
        self.is_open = True
        self.fail: BaseException | None = None  # raised by every call when set
        self.write_limit: int | None = None  # accept at most this many bytes per write
        self.write_timeout = False

    @property
    def in_waiting(self) -> int:
        if self.fail:
            raise self.fail
        return len(self.rx)

    def read(self, size: int = 1) -> bytes:
        if self.fail:
            raise self.fail
        data = bytes(self.rx[:size])
        del self.rx[:size]
        return data

    def write(self, data: bytes) -> int:
        if self.fail:
            raise self.fail
        if self.write_timeout:
            raise serial.SerialTimeoutException("Write timeout")
        n = len(data) if self.write_limit is None else min(self.write_limit, len(data))
        self.tx += data[:n]
        return n

    def close(self) -> None:
        self.is_open = False
        if self.fail:
            raise self.fail


class QueuedPort(FakePort):
    """A port that reports its OS output queue (like a real tty)."""

    queued = 0

    @property
    def out_waiting(self) -> int:
        return self.queued


class Rig:
    """A fake firmware behind a FakePort: decodes what the link wrote, can answer."""

    def __init__(self):
        self.ports: list[FakePort] = []
        self.open_error: BaseException | None = None
        self.decoder = FrameDecoder()
        self.seq = 0
        self.port_cls = FakePort

    def opener(self, url: str, baudrate: int) -> FakePort:
        if self.open_error is not None:
            raise self.open_error
        port = self.port_cls()
        self.ports.append(port)
        self.decoder = FrameDecoder()
        return port

    @property
    def port(self) -> FakePort:
        return self.ports[-1]

    def received(self) -> list:
        out = self.decoder.feed(bytes(self.port.tx))
        self.port.tx.clear()
        return out

    def send(self, *messages, seq: int | None = None) -> None:
        for m in messages:
            if seq is not None:
                self.seq = seq
            self.port.rx += encode(m, seq=self.seq)
            self.seq = (self.seq + 1) & 0xFFFF
            seq = None


def make(clock=None, rig=None, **kwargs):
    clock = clock or FakeClock()
    rig = rig or Rig()
    link = Link("fake://rig", clock=clock, opener=rig.opener, **kwargs)
    return link, rig, clock


def ready_link(**kwargs):
    link, rig, clock = make(**kwargs)
    link.poll(clock.now())
    assert [type(m) for m in rig.received()] == [Hello]
    rig.send(identify())
    msgs = link.poll(clock.advance(0.001))
    assert link.state == "ready" and msgs == [identify(seq=msgs[0].seq)]
    link.drain_events()
    return link, rig, clock


def kinds(link) -> list[str]:
    return [e.kind for e in link.drain_events()]


# --- construction ------------------------------------------------------------------------


def test_keyword_names_match_the_serial_config_section():
    link = Link(url="loop://", baudrate=57600, link_lost_after_s=0.3, handshake_timeout_s=0.4,
                reconnect_min_s=0.1, reconnect_max_s=1.0, clock=FakeClock())
    assert (link.baudrate, link.link_lost_after_s, link.handshake_timeout_s,
            link.reconnect_min_s, link.reconnect_max_s) == (57600, 0.3, 0.4, 0.1, 1.0)
    assert link.state == LinkState.CLOSED == "closed" and not link.is_open


@pytest.mark.parametrize("kwargs", [dict(link_lost_after_s=0), dict(handshake_timeout_s=-1),
                                    dict(reconnect_min_s=float("nan")),
                                    dict(reconnect_min_s=3.0, reconnect_max_s=2.0)])
def test_bad_settings_are_refused_at_construction(kwargs):
    with pytest.raises(ValueError, match="Link"):
        Link("loop://", clock=FakeClock(), **kwargs)


# --- handshake -----------------------------------------------------------------------------


def test_first_poll_opens_and_sends_delimiter_then_hello():
    link, rig, clock = make()
    assert link.poll(clock.now()) == []
    assert link.state == "handshaking"
    assert bytes(rig.port.tx) == b"\x00" + encode(Hello(), seq=0)
    assert kinds(link) == ["opened"]


def test_identify_completes_the_handshake_and_is_returned():
    link, rig, clock = make()
    link.poll(clock.now())
    rig.send(identify())
    (msg,) = link.poll(clock.advance(0.002))
    assert isinstance(msg, Identify) and link.identify == msg
    assert link.state == "ready" and link.counters.handshakes == 1
    (event,) = link.drain_events()[-1:]
    assert event.kind == "ready" and "0x00010203" in str(event)


def test_hello_is_resent_until_answered_and_retries_are_reported_sparsely():
    link, rig, clock = make(handshake_timeout_s=0.5)
    link.poll(clock.now())
    rig.received()
    link.poll(clock.advance(0.49))
    assert rig.received() == []
    hellos = 0
    for _ in range(16):
        link.poll(clock.advance(0.5))
        hellos += sum(isinstance(m, Hello) for m in rig.received())
    assert hellos == 16 and link.counters.hellos_sent == 17
    retries = [e for e in link.drain_events() if e.kind == "handshake_retry"]
    assert [e.detail.split()[3] for e in retries] == ["1", "3", "7", "15"]


def test_messages_before_identify_are_not_returned():
    link, rig, clock = make()
    link.poll(clock.now())
    rig.send(Ball(1, 0.01, 0.0, True, 2), Status(False, False, True, 0, 0))
    assert link.poll(clock.advance(0.001)) == []
    assert link.counters.ignored_rx == 2 and link.state == "handshaking"


def test_messages_while_ready_are_returned_in_order():
    link, rig, clock = ready_link()
    sent = [Ball(10, 0.01, -0.02, True, 3), Status(False, False, False, 0, 0), Ball(20, 0, 0, False, 0)]
    rig.send(*sent)
    got = link.poll(clock.advance(0.005))
    assert [type(m) for m in got] == [Ball, Status, Ball]
    assert got[0].x_m == 0.01 and got[0].y_m == -0.02 and got[2].ball_present is False


@pytest.mark.parametrize("changes, expected", [
    (dict(protocol_version=PROTOCOL_VERSION + 1),
     f"expected protocol version {PROTOCOL_VERSION} schema 0x{SCHEMA_HASH:08X}, "
     f"got version {PROTOCOL_VERSION + 1} schema 0x{SCHEMA_HASH:08X}"),
    (dict(schema_hash=0x12345678),
     f"expected protocol version {PROTOCOL_VERSION} schema 0x{SCHEMA_HASH:08X}, "
     f"got version {PROTOCOL_VERSION} schema 0x12345678"),
])
def test_protocol_mismatch_is_refused_with_expected_vs_got(changes, expected):
    link, rig, clock = make()
    link.poll(clock.now())
    rig.send(identify(**changes))
    with pytest.raises(ProtocolMismatch) as info:
        link.poll(clock.advance(0.001))
    assert expected in str(info.value) and "\n" not in str(info.value)
    assert link.state == "closed" and not rig.port.is_open
    assert "protocol_mismatch" in kinds(link)
    with pytest.raises(ProtocolMismatch):  # and it stays refused: never reopens
        link.poll(clock.advance(10.0))
    assert len(rig.ports) == 1
    assert link.send(Level()) is False


def test_identify_of_another_header_version_is_a_mismatch_too():
    link, rig, clock = make()
    link.poll(clock.now())
    body = bytes([PROTOCOL_VERSION + 1, Identify.TYPE_ID, 0, 0, 3]) + b"abc"
    rig.port.rx += cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"
    with pytest.raises(ProtocolMismatch, match=f"got version {PROTOCOL_VERSION + 1} schema unknown"):
        link.poll(clock.advance(0.001))


def test_other_version_frames_that_are_not_identify_are_only_counted():
    link, rig, clock = make()
    link.poll(clock.now())
    body = bytes([PROTOCOL_VERSION + 1, Ball.TYPE_ID, 0, 0, 0])
    rig.port.rx += cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"
    assert link.poll(clock.advance(0.001)) == []
    assert link.counters.dropped["version"] == 1 and link.mismatch is None


# --- resets ---------------------------------------------------------------------------------


def test_boot_while_ready_is_a_firmware_reset_and_rehandshakes_at_once():
    link, rig, clock = ready_link()
    rig.received()
    rig.send(Boot(reset_cause=2, firmware_build=7), seq=0)
    msgs = link.poll(clock.advance(0.001))
    assert [type(m) for m in msgs] == [Boot]
    assert link.state == "handshaking" and link.counters.firmware_resets == 1
    events = link.drain_events()
    assert [e.kind for e in events] == ["firmware_reset"] and "reset cause 2" in str(events[0])
    assert [type(m) for m in rig.received()] == [Hello]  # no wait for the resend timer
    rig.send(identify())
    assert isinstance(link.poll(clock.advance(0.001))[0], Identify) and link.state == "ready"


def test_boot_during_handshake_is_expected_and_answered_with_hello():
    link, rig, clock = make()
    link.poll(clock.now())
    rig.received()
    link.drain_events()
    rig.send(Boot(reset_cause=2), seq=0)  # e.g. DTR reset the board when we opened it
    assert link.poll(clock.advance(0.001)) == []
    assert kinds(link) == ["boot"] and link.counters.firmware_resets == 0
    assert [type(m) for m in rig.received()] == [Hello]


# --- counters -------------------------------------------------------------------------------


def test_sequence_gaps_are_counted():
    link, rig, clock = ready_link()  # IDENTIFY had seq 0
    for seq in (1, 2, 5, 6):  # 3 and 4 lost
        rig.send(Ball(seq, 0, 0, False, 0), seq=seq)
    link.poll(clock.advance(0.01))
    assert link.counters.seq_gaps == 2 and link.counters.seq_anomalies == 0


def test_sequence_wrap_is_not_a_gap_and_gaps_across_it_count():
    link, rig, clock = make()
    link.poll(clock.now())
    rig.send(identify(), seq=65533)
    link.poll(clock.advance(0.001))
    for seq in (65534, 65535, 0, 1):
        rig.send(Ball(seq, 0, 0, False, 0), seq=seq)
    link.poll(clock.advance(0.01))
    assert link.counters.seq_gaps == 0
    rig.send(Ball(0, 0, 0, False, 0), seq=4)  # 2 and 3 lost
    link.poll(clock.advance(0.01))
    assert link.counters.seq_gaps == 2


def test_sequence_continuity_from_identify_has_no_gap():
    link, rig, clock = ready_link()
    rig.send(*[Ball(i, 0, 0, False, 0) for i in range(50)])  # continues the rig's counter
    link.poll(clock.advance(0.01))
    assert link.counters.seq_gaps == 0 and link.counters.frames_rx == 51
    rig.send(Ball(0, 0, 0, False, 0), seq=rig.seq - 3)  # backwards: an anomaly, not a gap
    link.poll(clock.advance(0.01))
    assert link.counters.seq_gaps == 0 and link.counters.seq_anomalies == 1


def test_garbage_and_crc_errors_are_counted_and_never_raise():
    link, rig, clock = ready_link()
    frame = bytearray(encode(Ball(1, 0, 0, False, 0), seq=rig.seq))
    frame[3] ^= 0x04
    rig.port.rx += b"\x00" + bytes(frame) + bytes(range(256)) * 4 + b"\x00"
    rig.send(Ball(2, 0.001, 0, True, 1))
    msgs = link.poll(clock.advance(0.005))
    assert [m.sensor_time_us for m in msgs] == [2]
    assert link.counters.crc_errors >= 1 and link.counters.dropped_total >= 2
    assert link.counters.as_dict()["crc_errors"] == link.counters.crc_errors


def test_echoed_host_frames_are_ignored():
    link, rig, clock = ready_link()
    rig.port.rx += encode(Servo(0.1, 0.1)) + encode(Hello())
    assert link.poll(clock.advance(0.001)) == []
    assert link.counters.ignored_rx == 2


# --- silence, keepalive, sending -----------------------------------------------------------------


def test_silence_while_ready_is_link_lost_and_rehandshakes():
    link, rig, clock = ready_link(link_lost_after_s=0.2)
    rig.received()
    for _ in range(30):  # frames every 10 ms: never lost
        rig.send(Ball(0, 0, 0, False, 0))
        link.poll(clock.advance(0.01))
    assert link.state == "ready"
    link.poll(clock.advance(0.19))
    assert link.state == "ready"  # within the limit: not yet silence
    link.poll(clock.advance(0.02))
    assert link.state == "handshaking" and link.counters.link_losses == 1
    assert "link_lost" in kinds(link)
    assert Hello in [type(m) for m in rig.received()]


def test_backlog_read_after_a_stall_is_not_silence():
    link, rig, clock = ready_link(link_lost_after_s=0.2)
    rig.send(*[Ball(i, 0, 0, False, 0) for i in range(100)])  # arrived while we stalled
    assert len(link.poll(clock.advance(0.5))) == 100
    assert link.state == "ready"


def test_keepalive_heartbeat_when_nothing_else_is_sent():
    link, rig, clock = ready_link()
    rig.received()
    rig.send(Ball(0, 0, 0, False, 0))
    link.poll(clock.advance(KEEPALIVE_S / 2))
    assert rig.received() == []
    rig.send(Ball(0, 0, 0, False, 0))
    link.poll(clock.advance(KEEPALIVE_S / 2))
    assert [type(m) for m in rig.received()] == [Heartbeat]


def test_servo_is_numbered_by_the_link_and_refused_unless_ready():
    link, rig, clock = make()
    assert link.send(Servo(0.1, 0.0)) is False  # closed
    link.poll(clock.now())
    assert link.send(Servo(0.1, 0.0)) is False and link.counters.tx_refused == 2
    assert link.send(Level()) is True  # always allowed once open
    rig.send(identify())
    link.poll(clock.advance(0.001))
    assert link.send(Servo(0.1, -0.2, seq=999)) is True
    sent = rig.received()
    assert [type(m) for m in sent] == [Hello, Level, Servo]
    assert [m.seq for m in sent] == [0, 1, 2]
    assert sent[-1] == Servo(0.1, -0.2, seq=2)


def test_send_refuses_bad_values_and_wrong_direction_loudly():
    link, rig, clock = ready_link()
    with pytest.raises(ValueError, match="not finite"):
        link.send(Servo(float("nan"), 0.0))
    with pytest.raises(TypeError):
        link.send(Ball(0, 0, 0, False, 0))
    assert rig.port.is_open


def test_full_os_queue_drops_instead_of_blocking():
    rig = Rig()
    rig.port_cls = QueuedPort
    link, rig, clock = ready_link(rig=rig)
    rig.received()
    rig.port.queued = TX_QUEUE_LIMIT_BYTES + 1
    assert link.send(Servo(0.1, 0.1)) is False and link.counters.tx_dropped == 1
    rig.port.queued = 0
    assert link.send(Servo(0.1, 0.1)) is True
    assert [type(m) for m in rig.received()] == [Servo]


@pytest.mark.parametrize("fault", ["partial", "timeout"])
def test_a_cut_frame_is_followed_by_a_delimiter(fault):
    link, rig, clock = ready_link()
    rig.received()
    if fault == "partial":
        rig.port.write_limit = 5
    else:
        rig.port.write_timeout = True
    assert link.send(Servo(0.1, 0.1)) is False
    rig.port.write_limit, rig.port.write_timeout = None, False
    assert link.send(Servo(0.2, 0.2)) is True
    assert rig.port.tx.endswith(b"\x00" + encode(Servo(0.2, 0.2), seq=2))
    assert [m.phi_x_rad for m in rig.received()] == [0.2]


# --- surviving the cable (fake port) --------------------------------------------------------


@pytest.mark.parametrize("error", [
    serial.SerialException("device reports readiness to read but returned no data"),
    OSError(errno.EIO, "Input/output error"),
    OSError(errno.ENODEV, "No such device"),
    OSError(errno.EBADF, "Bad file descriptor"),
])
def test_device_errors_never_escape_and_reconnect_with_backoff(error):
    link, rig, clock = ready_link(reconnect_min_s=0.05, reconnect_max_s=0.4)
    link.reconnect.quick_window_s = 0.2    # quick retries for 0.2 s, then the backoff
    rig.port.fail = error
    assert link.poll(clock.advance(0.001)) == []
    assert link.state == "closed" and link.counters.device_errors == 1
    assert link.send(Level()) is False  # no raise while closed
    assert kinds(link) == ["device_lost"]
    rig.open_error = serial.SerialException("[Errno 2] could not open port")
    attempts = []
    for _ in range(400):  # 4 s in 10 ms steps
        link.poll(clock.advance(0.01))
        if any(e.kind == "reconnect_attempt" for e in link.drain_events()):
            attempts.append(round(clock.now(), 3))
    gaps = [round(b - a, 2) for a, b in zip(attempts, attempts[1:])]
    # every reconnect_min_s while just vanished, then doubling, capped at reconnect_max_s
    assert gaps[:3] == [0.05, 0.05, 0.05] and gaps[4:8] == [0.1, 0.2, 0.4, 0.4]
    assert link.counters.open_failures == len(attempts)
    rig.open_error = None
    for _ in range(50):
        link.poll(clock.advance(0.01))
        if link.state == "handshaking":
            break
    assert link.state == "handshaking" and len(rig.ports) == 2
    rig.send(identify())
    link.poll(clock.advance(0.001))
    assert link.state == "ready" and link.counters.handshakes == 2


def test_write_error_is_a_device_loss_not_an_exception():
    link, rig, clock = ready_link()
    rig.port.fail = OSError(errno.EIO, "Input/output error")
    assert link.send(Servo(0.0, 0.0)) is False
    assert link.state == "closed" and link.counters.device_errors == 1


def test_backoff_resets_after_a_successful_handshake():
    link, rig, clock = ready_link(reconnect_min_s=0.05, reconnect_max_s=2.0)
    for _ in range(3):
        rig.port.fail = OSError(errno.EIO, "gone")
        link.poll(clock.advance(0.001))
        link.poll(clock.advance(0.049))
        assert link.state == "closed"
        link.poll(clock.advance(0.002))  # reconnect_min_s later: reopened at once
        assert link.state == "handshaking"
        rig.send(identify())
        link.poll(clock.advance(0.001))
        assert link.state == "ready"


def test_an_invalid_url_is_an_open_failure_not_a_crash():
    clock = FakeClock()
    link = Link("nosuchscheme://x", clock=clock)
    assert link.poll(clock.now()) == []
    (event,) = link.drain_events()
    assert event.kind == "open_failed" and "nosuchscheme" in event.detail


def test_loop_url_opens_and_ignores_its_own_echo():
    clock = FakeClock()
    link = Link("loop://", clock=clock)
    for _ in range(3):
        link.poll(clock.advance(0.01))
    assert link.state == "handshaking" and link.counters.ignored_rx >= 1
    link.close()


def test_level_and_close_sends_level_and_stays_closed():
    link, rig, clock = ready_link()
    rig.received()
    link.level_and_close()
    assert [type(m) for m in rig.received()] == [Level]
    assert link.state == "closed" and not rig.port.is_open
    assert link.poll(clock.advance(10.0)) == [] and len(rig.ports) == 1
    assert kinds(link) == ["closed"]


def test_wait_ready_in_virtual_time():
    clock = FakeClock()
    rig = Rig()
    link = Link("fake://rig", clock=clock, opener=rig.opener)
    assert link.wait_ready(0.05) is False  # nobody answers
    rig.send(identify())
    assert link.wait_ready(0.05) is True


def test_events_are_human_readable_and_bounded():
    link, rig, clock = make()
    rig.open_error = OSError(errno.ENOENT, "No such file or directory")
    for _ in range(2000):
        link.poll(clock.advance(0.05))
    events = link.drain_events()
    assert 0 < len(events) <= 256
    assert all(isinstance(e, LinkEvent) and str(e).startswith(e.kind + ": ") for e in events)


# --- surviving the cable (a real pty) ---------------------------------------------------------


class PtyFirmware:
    """A fake firmware on a pty master: answers HELLO with IDENTIFY, sends what it is told."""

    def __init__(self, master: int):
        self.master = master
        self.decoder = FrameDecoder()
        self.seq = 0
        self.received: list = []

    def send(self, message) -> None:
        os.write(self.master, encode(message, seq=self.seq))
        self.seq = (self.seq + 1) & 0xFFFF

    def pump(self, wait_s: float = 0.0) -> None:
        readable, _, _ = select.select([self.master], [], [], wait_s)
        if not readable:
            return
        for msg in self.decoder.feed(os.read(self.master, 4096)):
            self.received.append(msg)
            if isinstance(msg, Hello):
                self.send(identify())


class PtyRig:
    """A pty pair behind a stable symlink: plug/unplug like a USB device."""

    def __init__(self, path):
        self.path = path
        self.master = self.slave = None

    def plug(self) -> PtyFirmware:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)  # raw on both ends: a cooked pty mangles binary frames
        tty.setraw(self.slave)
        tmp = self.path.with_name(self.path.name + ".new")
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.path)
        return PtyFirmware(self.master)

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        os.unlink(self.path)  # the device node vanishes, as /dev/ttyACM0 does
        self.master = self.slave = None

    def close(self) -> None:
        if self.master is not None:
            self.unplug()


def drive(link, firmware, clock, until, steps: int = 200, dt: float = 0.005):
    """Alternate firmware and link until ``until()``; bounded by steps, not by wall time."""
    for _ in range(steps):
        if firmware is not None:
            firmware.pump(wait_s=0.002)
        link.poll(clock.advance(dt))
        if until():
            return True
    return False


@pytest.fixture
def pty_rig(tmp_path):
    rig = PtyRig(tmp_path / "rig")
    yield rig
    rig.close()


def test_pty_handshake_frames_and_unplug_replug(pty_rig):
    clock = FakeClock()
    firmware = pty_rig.plug()
    link = Link(str(pty_rig.path), clock=clock, reconnect_min_s=0.05, reconnect_max_s=0.4)
    try:
        assert drive(link, firmware, clock, lambda: link.state == "ready")
        got = []
        for i in range(20):
            firmware.send(Ball(i * 5000, 0.001 * i, -0.001 * i, True, 2))
            got += [m for m in link.poll(clock.now()) if isinstance(m, Ball)]
        for _ in range(100):  # bytes cross a pty in microseconds; bounded by count anyway
            if len(got) >= 20:
                break
            select.select([], [], [], 0.001)
            got += [m for m in link.poll(clock.now()) if isinstance(m, Ball)]
        # frames written one by one may be read together; all must arrive, in order
        assert [m.sensor_time_us for m in got] == [i * 5000 for i in range(20)]
        assert link.counters.seq_gaps == 0

        pty_rig.unplug()
        assert drive(link, None, clock, lambda: link.state == "closed", steps=5)
        assert link.counters.device_errors == 1
        # while unplugged: reopen attempts fail quietly, with backoff
        assert not drive(link, None, clock, lambda: link.state != "closed", steps=100, dt=0.01)
        assert link.counters.open_failures >= 3

        firmware = pty_rig.plug()
        assert drive(link, firmware, clock, lambda: link.state == "ready", steps=300)
        assert link.counters.opens == 2 and link.counters.handshakes == 2
        kinds_seen = [e.kind for e in link.drain_events()]
        for kind in ("opened", "ready", "device_lost", "reconnect_attempt", "open_failed"):
            assert kind in kinds_seen
        assert kinds_seen.index("device_lost") < len(kinds_seen) - 1 - kinds_seen[::-1].index("ready")
        firmware.send(Ball(1, 0.0, 0.0, False, 0))
        assert drive(link, None, clock, lambda: link.counters.frames_rx >= 23, steps=50, dt=0.0)
    finally:
        link.level_and_close()


def test_pty_hangup_of_the_firmware_side_only(pty_rig):
    """The master closes but the device node stays: reads fail with EIO, link survives."""
    clock = FakeClock()
    firmware = pty_rig.plug()
    link = Link(str(pty_rig.path), clock=clock)
    try:
        assert drive(link, firmware, clock, lambda: link.state == "ready")
        os.close(pty_rig.master)
        pty_rig.master = os.open(os.devnull, os.O_RDONLY)  # keep close() in the fixture simple
        assert drive(link, None, clock, lambda: link.state == "closed", steps=50)
        assert link.counters.device_errors >= 1
    finally:
        link.close()
