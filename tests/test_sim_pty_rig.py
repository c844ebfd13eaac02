"""The pty rig: a raw pty, and a truth log that says when the ball fell off."""

from __future__ import annotations

import os
import termios
import time

import pytest

from balancer_daemon.sim.faults import parse_faults
from balancer_daemon.sim.pty_rig import PtyRig, open_raw_pty
from balancer_daemon.sim.scenarios import World
from balancer_daemon.telemetry import read_truth as _read_truth


def test_pty_is_raw_on_both_ends():
    master, slave, path = open_raw_pty()
    try:
        assert path.startswith("/dev/pts/")
        for fd in (master, slave):
            lflag = termios.tcgetattr(fd)[3]
            assert not lflag & (termios.ICANON | termios.ECHO | termios.ISIG)
        os.write(master, b"\x00\x0d\x03\x11\xff")        # NUL, CR, ^C, XON: untouched
        assert os.read(slave, 16) == b"\x00\x0d\x03\x11\xff"
    finally:
        os.close(master)
        os.close(slave)


def test_truth_log_records_the_fall_in_scenario_time(tmp_path, cfg):
    world = World("roll-off", 1.0, initial=(0.049, 0.0, 0.5, 0.0))    # 1 mm from the edge, 0.5 m/s
    epoch = time.monotonic()
    rig = PtyRig(cfg, world, epoch)
    try:
        rig.run(duration_s=0.05)                         # real time, but only 50 ms of it
        path = tmp_path / "truth.csv"
        rig.write_truth(path)
    finally:
        rig.close()
    fell = rig.rig.fell_off_at
    assert fell is not None and fell == pytest.approx(0.002, abs=0.0015)
    rows = _read_truth(path, epoch)
    assert rows[0][3] and float(rows[0][3]) - epoch == pytest.approx(fell, abs=1e-9)
    assert rows[-1][1] > 0.05                            # frozen past the edge


def test_pty_rig_delivers_at_the_baud_rate(tmp_path, cfg):
    rig = PtyRig(cfg, World("still", 1.0), time.monotonic() + 1e3)   # scenario t < 0 for now
    try:
        rig._write(b"\x55" * 23)                        # a BALL-sized frame at firmware t = 0
        rig._flush(0.0019)
        os.set_blocking(rig.slave, False)
        with pytest.raises(BlockingIOError):
            os.read(rig.slave, 64)
        rig._flush(0.0021)                              # 230 bits at 115200 = 2.0 ms
        assert os.read(rig.slave, 64) == b"\x55" * 23
    finally:
        rig.close()


def test_pty_rig_disconnect_removes_the_device_and_returns_a_new_one(tmp_path, cfg):
    link = tmp_path / "rig"
    rig = PtyRig(cfg, World("still", 1.0), time.monotonic(), faults=parse_faults("disconnect=1+1"),
                 link=link)
    try:
        first = os.readlink(link)
        assert first == rig.path
        rig._disconnect(True)
        assert not link.exists() and not link.is_symlink() and rig.unplugged
        rig._write(b"nobody hears this")
        assert len(rig.to_host) == 0
        rig._disconnect(False)
        assert os.readlink(link) == rig.path and not rig.unplugged
        os.write(rig.slave, b"hi")
        assert os.read(rig.master, 8) == b"hi"
    finally:
        rig.close()
    assert not link.is_symlink()
