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
