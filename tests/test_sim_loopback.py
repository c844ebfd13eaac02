"""The in-process cable used by lock-step runs."""

import pytest
import serial

from balancer_daemon.sim.loopback import loopback_pair


def test_bytes_cross_in_both_directions_in_order():
    host, dev = loopback_pair()
    host.write(b"\x01\x02")
    host.write(b"\x03")
    assert dev.in_waiting == 3
    assert dev.read(2) == b"\x01\x02"
    assert dev.read(10) == b"\x03"
    dev.write(b"abc")
    assert host.read_all() == b"abc"
    assert host.in_waiting == 0


def test_unplug_raises_like_a_pulled_cable_and_replug_recovers():
    host, dev = loopback_pair()
    dev.write(b"stale")
    host.unplug()
    with pytest.raises(serial.SerialException):
        host.in_waiting
    with pytest.raises(serial.SerialException):
        host.write(b"x")
    dev.write(b"lost")          # nobody is there to receive it
    host.replug()
    assert host.in_waiting == 0
    dev.write(b"new")
    assert host.read_all() == b"new"


def test_closed_end_refuses_io():
    host, _dev = loopback_pair()
    host.close()
    with pytest.raises(serial.SerialException):
        host.read(1)


# --------------------------------------------------------------------------- the timed cable

from balancer_daemon.clock import VirtualClock  # noqa: E402
from balancer_daemon.sim.faults import FaultInjector, parse_faults  # noqa: E402
from balancer_daemon.sim.loopback import Cable  # noqa: E402


def test_timed_cable_delivers_at_the_baud_rate_both_ways():
    clock = VirtualClock(0.0)
    cable = Cable(clock.now, baudrate=115200)
    host = cable.open("loop://", 115200)
    cable.device_write(b"x" * 23, 0.0)
    cable.deliver_to_host(0.0019)
    assert host.in_waiting == 0
    assert cable.next_to_host_s == pytest.approx(230 / 115200, abs=1e-6)
    cable.deliver_to_host(0.0021)
    assert host.read_all() == b"x" * 23
    clock.sleep_until(0.01)
    host.write(b"abc")
    assert cable.take_for_device(0.01) == []
    [(t, data)] = cable.take_for_device(0.011)
    assert data == b"abc" and t == pytest.approx(0.01 + 30 / 115200, abs=1e-6)


def test_unplugged_cable_cannot_be_opened_and_loses_what_was_in_flight():
    clock = VirtualClock(0.0)
    cable = Cable(clock.now, baudrate=115200)
    host = cable.open()
    cable.device_write(b"lost", 0.0)
    cable.set_unplugged(True)
    with pytest.raises(serial.SerialException):
        host.in_waiting
    with pytest.raises(serial.SerialException):
        cable.open("loop://rig")
    cable.device_write(b"nobody", 0.001)
    cable.set_unplugged(False)
    host = cable.open()
    cable.deliver_to_host(1.0)
    assert host.in_waiting == 0 and cable.opens == 2


def test_cable_faults_drop_frames_in_both_directions():
    clock = VirtualClock(0.0)
    inj = FaultInjector(parse_faults("drop=1"), seed=0)
    cable = Cable(clock.now, faults=inj)
    host = cable.open()
    cable.device_write(b"frame\x00", 0.0)
    host.write(b"cmd\x00")
    cable.deliver_to_host(1.0)
    assert host.in_waiting == 0 and cable.take_for_device(1.0) == []
    assert inj.counts.by_direction == {"to_host": 1, "to_device": 1}
