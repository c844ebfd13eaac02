"""sd_notify without libsystemd, against a fake notify socket; the watchdog feeder."""

from __future__ import annotations

import os
import socket

import pytest

from balancer_daemon.notify import Notifier, WatchdogFeeder, watchdog_period_s


@pytest.fixture
def fake_socket(tmp_path):
    """A datagram socket standing in for systemd's; yields (address, receive())."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.setblocking(False)

    def receive() -> list[str]:
        out = []
        while True:
            try:
                out.append(sock.recv(4096).decode())
            except BlockingIOError:
                return out

    yield str(path), receive
    sock.close()


def test_messages_arrive_as_systemd_reads_them(fake_socket):
    address, receive = fake_socket
    n = Notifier(env={"NOTIFY_SOCKET": address})
    assert n.enabled
    assert n.ready("LEVEL; link ready")
    assert n.status("BALANCING: ball acquired")
    assert n.watchdog()
    assert n.stopping()
    assert receive() == ["READY=1\nSTATUS=LEVEL; link ready", "STATUS=BALANCING: ball acquired",
                         "WATCHDOG=1", "STOPPING=1"]
    assert n.sent == 4 and n.failures == 0


def test_abstract_socket_address():
    name = f"balancer-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    try:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_without_notify_socket_nothing_is_sent():
    n = Notifier(env={})
    assert not n.enabled
    assert not n.ready() and not n.status("x") and not n.watchdog() and not n.stopping()
    assert n.sent == 0 and n._sock is None      # not even a socket is made


def test_a_status_cannot_smuggle_in_another_assignment(fake_socket):
    address, receive = fake_socket
    n = Notifier(env={"NOTIFY_SOCKET": address})
    n.status("bad\nREADY=1")
    assert receive() == ["STATUS=bad READY=1"]


def test_repeated_status_is_sent_once(fake_socket):
    address, receive = fake_socket
    n = Notifier(env={"NOTIFY_SOCKET": address})
    for _ in range(3):
        n.status("LEVEL: handshake complete")
    n.status("BALANCING: ball acquired")
    assert receive() == ["STATUS=LEVEL: handshake complete", "STATUS=BALANCING: ball acquired"]


def test_a_vanished_supervisor_never_raises(tmp_path):
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert not n.watchdog()
    assert n.failures == 1


def test_watchdog_period_from_the_environment():
    assert watchdog_period_s({}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "3000000"}) == 3.0
    assert watchdog_period_s({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "42"}, pid=42) == 3.0
    assert watchdog_period_s({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "42"}, pid=43) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "soon"}) is None


class _Recorder(Notifier):
    def __init__(self):
        super().__init__(env={})
        self.pings: list[float] = []
        self.now = 0.0

    def watchdog(self) -> bool:
        self.pings.append(self.now)
        return True


def test_feeder_pings_at_half_the_timeout_while_ticks_are_on_time():
    rec = _Recorder()
    feeder = WatchdogFeeder(rec, timeout_s=2.0, max_gap_s=0.01)
    for k in range(1001):                        # 5 s of 200 Hz ticks
        rec.now = k * 0.005
        feeder.tick(rec.now)
    assert rec.pings == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert feeder.pings == 6 and feeder.late_ticks == 0


def test_feeder_stops_while_the_loop_stalls_and_resumes_on_time():
    rec = _Recorder()
    feeder = WatchdogFeeder(rec, timeout_s=2.0, max_gap_s=0.01)
    times = [k * 0.005 for k in range(200)]                  # 0 .. 0.995 s on time
    times += [4.0 + k * 0.005 for k in range(400)]           # stalled 3 s, then on time
    for t in times:
        rec.now = t
        feeder.tick(t)
    assert feeder.late_ticks == 1
    assert not [p for p in rec.pings if 0.995 < p < 4.0]     # nothing while stalled
    # the late tick at 4.0 s itself did not ping: only the next, on-time one did
    assert rec.pings == pytest.approx([0.0, 4.005, 5.005])


def test_feeder_starved_loop_never_pings():
    rec = _Recorder()
    feeder = WatchdogFeeder(rec, timeout_s=2.0, max_gap_s=0.01)
    for k in range(100):
        rec.now = k * 0.05                       # every tick 50 ms late
        feeder.tick(rec.now)
    assert rec.pings == [0.0]                    # only the first tick (nothing to compare)
    assert feeder.late_ticks == 99


def test_feeder_refuses_a_nonsense_timeout():
    with pytest.raises(ValueError):
        WatchdogFeeder(_Recorder(), timeout_s=0.0, max_gap_s=0.01)
