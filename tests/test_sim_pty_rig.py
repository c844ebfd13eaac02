"""The pty rig: a raw pty, and a truth log that says when the ball fell off."""

from __future__ import annotations

import os
import termios
import time

import pytest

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
