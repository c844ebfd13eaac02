"""The control socket's server, in lock-step virtual time over socketpairs (no real time)."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import stat
import sys

import pytest

from balancer_daemon import trajectories as tr
from balancer_daemon.clock import VirtualClock
from balancer_daemon.config import load_config
from balancer_daemon.control import (MAX_LINE_BYTES, RECV_BYTES, REQUESTS_PER_TICK,
                                     SWITCH_INTERVAL_S, ControlServer, _inline, bind_control_socket, open_control_server)
from balancer_daemon.link import Link
from balancer_daemon.loop import ControlLoop
from balancer_daemon.runner import Runner
from balancer_daemon.sim.firmware import FirmwareEmulator
from balancer_daemon.sim.loopback import loopback_pair
from balancer_daemon.sim.rig import SimulatedRig
from balancer_daemon.telemetry import read_csv
from balancer_daemon.tuning import Tuning, YamlSaver

#: Ticks fall this long after the firmware's scans (as in the lock-step simulator).
TICK_PHASE_S = 0.0005


class FakeTimer:
    """A timer that moves only when read: ``step_s`` per call."""

    def __init__(self, step_s: float = 0.0):
        self.t = 0.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t


class Bench:
    """Firmware emulator + simulated rig + link + runner + control server, lock-step."""

    def __init__(self, cfg, trajectory=None, initial=(0.0, 0.0, 0.0, 0.0), saver=None,
                 timer=None):
        self.cfg = cfg
        self.period = 1.0 / self.cfg.controller.rate_hz
        self.clock = VirtualClock(0.0)
        host, self.device = loopback_pair()
        self.rig = SimulatedRig(self.cfg, *initial, seed=3)
        self.fw = FirmwareEmulator(self.cfg, self.rig, send=self.device.write)
        link = Link.from_config(self.cfg.serial, "loop://rig", clock=self.clock,
                                opener=lambda url, baud: host)
        self.loop = ControlLoop(self.cfg, trajectory, t0=0.0)
        self.runner = Runner(self.loop, link, self.clock, self.period)
        self.server = ControlServer(self.runner, Tuning(self.cfg), saver=saver,
                                    timer=timer or FakeTimer(), spawn=_inline)
        self.runner.on_tick = self.server.service
        self.fw.boot(0.0)
        self.k = 0
        self.records = []

    def tick(self, n: int = 1):
        for _ in range(n):
            t = self.k * self.period + TICK_PHASE_S
            self.clock.sleep_until(t)
            self.fw.advance(t)
            self.records.append(self.runner.tick(t))
            self.fw.receive(self.device.read_all(), t)
            self.k += 1
        return self.records[-1]

    def client(self) -> socket.socket:
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.add_client(theirs)
        mine.setblocking(False)
        return mine

    def balance(self):
        for _ in range(400):
            self.tick()
            if self.loop.supervisor.state.name == "BALANCING":
                return
        raise AssertionError("never balanced")


_PARTIAL: dict = {}


def lines(sock: socket.socket) -> list[dict]:
    """Complete lines waiting on ``sock`` (a partial last line is kept for the next call)."""
    data = _PARTIAL.pop(sock.fileno(), b"")
    while True:
        try:
            chunk = sock.recv(1 << 20)
        except BlockingIOError:
            break
        if not chunk:
            break
        data += chunk
    *complete, rest = data.split(b"\n")
    if rest:
        _PARTIAL[sock.fileno()] = rest
    return [json.loads(ln) for ln in complete if ln.strip()]


def ask(bench: Bench, sock: socket.socket, request, ticks: int = 1) -> list[dict]:
    sock.sendall(request if isinstance(request, bytes) else (json.dumps(request) + "\n").encode())
    bench.tick(ticks)
    return lines(sock)


def one(bench, sock, request) -> dict:
    replies = [r for r in ask(bench, sock, request) if "event" not in r]
    assert len(replies) == 1, replies
    return replies[0]


# --------------------------------------------------------------------------- set / get

def test_set_kp_reads_back_and_the_command_does_not_jump(cfg):
    # twins, deterministic; a hard step: a large error
    a = Bench(cfg, trajectory=tr.Step(0.8, 0.0, 0.0, 0.03, 0.0))
    b = Bench(cfg, trajectory=tr.Step(0.8, 0.0, 0.0, 0.03, 0.0))
    sock = a.client()
    a.tick(int(0.9 / a.period))
    b.tick(int(0.9 / b.period))
    assert a.records[-1].phi_x == b.records[-1].phi_x          # same run so far
    rec = a.records[-1]
    error = rec.x_ref - rec.x_pred
    assert abs(error) > 0.01                                   # mid-transient
    reply = one(a, sock, {"cmd": "set", "values": {"kp": 60}, "id": 7})
    b.tick()
    assert reply["ok"] and reply["id"] == 7 and reply["values"]["kp"] == 60.0
    assert one(a, sock, {"cmd": "get", "keys": ["kp"]})["values"] == {"kp": 60.0}
    b.tick()
    kp0 = cfg.controller.kp
    assert a.loop.controller.gains[0] == 60.0 and b.loop.controller.gains[0] == kp0
    # the first tick with the new gain: a bump would be alpha * (60 - kp0) * error
    bump = a.loop.controller.model.alpha * (60.0 - kp0) * abs(error)
    assert bump > 0.03
    first = a.records[-2].phi_x - b.records[-2].phi_x
    assert abs(first) < 0.05 * bump


def test_set_is_all_or_nothing_and_setpoint_moves_smoothly(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    before = one(bench, sock, {"cmd": "get"})["values"]
    reply = one(bench, sock, {"cmd": "set", "values": {"kp": 50, "kd": -1}})
    assert not reply["ok"] and "controller.kd" in reply["error"] and ">= 0" in reply["error"]
    assert one(bench, sock, {"cmd": "get"})["values"] == before
    assert bench.loop.controller.gains[0] == cfg.controller.kp
    reply = one(bench, sock, {"cmd": "set", "values": {"setpoint": [0.02, -0.01], "ki": 4}})
    assert reply["ok"] and reply["values"]["ki"] == 4.0
    assert reply["values"]["setpoint"] == [0.02, -0.01]          # where it is going
    assert one(bench, sock, {"cmd": "status"})["reference"]["x"] < 0.001   # and on its way
    bench.tick(int(1.5 / bench.period))
    refs = [r.x_ref for r in bench.records[-int(1.6 / bench.period):]]
    assert max(abs(b - a) for a, b in zip(refs, refs[1:])) < 0.0005    # no jump of the reference
    assert refs[-1] == pytest.approx(0.02)
    assert one(bench, sock, {"cmd": "get", "keys": ["setpoint"]})["values"]["setpoint"] == \
        pytest.approx([0.02, -0.01])


def test_feedforward_limits_and_trajectory_apply(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    reply = one(bench, sock, {"cmd": "set", "values": {"feedforward": False, "phi_max": 0.2,
                                                       "controller.integral_zone_m": 0.004}})
    assert reply["ok"]
    ctl = bench.loop.controller
    assert ctl.feedforward is False and ctl.phi_max == 0.2 and ctl.pid_x.integral_zone == 0.004
    spec = {"kind": "Circle", "args": {"radius_m": 0.02, "period_s": 3.0}, "start_in_s": 0.5}
    reply = one(bench, sock, {"cmd": "set", "values": {"trajectory": spec}})
    assert reply["ok"] and reply["t0"] == pytest.approx(bench.records[-1].t + 0.5)
    assert isinstance(bench.loop.trajectory, tr.Circle)
    assert one(bench, sock, {"cmd": "get", "keys": ["trajectory"]})["values"]["trajectory"] == \
        {"kind": "Circle", "args": {"radius_m": 0.02, "period_s": 3.0, "cx": 0.0, "cy": 0.0}}


BAD = [
    (b"{not json\n", "malformed JSON"),
    (b"[1, 2]\n", "a request is a JSON object"),
    (b'{"cmd": "explode"}\n', "unknown cmd 'explode'"),
    (b'{"cmd": "status", "verbose": true}\n', "unknown field 'verbose'"),
    (b'{"cmd": "set", "values": {"kpp": 1}}\n', "unknown key 'kpp'; did you mean 'kp'?"),
    (b'{"cmd": "set", "values": {"kp": "fast"}}\n', "controller.kp: must be a number"),
    (b'{"cmd": "set", "values": {"feedforward": 1}}\n', "must be true or false"),
    (b'{"cmd": "set", "values": {"kp": NaN}}\n', "must be finite"),
    (b'{"cmd": "set", "values": {"setpoint_weight": 1.5}}\n', "must be <= 1"),
    (b'{"cmd": "set", "values": {"phi_max": 2.0}}\n', "limits.phi_max: must be <"),
    (b'{"cmd": "set", "values": {"setpoint": [0.2, 0]}}\n', "beyond limits.x_max"),
    (b'{"cmd": "set", "values": {"setpoint": "middle"}}\n', "setpoint must be [x, y]"),
    (b'{"cmd": "set", "values": {"trajectory": {"kind": "Spiral"}}}\n', "trajectory.kind"),
    (b'{"cmd": "set", "values": {"trajectory": {"kind": "Circle", "args": {"radius_m": 0.09, '
     b'"period_s": 2}}}}\n', "beyond limits.x_max"),
    (b'{"cmd": "set", "values": {"trajectory": {"kind": "Circle", "args": {"r": 1}}}}\n',
     "unexpected keyword"),
    (b'{"cmd": "set", "values": {}}\n', "non-empty object"),
    (b'{"cmd": "get", "keys": ["kp", "speed"]}\n', "unknown key 'speed'"),
    (b'{"cmd": "subscribe", "rate_hz": 5000}\n', "rate_hz must be a number in (0, 200]"),
    (b'{"cmd": "subscribe", "fields": ["t", "mood"]}\n', "unknown field 'mood'"),
    (b'{"cmd": "record", "action": "pause"}\n', "action must be"),
    (b'{"cmd": "record", "action": "start", "path": "relative.csv"}\n', "absolute path"),
    (b'{"cmd": "record", "action": "stop"}\n', "not recording"),
    (b'{"cmd": "save"}\n', "did not come from a file"),
    (b"\n", "empty request line"),
    (b"x" * (MAX_LINE_BYTES + 10) + b"\n", f"longer than {MAX_LINE_BYTES} bytes"),
]


@pytest.mark.parametrize("line,words", BAD, ids=[w for _, w in BAD])
def test_every_bad_request_gets_an_error_and_changes_nothing(cfg, line, words):
    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    before = one(bench, sock, {"cmd": "get"})["values"]
    traj = bench.loop.trajectory
    t_before = bench.k
    replies = ask(bench, sock, line)
    assert len(replies) == 1 and replies[0]["ok"] is False, replies
    assert words in replies[0]["error"]
    assert one(bench, sock, {"cmd": "get"})["values"] == before
    assert bench.loop.trajectory is traj
    assert bench.loop.supervisor.state.name == "BALANCING"
    assert bench.k == t_before + 2 and bench.server.errors == 1


def test_an_over_long_line_in_pieces_is_refused_and_the_next_line_served(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    chunk = b"y" * 4096
    for _ in range(MAX_LINE_BYTES // len(chunk) + 3):     # arrives over several ticks
        sock.sendall(chunk)
        bench.tick()
    sock.sendall(b"tail of the long line\n" + b'{"cmd": "status", "id": 2}\n')
    bench.tick()
    replies = lines(sock)
    assert [r["ok"] for r in replies] == [False, True]
    assert "longer than" in replies[0]["error"] and replies[1]["id"] == 2


def test_requests_are_bounded_per_tick_and_answered_in_order(cfg):
    bench = Bench(cfg, timer=FakeTimer(0.0001))               # every timer read costs 0.1 ms
    sock = bench.client()
    sock.sendall(b"".join(json.dumps({"cmd": "get", "keys": ["kp"], "id": i}).encode() + b"\n"
                          for i in range(40)))
    got = []
    for _ in range(40):
        bench.tick()
        new = lines(sock)
        assert len(new) <= REQUESTS_PER_TICK
        got += new
        if len(got) == 40:
            break
    assert [r["id"] for r in got] == list(range(40))
    # the per-tick budget (0.5 ms) held: no service took much more than it
    assert bench.server.service_max_s < 0.0015
    assert bench.server.over_budget > 0


def test_a_flooding_client_is_held_back_by_its_socket_not_our_memory(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    line = b'{"cmd": "set", "values": {"kp": -1}}\n'
    sent = 0
    for _ in range(60):
        try:
            while True:
                sent += sock.send(line * 256)
        except BlockingIOError:
            pass
        bench.tick()
        lines(sock)
        assert len(bench.server.clients[0].rbuf) <= 2 * RECV_BYTES   # bounded
    assert sent > 4 * RECV_BYTES                             # it did try to flood
    assert bench.server.requests == 60 * REQUESTS_PER_TICK   # served at the per-tick rate


def test_a_client_gone_mid_line_is_forgotten(cfg):
    bench = Bench(cfg)
    gone = bench.client()
    stays = bench.client()
    gone.sendall(b'{"cmd": "set", "values": {"kp": 9')
    bench.tick()
    gone.close()
    bench.tick(2)
    assert len(bench.server.clients) == 1
    assert bench.loop.controller.gains[0] == cfg.controller.kp
    assert one(bench, stays, {"cmd": "status"})["ok"]


def test_a_slow_subscriber_loses_records_and_is_told_how_many(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    srv_end = bench.server.clients[0].sock
    srv_end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    assert one(bench, sock, {"cmd": "subscribe", "rate_hz": 200})["ok"]
    start = len(bench.records)
    bench.tick(600)                                        # the client reads nothing meanwhile
    assert bench.loop.ticks == len(bench.records)          # the loop never waited
    got = []
    for _ in range(200):                                   # now it drains, a tick at a time
        got += lines(sock)
        bench.tick()
    offered = len(bench.records) - start
    events = [g for g in got if g.get("event") == "record"]
    told = sum(e["dropped"] for e in events)
    assert told > 0 and any(e["dropped"] > 0 and e["dropped_total"] >= e["dropped"] for e in events)
    sub = bench.server.clients[0].sub
    # every record was either sent or dropped (the subscribe tick's own record is n = 0,
    # read by `one`), and every drop but those not yet followed by a record was told
    assert sub.sent + sub.dropped_total == offered + 1
    assert told + sub.dropped == sub.dropped_total
    assert [e["n"] for e in events] == list(range(1, len(events) + 1))


def test_subscribe_at_a_rate(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    assert one(bench, sock, {"cmd": "subscribe", "rate_hz": 20, "fields": ["t", "x_est"]})["ok"]
    bench.tick(200)
    events = [e for e in lines(sock) if e.get("event")]
    assert 19 <= len(events) <= 21
    assert set(events[0]["record"]) == {"t", "x_est"}
    gaps = [b["record"]["t"] - a["record"]["t"] for a, b in zip(events, events[1:])]
    assert all(gap == pytest.approx(0.05, abs=0.003) for gap in gaps)
    reply = one(bench, sock, {"cmd": "unsubscribe"})
    assert reply["sent"] >= len(events)


def test_status_reports_state_link_timing_reference_firmware(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    st = one(bench, sock, {"cmd": "status"})
    assert st["state"] == "BALANCING" and "acquired" in st["reason"]
    assert st["link"]["state"] == "ready" and st["link"]["counters"]["frames_rx"] > 0
    assert st["firmware"]["protocol_version"] == 1
    assert st["loop"]["rate_hz"] == 200.0 and st["loop"]["ticks"] == 0   # tick() is unpaced
    assert st["reference"]["x"] == 0.0 and st["trajectory"]["kind"] == "Hold"
    assert st["ball"]["x_est"] is not None


def test_level_then_resume(cfg):
    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    assert one(bench, sock, {"cmd": "level"})["state"] == "FAULT"
    bench.tick(20)
    assert bench.records[-1].phi_x == 0.0 and bench.loop.supervisor.state.name == "FAULT"
    assert "level requested" in bench.loop.supervisor.reason
    assert one(bench, sock, {"cmd": "resume"})["state"] == "LEVEL"
    bench.balance()


def test_resume_waits_for_the_link(cfg):
    from types import SimpleNamespace

    bench = Bench(cfg)
    sock = bench.client()
    bench.balance()
    assert one(bench, sock, {"cmd": "level"})["ok"]
    real, bench.runner.link = bench.runner.link, SimpleNamespace(state="handshaking")
    sock.sendall(b'{"cmd": "resume"}\n')
    bench.server.service(bench.records[-1].t + 0.005, None)      # between ticks, link not up
    reply = lines(sock)[0]
    assert not reply["ok"] and "link to the rig is handshaking" in reply["error"]
    assert bench.loop.supervisor.state.name == "FAULT"
    bench.runner.link = real


# --------------------------------------------------------------------------- save

def test_save_round_trips_the_file_with_its_comments(tmp_path, reference_config_path):
    path = tmp_path / "balancer.yaml"
    shutil.copy(reference_config_path, path)
    original = path.read_text().splitlines()
    bench = Bench(load_config(path), saver=YamlSaver(path))
    sock = bench.client()
    assert one(bench, sock, {"cmd": "set", "values": {"kp": 45, "ki": 4.5}})["ok"]
    reply = one(bench, sock, {"cmd": "save"})
    assert reply["ok"] and reply["changed"] == ["controller.kp", "controller.ki"]
    saved = path.read_text().splitlines()
    assert len(saved) == len(original)
    changed = [(a, b) for a, b in zip(original, saved) if a != b]
    assert [b.split("#")[0].split() for _, b in changed] == [["kp:", "45.0"], ["ki:", "4.5"]]
    for a, b in changed:                                    # the comment stays on the line
        assert a.split("#", 1)[1] == b.split("#", 1)[1]
    cfg = load_config(path)
    assert cfg.controller.kp == 45.0 and cfg.controller.ki == 4.5
    assert one(bench, sock, {"cmd": "save"})["changed"] == []     # nothing new: nothing written
    assert not list(tmp_path.glob(".*tmp"))


def test_save_refuses_a_file_changed_on_disk(tmp_path, reference_config_path):
    path = tmp_path / "balancer.yaml"
    shutil.copy(reference_config_path, path)
    bench = Bench(load_config(path), saver=YamlSaver(path))
    sock = bench.client()
    path.write_text(path.read_text() + "# edited by hand\n")
    assert one(bench, sock, {"cmd": "set", "values": {"kd": 10}})["ok"]
    reply = one(bench, sock, {"cmd": "save"})
    assert not reply["ok"] and "changed on disk" in reply["error"]
    assert path.read_text().endswith("# edited by hand\n")
    assert load_config(path).controller.kd == load_config(reference_config_path).controller.kd


def test_after_a_reload_save_compares_with_the_file_as_it_is_now(tmp_path, reference_config_path):
    path = tmp_path / "balancer.yaml"
    shutil.copy(reference_config_path, path)
    bench = Bench(load_config(path), saver=YamlSaver(path))
    sock = bench.client()
    path.write_text(re.sub(r"(?m)^  kd: [0-9.]+ ", "  kd: 11.0 ", path.read_text()))
    bench.server.reloaded(load_config(path))                 # what SIGHUP does
    assert one(bench, sock, {"cmd": "get", "keys": ["kd"]})["values"] == {"kd": 11.0}
    assert bench.loop.controller.gains[2] == 11.0
    assert one(bench, sock, {"cmd": "set", "values": {"kp": 41}})["ok"]
    assert one(bench, sock, {"cmd": "save"})["changed"] == ["controller.kp"]
    assert load_config(path).controller.kd == 11.0


# --------------------------------------------------------------------------- record

def test_record_start_stop_writes_every_tick(cfg, tmp_path):
    bench = Bench(cfg)
    sock = bench.client()
    out = tmp_path / "rec.csv"
    reply = one(bench, sock, {"cmd": "record", "action": "start", "path": str(out)})
    assert reply["ok"], reply
    first = len(bench.records)
    bench.tick(150)
    reply = one(bench, sock, {"cmd": "record", "action": "stop"})
    recorded = bench.records[first:]          # the stop's tick is recorded too
    assert reply["recorded"]["rows"] == len(recorded) and reply["recorded"]["dropped"] == 0
    rows, truth = read_csv(out)
    assert truth is None
    assert [r.t for r in rows] == [r.t for r in recorded]
    assert rows[-1].state == recorded[-1].state
    again = one(bench, sock, {"cmd": "record", "action": "start", "path": str(out)})
    assert not again["ok"] and "File exists" in again["error"]       # never overwrites


# --------------------------------------------------------------------------- the socket

def test_bind_makes_a_0660_socket_replaces_a_stale_one_and_refuses_a_live_one(tmp_path):
    path = str(tmp_path / "ctl.sock")
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(path)
    stale.close()                                         # the file stays, nobody listens
    sock = bind_control_socket(path)
    try:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
        with pytest.raises(OSError, match="already listens"):
            bind_control_socket(path)
    finally:
        sock.close()
    plain = tmp_path / "file"
    plain.write_text("x")
    with pytest.raises(OSError, match="not a socket"):
        bind_control_socket(str(plain))
    with pytest.raises(OSError, match="not a group"):
        bind_control_socket(str(tmp_path / "g.sock"), group="no-such-group-here")


def test_open_control_server_warns_and_goes_on_without_a_socket(cfg, tmp_path, caplog):
    bench = Bench(cfg)
    cfg = bench.cfg.replace(**{"daemon.control_socket": str(tmp_path / "missing" / "c.sock")})
    assert open_control_server(cfg, bench.runner) is None
    assert "no control socket" in caplog.text
    cfg = bench.cfg.replace(**{"daemon.control_socket": ""})
    assert open_control_server(cfg, bench.runner) is None


def test_a_real_listener_serves_clients(cfg, tmp_path):
    bench = Bench(cfg)
    cfg = bench.cfg.replace(**{"daemon.control_socket": str(tmp_path / "c.sock")})
    before = sys.getswitchinterval()
    server = open_control_server(cfg, bench.runner)
    # the workers give the GIL back to the loop's thread within a fraction of a period
    assert sys.getswitchinterval() <= SWITCH_INTERVAL_S
    sys.setswitchinterval(before)
    server.spawn = _inline
    bench.runner.on_tick = server.service
    try:
        cl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        cl.connect(str(tmp_path / "c.sock"))
        cl.setblocking(False)
        bench.tick()                                   # accepted
        reply = one(bench, cl, {"cmd": "get", "keys": ["kd"]})
        assert reply["values"] == {"kd": cfg.controller.kd}
        cl.close()
    finally:
        server.close()
    assert not (tmp_path / "c.sock").exists()
