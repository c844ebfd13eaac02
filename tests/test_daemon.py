"""`balancer run`: the production wiring against a pty rig; refusal on a protocol mismatch."""

from __future__ import annotations

import csv
import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

from balancer_daemon import cli
from firmware_protocol import PROTOCOL_VERSION, FrameDecoder, Hello, Identify, Servo, encode

REPO = Path(__file__).resolve().parents[1]


def _fake_firmware(master: int, stop: threading.Event, seen: list, schema_hash: int) -> None:
    """Answers every HELLO with an IDENTIFY carrying ``schema_hash``; records what came."""
    dec = FrameDecoder()
    while not stop.is_set():
        r, _, _ = select.select([master], [], [], 0.01)
        if not r:
            continue
        try:
            data = os.read(master, 4096)
        except OSError:
            return
        for msg in dec.feed(data):
            seen.append(msg)
            if isinstance(msg, Hello):
                os.write(master, encode(Identify(
                    protocol_version=PROTOCOL_VERSION, schema_hash=schema_hash, firmware_build=7,
                    grid_pitch_m=0.0025, grid_beams_x=41, grid_beams_y=41,
                    servo_angle_max_rad=0.3, servo_slew_max_rad_s=5.0, watchdog_s=0.1,
                    scan_rate_hz=200.0)))


def test_run_refuses_a_firmware_with_another_schema(tmp_path, capsys):
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    stop, seen = threading.Event(), []
    th = threading.Thread(target=_fake_firmware, args=(master, stop, seen, 0xDEADBEEF), daemon=True)
    th.start()
    try:
        code = cli.main(["run", "--port", os.ttyname(slave), "--duration", "5"])
    finally:
        stop.set()
        th.join(2)
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert code == 2
    refusal = [ln for ln in err.splitlines() if "refusing to run" in ln]
    assert len(refusal) == 1
    assert "expected protocol version 1 schema 0x" in refusal[0] and "0xDEADBEEF" in refusal[0]
    assert "Traceback" not in err
    assert not any(isinstance(m, Servo) for m in seen)      # never commands an unknown firmware


def test_run_balances_the_simulated_rig_over_a_pty(tmp_path):
    link = tmp_path / "rig"
    rig = subprocess.Popen([sys.executable, "-m", "balancer_daemon.cli", "simrig", "--link", str(link),
                            "--scenario", "hold", "--duration", "10"], cwd=REPO,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(1500):
            if link.exists():
                break
            time.sleep(0.01)
        out = tmp_path / "t.csv"
        proc = subprocess.run([sys.executable, "-m", "balancer_daemon.cli", "run", "--port", str(link),
                               "--duration", "1.5", "--csv", str(out)], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
    finally:
        rig.terminate()
        rig.communicate(timeout=10)
    assert proc.returncode == 0, proc.stderr
    assert "stopped after" in proc.stderr
    rows = list(csv.DictReader(out.open()))
    states = [r["state"] for r in rows]
    assert "BALANCING" in states and states[-1] == "BALANCING"
    # the last half second: the ball (released 25 mm out) has been brought near the centre
    tail = [r for r in rows if float(r["t"]) > float(rows[-1]["t"]) - 0.3]
    assert all(abs(float(r["x_est"])) < 0.012 and abs(float(r["y_est"])) < 0.012 for r in tail)
