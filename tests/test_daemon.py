"""`balancer run`: the production wiring against a pty rig; refusal on a protocol mismatch;
the service in virtual time; port faults; the daemon as systemd runs it."""

from __future__ import annotations

import csv
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
import yaml

from balancer_daemon import cli
from balancer_daemon.clock import VirtualClock
from balancer_daemon.config import load_config
from balancer_daemon.daemon import REMIND_EVERY_S, Service
from balancer_daemon.notify import Notifier
from balancer_daemon.sim.firmware import FirmwareEmulator
from balancer_daemon.sim.loopback import loopback_pair
from balancer_daemon.sim.rig import SimulatedRig
from balancer_daemon.sim.scenarios import SCENARIOS
from firmware_protocol import PROTOCOL_VERSION, FrameDecoder, Hello, Identify, Servo, encode

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _not_under_systemd(monkeypatch):
    """These tests set the systemd environment themselves where they need it."""
    for name in ("INVOCATION_ID", "JOURNAL_STREAM", "NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        monkeypatch.delenv(name, raising=False)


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


# --------------------------------------------------------------------------- the service in virtual time


REFERENCE = REPO / "config" / "balancer.yaml"


class RigClock(VirtualClock):
    """Virtual time that moves the simulated rig (lock-step, in process), records what
    arrives on a fake notify socket with the virtual time it arrived, and runs actions
    scheduled at given times (a stall, a SIGHUP)."""

    def __init__(self, cfg, notify_sock=None):
        super().__init__(0.0)
        self.host, self.device = loopback_pair()
        self.rig = SimulatedRig(cfg, *SCENARIOS["hold"].world.initial, seed=0)
        self.firmware = FirmwareEmulator(cfg, self.rig, send=self.device.write)
        self.firmware.boot(0.0)
        self.notify_sock = notify_sock
        self.notes: list[tuple[float, str]] = []
        self.actions: list[tuple[float, object]] = []

    def at(self, t, action):
        self.actions.append((t, action))
        self.actions.sort(key=lambda a: a[0])

    def sleep_until(self, t):
        self.firmware.receive(self.device.read_all(), self.now())
        self._drain_notes()
        while self.actions and self.actions[0][0] <= t:
            _, action = self.actions.pop(0)
            action()
        if t > self.now():
            self.firmware.advance(t)
            super().sleep_until(t)

    def _drain_notes(self):
        while self.notify_sock is not None:
            try:
                self.notes.append((self.now(), self.notify_sock.recv(4096).decode()))
            except BlockingIOError:
                return


@pytest.fixture
def notify_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.setblocking(False)
    yield sock, str(tmp_path / "notify")
    sock.close()


def _service(cfg, clock, address, watchdog_s=2.0):
    env = {"NOTIFY_SOCKET": address, "WATCHDOG_USEC": str(int(watchdog_s * 1e6))}
    return Service(cfg, "loop://simulated-rig", clock=clock, notifier=Notifier(env=env),
                   opener=lambda url, baud: clock.host, env=env)


def test_ready_status_watchdog_and_stopping_arrive_and_the_watchdog_stops_in_a_stall(cfg, notify_socket):
    sock, address = notify_socket
    clock = RigClock(cfg, sock)
    clock.at(3.0, lambda: clock.advance(2.5))     # the host does not wake the loop for 2.5 s
    service = _service(cfg, clock, address, watchdog_s=2.0)
    assert service.run(duration_s=8.0) == 0
    clock._drain_notes()
    notes = clock.notes
    ready = [t for t, n in notes if n.startswith("READY=1")]
    assert len(ready) == 1 and ready[0] < 0.1                 # at the first handshake
    statuses = [n for _, n in notes if n.startswith("STATUS=") or "\nSTATUS=" in n]
    assert any("HANDSHAKE" in s for s in statuses)
    assert any("link ready" in s for s in statuses)
    assert any(s.startswith("STATUS=BALANCING") for s in statuses)
    pings = [t for t, n in notes if n == "WATCHDOG=1"]
    before = [t for t in pings if t < 3.0]
    assert len(before) == 3 and all(abs(b - a - 1.0) < 0.02 for a, b in zip(before, before[1:]))
    assert not [t for t in pings if 3.0 < t <= 5.5]             # nothing while stalled ...
    assert [t for t in pings if t > 5.5]                         # ... and back once on time
    gap = min(t for t in pings if t > 3.0) - max(before)
    assert gap > 2.0                                             # systemd would have killed it
    assert notes[-1][1].startswith("STOPPING=1")
    assert service.watchdog.late_ticks == 1


def test_without_notify_socket_the_service_sends_nothing(cfg, tmp_path):
    clock = RigClock(cfg)
    service = Service(cfg, "loop://simulated-rig", clock=clock, notifier=Notifier(env={}),
                      opener=lambda url, baud: clock.host, env={"WATCHDOG_USEC": "2000000"})
    assert service.run(duration_s=1.0) == 0
    assert service.notifier.sent == 0 and service.watchdog is None
    assert service.runner.loop.supervisor.state.name == "BALANCING"


def _write_cfg(path, **changes):
    data = yaml.safe_load(REFERENCE.read_text())
    for dotted, value in changes.items():
        sec, key = dotted.split(".")
        data[sec][key] = value
    path.write_text(yaml.safe_dump(data))


def test_reload_applies_new_gains_refuses_a_broken_file_and_names_restart_keys(tmp_path, caplog):
    path = tmp_path / "balancer.yaml"
    _write_cfg(path)
    cfg = load_config(path)
    clock = RigClock(cfg)
    service = _service(cfg, clock, str(tmp_path / "nobody-listens"))
    controller = {}

    def new_gain():
        _write_cfg(path, **{"controller.kp": 55.0, "limits.phi_max": 0.2,
                            "serial.url": "/dev/other", "controller.rate_hz": 100.0})
        service.reload_requested = True          # what the SIGHUP handler does

    def broken():
        controller["before"] = service.runner.loop.controller.gains
        path.write_text("controller: {kp: [\n")
        service.reload_requested = True

    clock.at(2.0, new_gain)
    clock.at(3.0, broken)
    with caplog.at_level(logging.INFO, logger="balancer"):
        assert service.run(duration_s=5.0) == 0
    c = service.runner.loop.controller
    assert c.gains[0] == 55.0 and c.phi_max == 0.2
    assert controller["before"] == c.gains                       # the broken file changed nothing
    assert service.cfg.controller.kp == 55.0 and service.cfg.serial.url == cfg.serial.url
    lines = [r.getMessage() for r in caplog.records]
    applied = [m for m in lines if "config reload: applied" in m]
    assert len(applied) == 1
    assert f"controller.kp {cfg.controller.kp} -> 55.0" in applied[0] and "limits.phi_max 0.25 -> 0.2" in applied[0]
    restart = [m for m in lines if "need a restart" in m]
    assert len(restart) == 1 and "serial.url" in restart[0] and "controller.rate_hz" in restart[0]
    refused = [r for r in caplog.records if "config reload refused" in r.getMessage()]
    assert len(refused) == 1 and refused[0].levelno == logging.ERROR
    assert "malformed YAML" in refused[0].getMessage()
    # the ball was never dropped: balancing throughout, near the centre at the end
    states = [r.state for r in service.buffer.records() if r.t > 1.0]
    assert set(states) == {"BALANCING"}
    assert abs(clock.rig.truth[0]) < 0.005 and abs(clock.rig.truth[1]) < 0.005
    phis = [max(abs(r.phi_x), abs(r.phi_y)) for r in service.buffer.records() if r.t > 2.01]
    assert max(phis) <= 0.2 + 1e-12


def test_the_firmware_angle_limit_caps_every_command(cfg, tmp_path, caplog):
    cfg = cfg.replace(**{"servo.angle_max_rad": 0.05})  # firmware says 0.05
    clock = RigClock(cfg)
    service = _service(cfg, clock, str(tmp_path / "nobody-listens"))
    with caplog.at_level(logging.INFO, logger="balancer"):
        service.run(duration_s=2.0)
    phis = [max(abs(r.phi_x), abs(r.phi_y)) for r in service.buffer.records()
            if r.phi_x == r.phi_x]
    assert phis and max(phis) <= 0.05 + 1e-12 < cfg.limits.phi_max
    said = [r for r in caplog.records if "servo angle limit" in r.getMessage()]
    assert len(said) == 1 and "0.0500 rad: the firmware's servo_angle_max_rad" in said[0].getMessage()


def test_a_missing_device_is_said_once_then_every_10_s(cfg, clock, tmp_path, caplog):
    service = Service(cfg, str(tmp_path / "balancer"), clock=clock, notifier=Notifier(env={}))
    with caplog.at_level(logging.INFO, logger="balancer"):
        assert service.wait_for_port(deadline_s=35.0) is None
    said = [r for r in caplog.records if "no such device" in r.getMessage()]
    assert len(said) == 4 and all(r.levelno == logging.WARNING for r in said)   # 0, 10, 20, 30 s
    assert REMIND_EVERY_S == 10.0 and "still" in said[1].getMessage()


# --------------------------------------------------------------------------- port faults, end to end

def _run(argv, capsys):
    code = cli.main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("kind", ["directory", "regular file", "not a tty"])
def test_a_port_that_is_no_serial_device_exits_2_with_one_line(kind, tmp_path, capsys):
    port = {"directory": str(tmp_path), "regular file": str(REFERENCE), "not a tty": "/dev/null"}[kind]
    code, err = _run(["-q", "run", "--port", port, "--duration", "5"], capsys)
    assert code == 2
    lines = [ln for ln in err.splitlines() if port in ln]
    assert len(lines) == 1 and (kind in lines[0]) and "ERROR" in lines[0]
    assert "Traceback" not in err


def test_a_missing_device_in_a_timed_run_exits_nonzero(tmp_path, capsys):
    port = str(tmp_path / "balancer")
    code, err = _run(["run", "--port", port, "--duration", "0.3"], capsys)
    assert code == 1
    warn = [ln for ln in err.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and f"no such device {port}" in warn[0]
    assert "never reached the rig" in err


def test_a_port_held_by_another_balancer_exits_2(capsys):
    import serial

    master, slave = os.openpty()
    path = os.ttyname(slave)
    holder = serial.Serial(path, exclusive=True)          # what a running balancer holds
    try:
        code, err = _run(["run", "--port", path, "--duration", "5"], capsys)
    finally:
        holder.close()
        os.close(master)
        os.close(slave)
    assert code == 2
    assert f"another balancer holds {path}" in err and "Traceback" not in err


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user for a moment")
def test_permission_denied_names_the_group_and_the_udev_rule(tmp_path):
    from balancer_daemon.link import open_serial
    from balancer_daemon.ports import PortFault, probe

    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.chmod(path, 0o620)
    os.chown(path, 0, 5)                                   # group tty, as on a real system
    try:
        os.seteuid(65534)                                  # nobody, not in group tty
        try:
            with pytest.raises(PortFault) as exc:
                probe(path, 115200, open_serial)
        finally:
            os.seteuid(0)
    finally:
        os.close(master)
        os.close(slave)
    fault = exc.value
    assert fault.kind == "permission" and fault.retry
    text = str(fault)
    assert "permission denied" in text and "group 'tty'" in text and "70-balancer.rules" in text


# --------------------------------------------------------------------------- under systemd, for real

def _start_rig(tmp_path, seconds="20"):
    link = tmp_path / "rig"
    rig = subprocess.Popen([sys.executable, "-m", "balancer_daemon", "simrig", "--link", str(link),
                            "--scenario", "hold", "--duration", seconds], cwd=REPO,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(1500):
        if link.exists():
            break
        time.sleep(0.01)
    return rig, link


def _recv_until(sock, pred, timeout_s):
    out, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r, _, _ = select.select([sock], [], [], 0.05)
        if r:
            msg = sock.recv(4096).decode()
            out.append(msg)
            if pred(msg):
                return out
    raise AssertionError(f"timed out; got {out}")


def test_under_systemd_notify_journal_format_sighup_and_sigterm(tmp_path, cfg):
    """The daemon as systemd runs it: abstract notify socket, watchdog, journal lines, a
    reload that applies a gain, one that is refused, SIGTERM -> STOPPING=1, exit 0."""
    name = f"balancer-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    cfg_path = tmp_path / "balancer.yaml"
    _write_cfg(cfg_path)
    rig, link = _start_rig(tmp_path)
    env = {**os.environ, "NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "1000000",
           "INVOCATION_ID": "0123", "JOURNAL_STREAM": "8:1234"}
    env.pop("BALANCER_CONFIG", None)
    out = tmp_path / "t.csv"
    daemon = subprocess.Popen([sys.executable, "-m", "balancer_daemon", "--config", str(cfg_path),
                               "run", "--port", str(link), "--csv", str(out)], cwd=tmp_path,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = _recv_until(sock, lambda m: m.startswith("READY=1"), 30)
        got += _recv_until(sock, lambda m: m.startswith("STATUS=BALANCING"), 5)
        got += _recv_until(sock, lambda m: m == "WATCHDOG=1", 5)
        _write_cfg(cfg_path, **{"controller.kp": 50.0})
        daemon.send_signal(signal.SIGHUP)
        got += _recv_until(sock, lambda m: m.startswith("STATUS=config reloaded"), 10)
        got += _recv_until(sock, lambda m: m == "WATCHDOG=1", 5)
        _write_cfg(cfg_path, **{"controller.kp": -1.0})
        daemon.send_signal(signal.SIGHUP)
        got += _recv_until(sock, lambda m: m.startswith("STATUS=config reload refused"), 10)
        got += _recv_until(sock, lambda m: m == "WATCHDOG=1", 5)
        daemon.send_signal(signal.SIGTERM)
        got += _recv_until(sock, lambda m: m.startswith("STOPPING=1"), 5)
        _, err = daemon.communicate(timeout=20)
    finally:
        if daemon.poll() is None:
            daemon.kill()
        rig.terminate()
        rig.communicate(timeout=10)
        sock.close()
    assert daemon.returncode == 0, err
    lines = err.splitlines()
    assert lines and all(ln.startswith("<") and ln[1] in "234567" and ln[2] == ">" for ln in lines)
    assert not any(ln[3:7].isdigit() for ln in lines)        # no timestamp: journald adds it
    assert any(ln.startswith("<6>") and f"applied controller.kp {cfg.controller.kp} -> 50.0" in ln for ln in lines)
    refused = [ln for ln in lines if "config reload refused" in ln]
    assert len(refused) == 1 and refused[0].startswith("<3>")
    assert "controller.kp: must be >= 0" in refused[0]
    assert any("stopped after" in ln for ln in lines) and any("CRC errors" in ln for ln in lines)
    assert any(f"config {cfg_path} (--config)" in ln for ln in lines)       # which file, and why
    start = [ln for ln in lines if "controlling the rig at" in ln]
    assert len(start) == 1 and "scheduling" in start[0] and "memory" in start[0]
    assert any(m.startswith("STATUS=") for m in got)
    rows = list(csv.DictReader(out.open()))
    assert rows[-1]["state"] == "BALANCING"


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user for a moment")
def test_run_waits_on_permission_denied_and_says_so_once(capsys):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.chmod(path, 0o620)
    os.chown(path, 0, 5)                                   # group tty
    import email.parser  # noqa: F401  (what the run imports lazily: root's python is 0700)
    import importlib.metadata  # noqa: F401

    import balancer_daemon.daemon  # noqa: F401
    import balancer_daemon.outputs  # noqa: F401
    import balancer_daemon.simulation  # noqa: F401

    cli.build_parser()
    try:
        os.seteuid(65534)
        try:
            code = cli.main(["run", "--port", path, "--duration", "0.3"])
        finally:
            os.seteuid(0)
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert code == 1                                        # waited, never reached the rig
    warn = [ln for ln in err.splitlines() if "WARNING" in ln]
    # as nobody the CPU latency QoS device is refused too: said once, and the run goes on
    qos = [ln for ln in warn if "daemon.cpu_latency_us" in ln]
    assert len(qos) == 1 and "cannot open /dev/cpu_dma_latency" in qos[0]
    warn = [ln for ln in warn if ln not in qos]
    assert len(warn) == 1 and f"permission denied on {path}" in warn[0]
    assert "group 'tty'" in warn[0] and "/etc/udev/rules.d/70-balancer.rules" in warn[0]


class _SchedOs:
    """The scheduling calls of ``os``, recorded; ``refuse`` makes them fail as without
    the privilege."""

    SCHED_FIFO = 1

    def __init__(self, refuse=False):
        self.refuse, self.calls = refuse, []

    @staticmethod
    def sched_param(priority):
        return ("param", priority)

    def sched_setscheduler(self, pid, policy, param):
        if self.refuse:
            raise PermissionError(1, "Operation not permitted")
        self.calls.append(("fifo", pid, policy, param))

    def sched_setaffinity(self, pid, cpus):
        if self.refuse:
            raise OSError(22, "Invalid argument")
        self.calls.append(("cpus", pid, cpus))


def test_scheduling_options_set_fifo_and_affinity_or_say_why_not():
    from balancer_daemon.daemon import apply_scheduling

    fake = _SchedOs()
    assert apply_scheduling(0, "", fake) == [] and fake.calls == []      # the defaults
    assert apply_scheduling(20, "1,0", fake) == []
    assert fake.calls == [("fifo", 0, 1, ("param", 20)), ("cpus", 0, {0, 1})]
    problems = apply_scheduling(20, "3", _SchedOs(refuse=True))
    assert len(problems) == 2 and "SCHED_FIFO refused" in problems[0]
    assert "daemon.cpu_affinity '3'" in problems[1]


def test_a_bad_cpu_list_is_a_config_error(cfg):
    from balancer_daemon.config import ConfigError

    with pytest.raises(ConfigError, match="daemon.cpu_affinity"):
        cfg.replace(**{"daemon.cpu_affinity": "1,x"})
