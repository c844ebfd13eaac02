"""`balancer tune`, `level`, `plot` against the daemon on the pty simulated rig.

The rig (`balancer simrig`) and the daemon (`balancer run`) are subprocesses, exactly as on
hardware; the commands run in-process through ``cli.main``.  Real time over a pty is the
point here, so the waits are real, each bounded by a generous timeout.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from balancer_daemon import cli
from balancer_daemon.config import load_config
from balancer_daemon.control import MAX_LINE_BYTES
from balancer_daemon.tune import ControlClient, parse_assignment, step_metrics

REPO = Path(__file__).resolve().parents[1]
DEFAULT_GAINS = ["kp=25.6", "ki=2.56", "kd=9.6", "setpoint_weight=1", "feedforward=true"]


def _wait(what: str, cond, timeout_s: float, proc=None):
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the process exited: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(0.05)


def _status(sock: str) -> dict | None:
    try:
        with ControlClient(sock, timeout_s=5.0) as cl:
            return cl.call("status")
    except Exception:
        return None


@pytest.fixture(scope="module")
def daemon(tmp_path_factory, reference_config_path):
    """(config path, socket path): the daemon balancing the simulated rig over a pty."""
    tmp = tmp_path_factory.mktemp("tune")
    sock = str(tmp / "control.sock")
    cfg_path = tmp / "balancer.yaml"
    text = Path(reference_config_path).read_text().replace("control_socket: /run/balancer/control.sock",
                                      f"control_socket: {sock}")
    cfg_path.write_text(text)
    link = tmp / "rig"
    rig = subprocess.Popen([sys.executable, "-m", "balancer_daemon.cli", "simrig", "--config",
                            str(cfg_path), "--link", str(link), "--scenario", "hold",
                            "--duration", "300"], cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    run = None
    try:
        _wait("the simulated rig's pty", link.exists, 30.0, rig)
        run = subprocess.Popen([sys.executable, "-m", "balancer_daemon.cli", "run", "--config",
                                str(cfg_path), "--port", str(link), "--duration", "280"], cwd=REPO,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        _wait("the daemon balancing", lambda: (_status(sock) or {}).get("state") == "BALANCING",
              60.0, run)
        yield cfg_path, sock
    finally:
        for proc in (run, rig):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in (run, rig):
            if proc is not None:
                try:
                    proc.communicate(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()


def tune(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def balanced(sock: str) -> None:
    _wait("balancing", lambda: (_status(sock) or {}).get("state") == "BALANCING", 30.0)


# --------------------------------------------------------------------------- no daemon

def test_says_so_when_no_daemon_runs(tmp_path, capsys):
    code, _, err = tune(capsys, "tune", "status", "--socket", str(tmp_path / "none.sock"))
    assert code == 2 and "no daemon is running" in err and "does not exist" in err
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(tmp_path / "stale.sock"))
    stale.close()
    code, _, err = tune(capsys, "level", "--socket", str(tmp_path / "stale.sock"))
    assert code == 2 and "nobody listens" in err and "Traceback" not in err


def test_says_so_when_the_socket_is_not_theirs(tmp_path, capsys, monkeypatch):
    import balancer_daemon.tune as tune_module

    class Refused(socket.socket):
        """What a user outside the socket's group meets (root, running the tests, never
        does): connect() fails with EACCES."""

        def connect(self, _address):
            raise PermissionError(13, "Permission denied")

    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(tmp_path / "c.sock"))
    srv.listen(1)
    monkeypatch.setattr(tune_module.socket, "socket", Refused)
    code, _, err = tune(capsys, "tune", "get", "--socket", str(tmp_path / "c.sock"))
    srv.close()
    assert code == 2 and "permission denied on" in err and "usermod -aG" in err
    assert "Traceback" not in err


def test_every_command_has_an_example_and_json(capsys):
    for argv in (["tune", "status"], ["tune", "get"], ["tune", "set"], ["tune", "save"],
                 ["tune", "step"], ["tune", "analyze"], ["tune", "watch"], ["tune", "record"],
                 ["tune", "resume"], ["level"], ["plot"]):
        with pytest.raises(SystemExit):
            cli.main(argv + ["--help"])
        out = capsys.readouterr().out
        assert "example:" in out and f"balancer {' '.join(argv)}" in out and "--json" in out


def test_assignments_parse_as_json_else_text():
    assert parse_assignment("kp=45") == ("kp", 45)
    assert parse_assignment("feedforward=false") == ("feedforward", False)
    assert parse_assignment("setpoint=[0.01,0]") == ("setpoint", [0.01, 0])
    assert parse_assignment("kp=fast") == ("kp", "fast")


def test_step_metrics_of_a_known_response():
    t = [k * 0.01 for k in range(300)]
    # first-order response of 30 mm with time constant 0.1 s: enters +-1 mm at 0.1 ln 30
    x = [0.03 * (1 - math.exp(-ti / 0.1)) for ti in t]
    ts, po, sse = step_metrics(t, x, [0.0] * len(t), (0.0, 0.0), (0.03, 0.0), 0.001)
    assert ts == pytest.approx(0.1 * math.log(30), abs=0.011)
    assert po == 0.0 and sse < 1e-6


# --------------------------------------------------------------------------- live

def test_bad_requests_get_errors_and_the_loop_keeps_its_timing(daemon, capsys):
    cfg_path, sock = daemon
    balanced(sock)
    bad = [b"{oops\n", b'{"cmd": "set", "values": {"kq": 1}}\n',
           b'{"cmd": "set", "values": {"kp": "x"}}\n', b'{"cmd": "set", "values": {"kp": -3}}\n',
           b'{"cmd": "set", "values": {"kp": 50, "ki": -1}}\n',
           b"z" * (MAX_LINE_BYTES + 1) + b"\n"]
    gains = {"kp": load_config(cfg_path).controller.kp, "ki": load_config(cfg_path).controller.ki}
    before = _status(sock)
    t0 = time.monotonic()
    slow = ControlClient(sock)                              # subscribes and never reads
    slow.call("subscribe", rate_hz=200)
    cut = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    cut.connect(sock)
    cut.sendall(b'{"cmd": "set", "values": {"kp": 7')     # and goes away mid-line
    cut.close()
    clients = [ControlClient(sock) for _ in range(3)]
    for cl in clients:
        cl.send_raw(b"".join(bad) * 10)
    replies = [[cl.reply() for _ in range(len(bad) * 10)] for cl in clients]
    after = _status(sock)
    elapsed = time.monotonic() - t0
    slow.close()
    for cl in clients:
        cl.close()
    for rs in replies:
        assert all(r["ok"] is False and r["error"] for r in rs)
        assert {r["error"].split(":")[0].split(" ")[0] for r in rs} >= {"malformed", "unknown",
                                                                       "controller.kp", "request"}
    with ControlClient(sock) as cl:
        assert cl.call("get", keys=["kp", "ki"])["values"] == gains     # unchanged
    assert after["state"] == "BALANCING"
    ticks = after["loop"]["ticks"] - before["loop"]["ticks"]
    # the loop kept ticking at its rate meanwhile (status itself is answered between ticks)
    assert ticks >= 0.8 * 200 * (elapsed - 0.1), (ticks, elapsed)


def test_tune_step_matches_the_lockstep_sim(daemon, capsys, tmp_path):
    cfg_path, sock = daemon
    balanced(sock)
    assert tune(capsys, "tune", "set", *DEFAULT_GAINS, "--config", str(cfg_path))[0] == 0
    png = tmp_path / "step.png"
    for attempt in range(2):
        code, out, err = tune(capsys, "tune", "step", "--axis", "x", "--amplitude-mm", "30",
                              "--repeat", "4", "--json", "--plot", str(png), "--config",
                              str(cfg_path))
        # a host stall of 50 ms (ten frames: estimator.lost_after_missing) on this shared VM
        # loses the ball in a real-time run (seen once in about ten full runs); the loss and
        # its recovery are tested in lock-step (test_sim_faults), so one such run is retried
        if code == 0 or "the ball was lost during the step" not in err:
            break
        balanced(sock)
    assert code == 0, err
    res = json.loads(out)
    pitch = load_config(cfg_path).sensor.pitch_m
    # tolerances (docs/CONTROL.md): the band is one beam pitch, so the settling instant falls
    # in the smooth approach and moves by about one estimate update across a beam (20 ticks
    # allowed, 4x the spread between repeats); the peak and the mean error are read through
    # the quantised estimate, which wanders by up to half a pitch: half of that allowed
    def close(rig, sim) -> bool:
        return (abs(rig["settling_time_s"] - sim["settling_time_s"]) <= 0.1
                and abs(rig["overshoot_pct"] - sim["overshoot_pct"]) <= 100 * pitch / 4 / 0.03
                and abs(rig["steady_state_error_mm"] - sim["steady_state_error_mm"]) <= 1e3 * pitch / 4)

    # the median of the four steps, and most steps on their own (a tick delayed by the host
    # at the wrong moment, on a shared machine, can spoil one step of a real-time run)
    def median(steps, key):
        return statistics.median(s[key] for s in steps)

    keys = ("settling_time_s", "overshoot_pct", "steady_state_error_mm")
    rig = {k: median(res["steps"], k) for k in keys}
    sim = {k: median([s["sim"] for s in res["steps"]], k) for k in keys}
    assert close(rig, sim), (rig, sim)
    assert sum(close(s, s["sim"]) for s in res["steps"]) >= 3, res["steps"]
    assert res["design"]["settling_time_s"] > 0 and res["design"]["applies"]
    first, second = res["steps"][:2]
    assert first["target_m"][0] == pytest.approx(first["start_m"][0] + 0.03)
    assert second["target_m"][0] == pytest.approx(first["start_m"][0])      # and back
    assert all(s["dropped"] == 0 for s in res["steps"])
    assert png.read_bytes()[:4] == b"\x89PNG"
    with ControlClient(sock) as cl:                       # the reference went back
        assert cl.call("get", keys=["setpoint"])["values"]["setpoint"][0] == \
            pytest.approx(res["steps"][0]["start_m"][0], abs=1e-9)


def test_save_round_trips_the_file_with_its_comments(daemon, capsys):
    cfg_path, sock = daemon
    original = cfg_path.read_text().splitlines()
    assert tune(capsys, "tune", "set", "kd=11.5", "--config", str(cfg_path))[0] == 0
    code, out, err = tune(capsys, "tune", "save", "--config", str(cfg_path))
    assert code == 0, err
    assert "controller.kd" in out
    saved = cfg_path.read_text().splitlines()
    diff = [(a, b) for a, b in zip(original, saved) if a != b]
    assert len(saved) == len(original) and len(diff) == 1
    assert diff[0][1].startswith("  kd: 11.5 ") and diff[0][0].split("#")[1] == diff[0][1].split("#")[1]
    assert load_config(cfg_path).controller.kd == 11.5
    assert "nothing written" in tune(capsys, "tune", "save", "--config", str(cfg_path))[1]
    assert tune(capsys, "tune", "set", "kd=9.6", "--config", str(cfg_path))[0] == 0


def test_sighup_reloads_the_tuning_and_save_follows_the_file(daemon, capsys):
    cfg_path, sock = daemon
    text, n = re.subn(r"(?m)^  kd: [0-9.]+ ", "  kd: 11.75 ", cfg_path.read_text())
    assert n == 1
    cfg_path.write_text(text)                      # edited by hand, then SIGHUP
    os.kill(_status(sock)["pid"], signal.SIGHUP)
    _wait("the reload", lambda: ControlClient(sock).call("get", keys=["kd"])["values"]["kd"] == 11.75,
          20.0)
    assert tune(capsys, "tune", "set", "kp=41", "--config", str(cfg_path))[0] == 0
    code, out, err = tune(capsys, "tune", "save", "--config", str(cfg_path))
    assert code == 0, err                          # the reloaded file is the one compared
    assert load_config(cfg_path).controller.kp == 41.0
    assert load_config(cfg_path).controller.kd == 11.75
    assert tune(capsys, "tune", "set", "kp=25.6", "kd=9.6", "--config", str(cfg_path))[0] == 0
    assert tune(capsys, "tune", "save", "--config", str(cfg_path))[0] == 0


def test_record_then_plot(daemon, capsys, tmp_path):
    cfg_path, sock = daemon
    out_csv = tmp_path / "run.csv"
    code, out, err = tune(capsys, "tune", "record", "start", str(out_csv), "--config", str(cfg_path))
    assert code == 0, err
    _wait("rows recorded", lambda: out_csv.exists() and out_csv.read_text().count("\n") > 60, 20.0)
    code, out, err = tune(capsys, "tune", "record", "stop", "--json", "--config", str(cfg_path))
    rec = json.loads(out)["recorded"]
    assert code == 0 and rec["rows"] > 60 and rec["dropped"] == 0
    assert out_csv.read_text().count("\n") == rec["rows"] + 1
    png = tmp_path / "run.png"
    code, out, err = tune(capsys, "plot", str(out_csv), "-o", str(png), "--config", str(cfg_path))
    assert code == 0, err
    assert png.read_bytes()[:4] == b"\x89PNG"
    code, _, err = tune(capsys, "plot", str(out_csv), "--from", "1e6", "--config", str(cfg_path))
    assert code == 2 and "no rows between" in err


def test_watch_prints_plain_lines_when_not_a_tty(daemon, capsys):
    cfg_path, sock = daemon
    code, out, err = tune(capsys, "tune", "watch", "--rate", "10", "--count", "3", "--config",
                          str(cfg_path))
    lines = out.strip().splitlines()
    assert code == 0 and len(lines) == 3 and all("BALANCING" in ln and "servo" in ln for ln in lines)
    assert "\x1b" not in out


def test_status_and_analyze(daemon, capsys):
    cfg_path, sock = daemon
    code, out, _ = tune(capsys, "tune", "status", "--config", str(cfg_path))
    assert code == 0 and out.startswith("state BALANCING") and "firmware build" in out
    code, out, _ = tune(capsys, "tune", "analyze", "--json", "--config", str(cfg_path))
    assert code == 0 and json.loads(out)["current"]["kp"] == 25.6
    code, out, err = tune(capsys, "tune", "analyze", "--design", "ts=0.6", "po=3", "--apply",
                          "--config", str(cfg_path))
    assert code == 0, err
    applied = out.split("applied: balancer tune set ")[1].split()
    proposed = dict(parse_assignment(a) for a in applied)
    with ControlClient(sock) as cl:
        live = cl.call("get", keys=["kp", "ki", "kd"])["values"]
    assert live == {k: pytest.approx(proposed[k]) for k in ("kp", "ki", "kd")}
    assert live["kp"] != 25.6
    assert tune(capsys, "tune", "set", *DEFAULT_GAINS, "--config", str(cfg_path))[0] == 0


def test_level_then_resume(daemon, capsys):
    cfg_path, sock = daemon
    balanced(sock)
    code, out, _ = tune(capsys, "level", "--config", str(cfg_path))
    assert code == 0 and out.strip() == "state FAULT"
    st = _status(sock)
    assert st["state"] == "FAULT" and "level requested" in st["reason"]
    code, out, _ = tune(capsys, "tune", "resume", "--config", str(cfg_path))
    assert code == 0 and out.strip() in ("state LEVEL", "state BALANCING")
    balanced(sock)


def test_tune_set_changes_the_gain_without_a_jump(daemon, capsys):
    cfg_path, sock = daemon
    balanced(sock)
    assert tune(capsys, "tune", "set", *DEFAULT_GAINS, "--config", str(cfg_path))[0] == 0
    code, out, err = tune(capsys, "tune", "set", "kp=45", "--config", str(cfg_path))
    assert code == 0, err
    assert out.strip() == "kp = 45.0"
    code, out, _ = tune(capsys, "tune", "get", "kp", "ki", "--config", str(cfg_path), "--json")
    assert json.loads(out) == {"kp": 45.0, "ki": 2.56}            # DEFAULT_GAINS' ki
    # last of the module: kp 40 -> 100 -> 40 mid-transient leaves part of the transferred
    # P difference in the integral, which the integral zone then freezes (found here; the
    # controller's business)
    checked = 0
    for _attempt in range(6):
        found = _change_kp_mid_step(sock)
        if found is None:
            continue                          # the ball crossed a beam just then: again
        before, at = found
        # the command is alpha (p + i + d + ff); a kp change leaves d and ff alone, so a
        # change that is not bumpless shows as a jump of p + i by (100 - 40) * error
        error = before["x_ref"] - before["x_pred"]
        bump = 60.0 * abs(error)
        assert bump > 0.15, error
        jump = (at["p_x"] + at["i_x"]) - (before["p_x"] + before["i_x"])
        assert abs(jump) < 0.3 * bump, (jump, bump)
        assert at["i_x"] - before["i_x"] == pytest.approx(-60.0 * error, rel=0.3)  # moved into i
        checked += 1
        if checked == 2:
            break
    assert checked >= 1
    balanced(sock)


def _change_kp_mid_step(sock: str):
    """A 30 mm step; kp 40 -> 100 in its transient (a few mm from the target).  Returns the
    records just before and after the change, or None when the estimate jumped by a beam
    at that very tick (kp 100 answers that at once, which is not what is measured)."""
    with ControlClient(sock) as cl:
        cl.call("subscribe", rate_hz=200, fields=["t", "phi_x", "x_ref", "x_pred", "p_x", "i_x",
                                                  "state"])
        x0 = cl.call("get", keys=["setpoint"])["values"]["setpoint"][0]
        spec = {"kind": "Step", "args": {"t_step_s": 0.0, "x0": x0, "y0": 0.0, "x1": x0 + 0.03,
                                         "y1": 0.0}}
        t_step = cl.call("set", values={"trajectory": spec})["t0"]
        recs, t_set = [], None
        for ev in cl.events(timeout_s=5.0):
            recs.append(ev["record"])
            r = recs[-1]
            if r["t"] > t_step + 0.6:
                break
            if r["t"] > t_step + 0.15 and r["x_pred"] is not None and \
                    0.004 < r["x_ref"] - r["x_pred"] < 0.015:
                t_set = cl.call("set", values={"kp": 100})["t"]
                break
        if t_set is not None:
            for ev in cl.events(timeout_s=5.0):
                recs.append(ev["record"])
                if recs[-1]["t"] >= t_set + 0.05:
                    break
        cl.call("set", values={"kp": 40, "setpoint": [x0, 0.0]})
    assert all(r["state"] == "BALANCING" for r in recs)
    _wait("the reference back", lambda: _reference_at(sock, x0), 10.0)
    balanced(sock)
    if t_set is None:
        return None
    k = [i for i, r in enumerate(recs) if r["t"] > t_set][0]      # the first tick with kp 100
    de = (recs[k]["x_ref"] - recs[k]["x_pred"]) - (recs[k - 1]["x_ref"] - recs[k - 1]["x_pred"])
    if abs(de) > 0.0004:
        return None
    return recs[k - 1], recs[k]


def _reference_at(sock: str, x: float) -> bool:
    with ControlClient(sock) as cl:
        return abs(cl.call("status")["reference"]["x"] - x) < 1e-9


def _alpha(cfg_path) -> float:
    from balancer_daemon.model import InverseModel, RigParams

    return InverseModel.from_params(RigParams.from_config(load_config(cfg_path))).alpha


class _StepDaemon:
    """A fake control client: balancing at the origin, then the ball is lost 0.1 s into the
    step (what a host stall does on the real rig)."""

    def __init__(self):
        self.sets: list[dict] = []
        self._phase = 0

    def call(self, cmd, **fields):
        if cmd == "status":
            return {"state": "BALANCING", "reason": "", "trajectory": {"kind": "Hold"},
                    "reference": {"x": 0.0, "y": 0.0}, "loop": {"rate_hz": 200}}
        if cmd == "set":
            self.sets.append(fields["values"])
            return {"ok": True, "t0": 1.0}
        return {"ok": True}

    def events(self, timeout_s=None):
        self._phase += 1
        if self._phase == 1:                                   # at rest at the origin
            for k in range(200):
                yield {"record": {"t": 0.005 * k, "state": "BALANCING", "x_est": 0.0,
                                  "y_est": 0.0}}
        else:                                                  # the step, then the loss
            for k in range(400):
                t = 1.0 + 0.005 * k
                yield {"record": {"t": t, "state": "BALANCING" if t < 1.4 else "BALL_LOST",
                                  "x_est": 0.0, "y_est": 0.0}}


def test_a_step_that_fails_half_way_puts_the_reference_back(cfg):
    from balancer_daemon.tune import DaemonError, run_step_test

    cl = _StepDaemon()
    with pytest.raises(DaemonError, match=r"ball was lost during the step \(BALL_LOST \+0\.10 s"):
        run_step_test(cl, cfg, "x", 0.03, 2, window_s=1.0, shape_s=0.0)
    assert cl.sets[0]["trajectory"]["args"]["x1"] == pytest.approx(0.03)   # the step went out
    assert cl.sets[-1] == {"setpoint": [0.0, 0.0]}                          # and came back
