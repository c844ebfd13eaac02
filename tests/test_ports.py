"""Port faults: each says what is wrong in one line and whether waiting can help."""

from __future__ import annotations

import errno
import os

import pytest
import serial

from balancer_daemon.link import open_serial
from balancer_daemon.ports import PortFault, probe


def _fault(url, opener=open_serial) -> PortFault:
    with pytest.raises(PortFault) as exc:
        probe(url, 115200, opener)
    assert "\n" not in str(exc.value)
    return exc.value


def test_missing_device_is_waited_for(tmp_path):
    f = _fault(str(tmp_path / "balancer"))
    assert (f.kind, f.retry) == ("missing", True)
    assert "no such device" in str(f) and "70-balancer.rules" in str(f)


def test_a_dangling_symlink_is_a_missing_device(tmp_path):
    link = tmp_path / "balancer"
    link.symlink_to("/dev/pts/999999")          # udev's name of an unplugged rig
    assert _fault(str(link)).kind == "missing"


@pytest.mark.parametrize("what, make", [
    ("a directory", lambda p: p.mkdir()),
    ("a regular file", lambda p: p.write_text("x")),
    ("a FIFO", lambda p: os.mkfifo(p)),
])
def test_non_devices_are_fatal(what, make, tmp_path):
    p = tmp_path / "port"
    make(p)
    f = _fault(str(p))
    assert (f.kind, f.retry) == ("not_a_tty", False)
    assert f"is {what}, not a serial device" in str(f)


def test_a_character_device_that_is_no_tty_is_fatal():
    f = _fault("/dev/null")
    assert (f.kind, f.retry) == ("not_a_tty", False) and "not a tty" in str(f)


def test_a_locked_port_is_fatal():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    holder = serial.Serial(path, exclusive=True)
    try:
        f = _fault(path)
    finally:
        holder.close()
        os.close(master)
        os.close(slave)
    assert (f.kind, f.retry) == ("locked", False)
    assert str(f) == f"another balancer holds {path}"


def test_an_unlocked_pty_opens():
    master, slave = os.openpty()
    try:
        port = probe(os.ttyname(slave), 115200, open_serial)
        assert port.is_open
        port.close()
    finally:
        os.close(master)
        os.close(slave)


def _raising(exc):
    def opener(url, baud):
        raise exc
    return opener


def test_permission_denied_from_the_open_is_waited_for_and_names_the_group():
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        f = _fault(path, _raising(serial.SerialException(errno.EACCES, "could not open port")))
    finally:
        os.close(master)
        os.close(slave)
    assert (f.kind, f.retry) == ("permission", True)
    assert "group '" in str(f) and "udev rule" in str(f)


def test_url_faults():
    assert _fault("nosuch://x").kind == "bad_url"
    f = _fault("loop://", _raising(serial.SerialException(errno.EIO, "I/O error")))
    assert (f.kind, f.retry) == ("error", True)
    assert _fault("socket://x", _raising(serial.SerialException(errno.EBUSY, "busy"))).kind == "locked"
