"""``balancer tune ...``, ``balancer level``, ``balancer plot``: the client side of the
control socket (:mod:`.control`, protocol in ``docs/CONTROL.md``).

Each command finds the socket from the same config as the daemon (``--config``, or
``--socket PATH``), says in one line when no daemon listens or the socket is not the
user's to open, and prints JSON with ``--json``.
"""

from __future__ import annotations

import json
import math
import os
import socket
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from .clock import MonotonicClock
from .config import ConfigError, override
from .errors import UsageError

__all__ = ["ControlClient", "DaemonError", "StepResult", "step_metrics", "run_tune_command",
           "run_level_command", "run_plot_command", "parse_assignment"]

EXIT_OK, EXIT_FAILURE = 0, 1


class DaemonError(Exception):
    """The daemon refused a request (its ``error`` text), or went away."""


# --------------------------------------------------------------------------- the client

class ControlClient:
    """One connection to the daemon's control socket.

    Parameters
    ----------
    path : str
        The socket (``daemon.control_socket``).
    timeout_s : float
        How long a reply may take.

    Raises
    ------
    UsageError
        One line: no daemon listens there, or the socket is not the user's to open.
    """

    def __init__(self, path: str, timeout_s: float = 10.0):
        self.path = str(path)
        self.timeout_s = timeout_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(self.path)
        except FileNotFoundError:
            self._sock.close()
            raise UsageError(f"no daemon is running: {self.path} does not exist (start it with "
                             "`balancer run`; the path is daemon.control_socket)") from None
        except ConnectionRefusedError:
            self._sock.close()
            raise UsageError(f"no daemon is running: nobody listens on {self.path} (a stale "
                             "socket from a daemon that stopped)") from None
        except PermissionError:
            self._sock.close()
            raise UsageError(f"permission denied on {self.path}: the socket is for its group "
                             f"({_group_of(self.path)}); join it (usermod -aG GROUP $USER, then "
                             "log in again) or run as that group") from None
        except OSError as exc:
            self._sock.close()
            raise UsageError(f"cannot connect to {self.path}: {exc.strerror or exc}") from None
        self._buf = bytearray()
        self._events: deque = deque()
        self._next_id = 1

    def close(self) -> None:
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _read_line(self, timeout_s: float | None = None) -> dict:
        clock = MonotonicClock()
        wait_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = clock.now() + wait_s
        while b"\n" not in self._buf:
            left = deadline - clock.now()
            if left <= 0:
                raise DaemonError(f"no answer from the daemon within {wait_s:g} s")
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(65536)
            except socket.timeout:
                continue
            except OSError as exc:
                raise DaemonError(f"lost the daemon: {exc.strerror or exc}") from None
            if not data:
                raise DaemonError("the daemon closed the connection")
            self._buf += data
        nl = self._buf.index(b"\n")
        line = bytes(self._buf[:nl])
        del self._buf[: nl + 1]
        return json.loads(line)

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (tests of bad requests)."""
        self._sock.sendall(data)

    def reply(self) -> dict:
        """The next line that is not a stream record (stream records are kept)."""
        while True:
            obj = self._read_line()
            if obj.get("event"):
                self._events.append(obj)
                continue
            return obj

    def call(self, cmd: str, **fields: Any) -> dict:
        """Send a request, return its reply; DaemonError if the daemon refused it."""
        rid = self._next_id
        self._next_id += 1
        self._sock.sendall((json.dumps({"cmd": cmd, "id": rid, **fields}) + "\n").encode())
        while True:
            obj = self.reply()
            if obj.get("id") == rid:
                break
        if not obj.get("ok"):
            raise DaemonError(obj.get("error", "refused"))
        return obj

    def events(self, timeout_s: float | None = None) -> Iterator[dict]:
        """Stream records (after ``subscribe``), as they come."""
        while True:
            while self._events:
                yield self._events.popleft()
            obj = self._read_line(timeout_s)
            if obj.get("event"):
                yield obj


def _group_of(path: str) -> str:
    try:
        import grp

        return grp.getgrgid(os.stat(path).st_gid).gr_name
    except (KeyError, OSError):
        return "the socket's group"


def _socket_path(cfg, args) -> str:
    path = getattr(args, "socket", None) or cfg.daemon.control_socket
    if not path:
        raise UsageError(f"{cfg.source}: daemon.control_socket is empty: the daemon has no "
                         "control socket (or give --socket PATH)")
    return path


def _connect(cfg, args) -> ControlClient:
    return ControlClient(_socket_path(cfg, args))


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True, default=str))


# --------------------------------------------------------------------------- small commands

def parse_assignment(text: str) -> tuple[str, Any]:
    """``kp=45`` -> ``("kp", 45)``; the value is JSON when it parses (numbers, true/false,
    ``[0.01,0]``), else the text itself (the daemon then names the type problem)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise UsageError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), json.loads(value)
    except ValueError:
        return key.strip(), value


def _status(cfg, args) -> int:
    with _connect(cfg, args) as cl:
        st = cl.call("status")
    if args.json:
        _print_json(st)
        return EXIT_OK
    lp, link = st["loop"], st["link"]
    ref = st["reference"]
    print(f"state {st['state']} for {st['since_s']:.1f} s: {st['reason']}")
    c = link.get("counters") or {}
    print(f"link {link['state']} on {link['url']}: {c.get('frames_rx', 0)} frames in, "
          f"{c.get('frames_tx', 0)} out, {c.get('crc_errors', 0)} CRC errors, "
          f"{c.get('link_losses', 0)} losses")
    fw = st.get("firmware")
    if fw:
        print(f"firmware build {fw['firmware_build']}, protocol {fw['protocol_version']} "
              f"schema {fw['schema_hash']}, watchdog {fw['watchdog_s']:g} s")
    late = (f", late mean {lp['mean_late_ms']:.3f} ms max {lp['max_late_ms']:.3f} ms"
            if lp.get("mean_late_ms") is not None else "")
    print(f"loop {lp['rate_hz']:g} Hz: {lp.get('ticks', 0)} ticks, {lp.get('deadline_misses', 0)} "
          f"deadline misses{late}; control socket {lp['control_mean_ms']:.3f} ms mean per tick")
    print(f"reference ({ref['x'] * 1e3:.1f}, {ref['y'] * 1e3:.1f}) mm, trajectory "
          f"{st['trajectory']['kind']}")
    ball = st.get("ball") or {}
    if ball.get("x_est") is not None:
        print(f"ball ({ball['x_est'] * 1e3:.1f}, {ball['y_est'] * 1e3:.1f}) mm, servo "
              f"({ball['phi_x']:.3f}, {ball['phi_y']:.3f}) rad")
    if st.get("recording"):
        r = st["recording"]
        print(f"recording to {r['path']}: {r['rows']} rows, {r['dropped']} dropped")
    return EXIT_OK


def _get(cfg, args) -> int:
    with _connect(cfg, args) as cl:
        vals = cl.call("get", **({"keys": args.keys} if args.keys else {}))["values"]
    if args.json:
        _print_json(vals)
    else:
        for k, v in vals.items():
            print(f"{k} = {json.dumps(v)}")
    return EXIT_OK


def _set(cfg, args) -> int:
    values = dict(parse_assignment(a) for a in args.assignments)
    with _connect(cfg, args) as cl:
        new = cl.call("set", values=values)["values"]
    if args.json:
        _print_json({k: new.get(k) for k in values})
    else:
        for k in values:
            print(f"{k} = {json.dumps(new.get(k))}")
    return EXIT_OK


def _save(cfg, args) -> int:
    with _connect(cfg, args) as cl:
        rep = cl.call("save")
    if args.json:
        _print_json(rep)
    elif rep["changed"]:
        print(f"saved {', '.join(rep['changed'])} into {rep['path']}")
    else:
        print(f"{rep['path']} already holds the current tuning: nothing written")
    return EXIT_OK


def _simple(cmd: str):
    def command(cfg, args) -> int:
        with _connect(cfg, args) as cl:
            rep = cl.call(cmd)
        if args.json:
            _print_json(rep)
        else:
            print(f"state {rep['state']}" + (f" ({rep['note']})" if rep.get("note") else ""))
        return EXIT_OK
    return command


def _record(cfg, args) -> int:
    with _connect(cfg, args) as cl:
        if args.action == "start":
            if not args.file:
                raise UsageError("record start needs FILE (a new CSV file)")
            rep = cl.call("record", action="start", path=os.path.abspath(args.file))
        else:
            rep = cl.call("record", action="stop")
    if args.json:
        _print_json(rep)
    elif args.action == "start":
        print(f"recording to {rep['recording']['path']}")
    else:
        r = rep["recorded"]
        print(f"recorded {r['rows']} rows into {r['path']}"
              + (f" ({r['dropped']} dropped)" if r["dropped"] else ""))
    return EXIT_OK


# --------------------------------------------------------------------------- analyze

def _live_cfg(cfg, values: dict):
    """The config with the daemon's live tuning in it."""
    from .tuning import TUNABLES

    try:
        return override(cfg, {TUNABLES[k]: v for k, v in values.items() if k in TUNABLES})
    except ConfigError as exc:
        raise DaemonError(f"the daemon's tuning does not fit {cfg.source}: {exc}") from None


def _analyze(cfg, args) -> int:
    from .design import analyse_gains, format_design, propose_gains

    with _connect(cfg, args) as cl:
        vals = cl.call("get")["values"]
        live = _live_cfg(cfg, vals)
        c = live.controller
        current = analyse_gains(live, c.kp, c.ki, c.kd, c.setpoint_weight)
        proposal = None
        if args.design is not None:
            spec = dict(parse_assignment(a) for a in args.design)
            unknown = set(spec) - {"ts", "po"}
            if unknown:
                raise UsageError(f"--design takes ts=SECONDS po=PERCENT, got {sorted(unknown)[0]}")
            ts, po = spec.get("ts", 0.5), spec.get("po", 2.0)
            if not isinstance(ts, (int, float)) or not ts > 0:
                raise UsageError(f"--design ts must be > 0 s, got {ts!r}")
            if not isinstance(po, (int, float)) or not 0 <= po < 100:
                raise UsageError(f"--design po must be in [0, 100) %, got {po!r}")
            proposal = propose_gains(live, float(ts), float(po))
            gains = {"kp": round(proposal.kp, 3), "ki": round(proposal.ki, 3),
                     "kd": round(proposal.kd, 3), "setpoint_weight": proposal.setpoint_weight}
            applied = False
            if args.apply or (not args.json and sys.stdin.isatty() and sys.stdout.isatty()
                              and input("apply these gains to the daemon now? [y/N] ").strip()
                              .lower() in ("y", "yes")):
                cl.call("set", values=gains)
                applied = True
    if args.json:
        out = {"current": current.to_dict()}
        if proposal is not None:
            out["proposal"] = proposal.to_dict()
            out["applied"] = applied
        _print_json(out)
        return EXIT_OK
    print("the daemon's current gains:")
    print(format_design(current))
    if proposal is not None:
        print()
        print("proposed:")
        print(format_design(proposal))
        cmd = "balancer tune set " + " ".join(f"{k}={v}" for k, v in gains.items())
        print(f"\n{'applied' if applied else 'apply with'}: {cmd}")
    return EXIT_OK


# --------------------------------------------------------------------------- step test

@dataclass
class StepResult:
    """What one step of a step test showed (from the daemon's estimate).

    Attributes
    ----------
    start_m, target_m : tuple of float
        Reference before and after, m.
    settling_time_s : float
        Time from the step until the ball stays within the band (inf: never).
    overshoot_pct : float
        Largest excursion past the target along the step, % of the step.
    steady_state_error_mm : float
        Mean distance from the target over the last :data:`STEADY_WINDOW_S` of the window.
    samples, dropped : int
        Records received, and lost by the subscription.
    t, x, y : list of float
        Time from the step (s) and the estimate (m), for plots.
    """

    start_m: tuple
    target_m: tuple
    settling_time_s: float
    overshoot_pct: float
    steady_state_error_mm: float
    samples: int
    dropped: int
    t: list = field(default_factory=list, repr=False)
    x: list = field(default_factory=list, repr=False)
    y: list = field(default_factory=list, repr=False)
    records: list = field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        return {"start_m": list(self.start_m), "target_m": list(self.target_m),
                "settling_time_s": _num(self.settling_time_s), "overshoot_pct": _num(self.overshoot_pct),
                "steady_state_error_mm": _num(self.steady_state_error_mm), "samples": self.samples,
                "dropped": self.dropped}


#: The steady-state error is averaged over the end of the window, s.
STEADY_WINDOW_S = 0.5


def _num(v):
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None


def step_metrics(t, x, y, start, target, band_m: float) -> tuple[float, float, float]:
    """``(settling_time_s, overshoot_pct, steady_state_error_mm)`` of one step.

    ``t`` is time from the step (s, the step at 0), ``x, y`` the ball (m).  The same
    functions score ``balancer sim`` (:mod:`.sim.metrics`).
    """
    from .sim import metrics as M

    ts = M.settling_time(t, x, y, target, 0.0, band_m)
    po = M.overshoot_pct(t, x, y, start, target, 0.0)
    t_end = t[-1] if t else 0.0
    tail = [math.hypot(xi - target[0], yi - target[1]) for ti, xi, yi in zip(t, x, y)
            if ti >= t_end - STEADY_WINDOW_S]
    sse = 1e3 * sum(tail) / len(tail) if tail else math.nan
    return ts, po, sse


def step_band_m(cfg, amplitude_m: float) -> float:
    """Settling band of a step test: that of ``balancer sim`` (2 % of the step), but never
    under one beam pitch.  The estimate of a ball held still limit-cycles by about half a
    pitch around its target (the quantiser acts as a relay), so a narrower band measures
    when that wander last touched the band's edge, not how fast the loop settles."""
    from .sim import metrics as M

    return max(M.step_band_m(amplitude_m), cfg.sensor.pitch_m)


_STEP_FIELDS = ["t", "state", "x_est", "y_est", "x_meas", "y_meas", "x_ref", "y_ref", "phi_x",
                "phi_y", "p_x", "i_x", "d_x", "ff_x", "p_y", "i_y", "d_y", "ff_y", "vx_est",
                "vy_est", "present", "outliers", "missing", "x_pred", "y_pred"]


def run_step_test(cl: ControlClient, cfg, axis: str, amplitude_m: float, repeat: int,
                  window_s: float, shape_s: float, lead_s: float = 0.3,
                  progress=None) -> list[StepResult]:
    """Steps on the live rig through the daemon: ``repeat`` steps of ``amplitude_m`` along
    ``axis``, alternately out and back, each watched for ``window_s``.  The reference is
    put back where it was at the end."""
    st = cl.call("status")
    if st["state"] != "BALANCING":
        raise DaemonError(f"the daemon is not balancing (state {st['state']}: {st['reason']}): "
                          "put a ball on the plate first")
    if st["trajectory"]["kind"] not in ("Hold", "Step"):
        raise DaemonError(f"the daemon follows a {st['trajectory']['kind']}: set a setpoint first "
                          "(balancer tune set setpoint=[0,0])")
    ref = st["reference"]
    origin = (ref["x"], ref["y"])
    rate = st["loop"]["rate_hz"]
    band = step_band_m(cfg, amplitude_m)
    cl.call("subscribe", rate_hz=rate, fields=_STEP_FIELDS)
    results = []
    here = origin
    moved = False
    try:
        for k in range(repeat):
            sign = 1.0 if k % 2 == 0 else -1.0
            target = (here[0] + sign * amplitude_m, here[1]) if axis == "x" else \
                (here[0], here[1] + sign * amplitude_m)
            spec = {"kind": "Step", "args": {"t_step_s": lead_s, "x0": here[0], "y0": here[1],
                                             "x1": target[0], "y1": target[1], "shape_s": shape_s}}
            _wait_still(cl, here, band, progress, k, repeat)
            t0 = cl.call("set", values={"trajectory": spec})["t0"]
            moved = True          # from here on the daemon's reference is the step's
            t_step = t0 + lead_s
            recs, dropped = [], 0
            last_shown = -1.0
            for ev in cl.events(timeout_s=5.0):
                dropped += ev.get("dropped", 0)
                r = ev["record"]
                if r["t"] < t0:
                    continue
                recs.append(r)
                if progress is not None and r["t"] - last_shown >= 0.25:
                    last_shown = r["t"]
                    progress(k, repeat, r["t"] - t_step, window_s)
                if r["t"] >= t_step + window_s:
                    break
            results.append(_score_step(recs, t_step, here, target, band, dropped))
            here = target
    finally:
        try:
            cl.call("unsubscribe")
            if moved:     # also when a step failed half-way: never leave the ball off origin
                cl.call("set", values={"setpoint": list(origin)})
        except DaemonError:
            pass
    return results


#: Before each step the ball must have stayed within the band of its reference this long, s.
STILL_S = 0.5
#: ... and is given this long to get there.
STILL_TIMEOUT_S = 10.0


def _wait_still(cl: ControlClient, here, band: float, progress, k: int, n: int) -> None:
    """Wait until the ball has stayed within ``band`` of ``here`` for :data:`STILL_S` (a
    step from a moving ball measures the last disturbance, not the gains)."""
    since = None
    first = None
    for ev in cl.events(timeout_s=5.0):
        r = ev["record"]
        first = r["t"] if first is None else first
        if r["state"] != "BALANCING":
            raise DaemonError(f"the daemon stopped balancing ({r['state']}) before step {k + 1}")
        near = (r["x_est"] is not None and abs(r["x_est"] - here[0]) <= band
                and abs(r["y_est"] - here[1]) <= band)
        since = (since if since is not None else r["t"]) if near else None
        if since is not None and r["t"] - since >= STILL_S:
            return
        if r["t"] - first > STILL_TIMEOUT_S:
            raise DaemonError(f"the ball did not come to rest within {band * 1e3:.2f} mm of "
                              f"({here[0] * 1e3:.1f}, {here[1] * 1e3:.1f}) mm in "
                              f"{STILL_TIMEOUT_S:g} s: not stepping")


def _f(v) -> float:
    return math.nan if v is None else float(v)


def _score_step(recs: list, t_step: float, start, target, band: float, dropped: int) -> StepResult:
    after = [r for r in recs if r["t"] >= t_step and r["x_est"] is not None]
    t = [r["t"] - t_step for r in after]
    x = [_f(r["x_est"]) for r in after]
    y = [_f(r["y_est"]) for r in after]
    lost = [r for r in after if r["state"] != "BALANCING"]
    if lost or not t:
        raise DaemonError(f"the ball was lost during the step ({lost[0]['state']} "
                          f"{lost[0]['t'] - t_step:+.2f} s after it)" if lost else
                          "no telemetry came during the step")
    # scored along the step: the other axis' own quantisation wander is not the response
    along_x = start[0] != target[0]
    ts, po, sse = step_metrics(t, x if along_x else [target[0]] * len(t),
                               [target[1]] * len(t) if along_x else y, start, target, band)
    return StepResult(tuple(start), tuple(target), ts, po, sse, len(recs), dropped, t, x, y, recs)


def simulate_step(cfg, start, target, window_s: float, shape_s: float) -> StepResult:
    """The same step in the lock-step simulator (``balancer sim``'s machinery): the ball at
    rest on ``start`` (m), the reference stepping to ``target`` once the simulated daemon
    balances; scored the same way from the simulated daemon's estimate (``truth`` holds the
    figures of the true ball)."""
    from .simulation import run_lockstep
    from .sim.scenarios import STEP_TIME_S, Scenario, TrajectorySpec, World

    t_step = STEP_TIME_S              # time to handshake and acquire the ball, as `sim` does
    world = World("tune-step", t_step + window_s + 0.01, initial=(start[0], start[1], 0.0, 0.0))
    spec = TrajectorySpec("Step", {"t_step_s": t_step, "x0": start[0], "y0": start[1],
                                   "x1": target[0], "y1": target[1], "shape_s": shape_s})
    res = run_lockstep(cfg, Scenario(world, spec, "step"))
    recs = [{"t": r.t, "state": r.state, "x_est": r.x_est, "y_est": r.y_est} for r in res.records]
    band = step_band_m(cfg, math.dist(start, target))
    out = _score_step(recs, t_step, start, target, band, 0)
    truth = [{"t": t, "state": "BALANCING", "x_est": x, "y_est": y} for t, x, y in res.truth]
    out.truth = _score_step(truth, t_step, start, target, band, 0)
    return out


def _design_prediction(live, amplitude_m: float, shape_s: float) -> dict:
    from .design import analyse_gains

    c = live.controller
    d = analyse_gains(live, c.kp, c.ki, c.kd, c.setpoint_weight)
    return {"settling_time_s": _num(d.settling_time_s), "overshoot_pct": _num(d.overshoot_pct),
            "steady_state_error_mm": 0.0, "hard_step": True, "stable": d.stable,
            "applies": shape_s == 0.0, "step_response": d.step_response}


def _ascii_plot(res: StepResult, axis: str, width: int = 60, height: int = 12) -> str:
    """The step (the estimate along ``axis``) as text: time across, position up (mm), the
    target marked ``-``."""
    sig = res.x if axis == "x" else res.y
    a0 = res.start_m[0 if axis == "x" else 1]
    a1 = res.target_m[0 if axis == "x" else 1]
    lo, hi = min(min(sig), a0, a1), max(max(sig), a0, a1)
    span = (hi - lo) or 1e-3
    rows = [[" "] * width for _ in range(height)]
    t_end = res.t[-1] or 1.0

    def row(v):
        return height - 1 - int(round((v - lo) / span * (height - 1)))

    for c in range(width):
        rows[row(a1)][c] = "-"
    for ti, v in zip(res.t, sig):
        c = min(width - 1, int(ti / t_end * (width - 1)))
        rows[row(v)][c] = "*"
    labels = {0: f"{hi * 1e3:7.1f}", height - 1: f"{lo * 1e3:7.1f}"}     # mm, top and bottom
    lines = [labels.get(i, " " * 7) + " |" + "".join(r) for i, r in enumerate(rows)]
    lines.append(" " * 8 + "+" + "-" * width)
    lines.append(" " * 9 + f"0 s{'':{width - 12}}{t_end:.1f} s")
    return "\n".join(lines)


def _step(cfg, args) -> int:
    if args.axis not in ("x", "y"):
        raise UsageError("--axis must be x or y")
    amp = args.amplitude_mm * 1e-3
    if not (amp > 0 and amp <= cfg.limits.x_max):
        raise UsageError(f"--amplitude-mm must be in (0, {cfg.limits.x_max * 1e3:g}] "
                         "(limits.x_max)")
    if args.repeat < 1:
        raise UsageError("--repeat must be >= 1")
    if not args.window > 0:
        raise UsageError("--window must be > 0 s")
    if not args.shape_s >= 0:
        raise UsageError("--shape-s must be >= 0 s")
    tty = sys.stderr.isatty()

    def progress(k, n, t, window):
        msg = f"step {k + 1}/{n}: {max(0.0, t):.1f} of {window:.1f} s"
        if tty:
            print("\r" + msg, end="", file=sys.stderr, flush=True)
        elif t >= 0 and int(t / 0.25) % 4 == 0:
            print(msg, file=sys.stderr, flush=True)

    with _connect(cfg, args) as cl:
        vals = cl.call("get")["values"]
        live = _live_cfg(cfg, vals)
        results = run_step_test(cl, live, args.axis, amp, args.repeat, args.window, args.shape_s,
                                progress=None if args.json else progress)
    if tty and not args.json:
        print(file=sys.stderr)
    design = _design_prediction(live, amp, args.shape_s)
    sims: list = [None] * len(results)
    if not args.no_sim:
        cache: dict = {}
        for i, r in enumerate(results):   # out and back differ: each direction its own run
            key = (round(r.start_m[0], 6), round(r.start_m[1], 6), round(r.target_m[0], 6),
                   round(r.target_m[1], 6))
            if key not in cache:
                cache[key] = simulate_step(live, r.start_m, r.target_m, args.window, args.shape_s)
            sims[i] = cache[key]
    summary = _summarise(results)
    steps = []
    for r, sim in zip(results, sims):
        d = r.to_dict()
        if sim is not None:
            d["sim"] = {**sim.to_dict(), "truth": sim.truth.to_dict()}
        steps.append(d)
    out = {"gains": {k: vals[k] for k in ("kp", "ki", "kd", "setpoint_weight", "feedforward")},
           "axis": args.axis, "amplitude_mm": args.amplitude_mm, "shape_s": args.shape_s,
           "band_mm": step_band_m(live, amp) * 1e3, "steps": steps, "mean": summary,
           "sim_mean": None if args.no_sim else _summarise(sims),
           "design": {k: v for k, v in design.items() if k != "step_response"}}
    if args.plot:
        _plot_steps(args.plot, results, sims, design, amp, args.axis, live)
        out["plot"] = args.plot
    if args.json:
        _print_json(out)
        return EXIT_OK
    print(f"step test, {args.repeat} x {args.amplitude_mm:g} mm along {args.axis}"
          f"{' (hard step)' if args.shape_s == 0 else f' (min-jerk over {args.shape_s:g} s)'}, "
          f"gains kp {vals['kp']:g} ki {vals['ki']:g} kd {vals['kd']:g}; settling band "
          f"{out['band_mm']:.2f} mm")
    print(f"{'':16}{'settling [s]':>14}{'overshoot [%]':>15}{'steady err [mm]':>17}")

    def row(name, ts, po, sse):
        def f(v, fmt):
            return "never" if v is None or not math.isfinite(v) else fmt.format(v)
        print(f"{name:16}{f(ts, '{:.3f}'):>14}{f(po, '{:.1f}'):>15}{f(sse, '{:.2f}'):>17}")

    for i, (r, sim) in enumerate(zip(results, sims)):
        d = (r.target_m[0] - r.start_m[0]) + (r.target_m[1] - r.start_m[1])
        row(f"step {i + 1} {d * 1e3:+.0f} mm", r.settling_time_s, r.overshoot_pct,
            r.steady_state_error_mm)
        if sim is not None:
            row("  lock-step sim", sim.settling_time_s, sim.overshoot_pct, sim.steady_state_error_mm)
    if len(results) > 1:
        for name, m in (("mean", summary), ("  lock-step sim", out["sim_mean"])):
            if m is not None:
                row(name, m["settling_time_s"] or math.inf, m["overshoot_pct"],
                    m["steady_state_error_mm"])
    row("design", design["settling_time_s"] or math.inf, design["overshoot_pct"] or 0.0, 0.0)
    if not design["applies"]:
        print("  (design predicts the hard linear step; this one was shaped and has feedforward)")
    dropped = sum(r.dropped for r in results)
    if dropped:
        print(f"  note: {dropped} telemetry records were dropped on the way (slow client)")
    print(_ascii_plot(results[0], args.axis))
    if args.plot:
        print(f"plot: {args.plot}")
    return EXIT_OK


def _summarise(results: list[StepResult]) -> dict:
    """Means over the steps (settling None if one never settled)."""
    def mean(vals):
        vals = [v for v in vals if math.isfinite(v)]
        return sum(vals) / len(vals) if vals else None

    ts = [r.settling_time_s for r in results]
    return {"settling_time_s": mean(ts) if all(math.isfinite(v) for v in ts) else None,
            "overshoot_pct": mean([r.overshoot_pct for r in results]),
            "steady_state_error_mm": mean([r.steady_state_error_mm for r in results])}


def _plot_steps(path, results, sims, design, amp, axis, cfg) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i = 0 if axis == "x" else 1
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
    for k, r in enumerate(results):
        s0, s1 = r.start_m[i], r.target_m[i]
        sig = r.x if axis == "x" else r.y
        ax.plot(r.t, [(v - s0) / (s1 - s0) * amp * 1e3 for v in sig], lw=1.0,
                label=f"rig, step {k + 1}")
        phi = [_f(rec[f"phi_{axis}"]) for rec in r.records if rec["t"] >= r.records[0]["t"]]
        tt = [rec["t"] - r.records[0]["t"] for rec in r.records]
        lead = tt[-1] - r.t[-1] if tt and r.t else 0.0
        ax2.plot([v - lead for v in tt], [(1 if s1 > s0 else -1) * p for p in phi], lw=0.9)
    distinct = []                  # one lock-step run per direction (out, back)
    for sim in sims:
        if sim is not None and not any(sim is d for d in distinct):
            distinct.append(sim)
    for sim, style in zip(distinct, ("k--", "k-.")):
        s0, s1 = sim.start_m[i], sim.target_m[i]
        ax.plot(sim.t, [(v - s0) / (s1 - s0) * amp * 1e3 for v in (sim.x if axis == "x" else sim.y)],
                style, lw=1.2, label=f"lock-step sim ({(s1 - s0) * 1e3:+.0f} mm)")
    td, yd = design["step_response"]
    ax.plot(td, [v * amp * 1e3 for v in yd], ":", color="tab:red", lw=1.2,
            label="design (linear, hard step)")
    ax.axhline(amp * 1e3, color="gray", lw=0.8)
    ax.set_ylabel(f"{axis} from the start [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax2.axhline(cfg.limits.phi_max, color="tab:red", ls=":", lw=0.8, label="angle limit")
    ax2.axhline(-cfg.limits.phi_max, color="tab:red", ls=":", lw=0.8)
    ax2.set_ylabel("servo angle [rad] (step direction)")
    ax2.set_xlabel("time from the step [s]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    ax2.set_xlim(-0.1, max(r.t[-1] for r in results))
    fig.suptitle(f"step test: {amp * 1e3:g} mm along {axis}, kp {cfg.controller.kp:g}, "
                 f"ki {cfg.controller.ki:g}, kd {cfg.controller.kd:g}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- watch

_WATCH_FIELDS = ["t", "state", "x_est", "y_est", "x_ref", "y_ref", "phi_x", "phi_y"]


def _mm(v) -> str:
    return "   -  " if v is None else f"{v * 1e3:6.1f}"


def _watch(cfg, args) -> int:
    if not 0 < args.rate <= 50:
        raise UsageError("--rate must be in (0, 50] Hz")
    tty = sys.stdout.isatty() and not args.json
    shown = 0
    with _connect(cfg, args) as cl:
        cl.call("subscribe", rate_hz=args.rate, fields=_WATCH_FIELDS)
        st = cl.call("status")
        try:
            for ev in cl.events(timeout_s=5.0):
                r = ev["record"]
                if shown and shown % max(1, round(args.rate)) == 0:
                    st = cl.call("status")          # the timing figures, once a second
                if args.json:
                    print(json.dumps({**ev, "late_ms": st["loop"].get("mean_late_ms")}), flush=True)
                else:
                    ex = None if r["x_est"] is None else r["x_est"] - r["x_ref"]
                    ey = None if r["y_est"] is None else r["y_est"] - r["y_ref"]
                    line = (f"t {r['t']:9.2f} s  {r['state']:<12} ball {_mm(r['x_est'])} "
                            f"{_mm(r['y_est'])} mm  error {_mm(ex)} {_mm(ey)} mm  servo "
                            f"{_rad(r['phi_x'])} {_rad(r['phi_y'])} rad  late "
                            f"{_ms(st['loop'].get('mean_late_ms'))}/"
                            f"{_ms(st['loop'].get('max_late_ms'))} ms"
                            + (f"  ({ev['dropped']} dropped)" if ev.get("dropped") else ""))
                    if tty:
                        print("\r\x1b[2K" + line, end="", flush=True)
                    else:
                        print(line, flush=True)
                shown += 1
                if args.count and shown >= args.count:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            if tty:
                print()
    return EXIT_OK


def _ms(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def _rad(v) -> str:
    return "   -  " if v is None else f"{v:6.3f}"


# --------------------------------------------------------------------------- entry points

_TUNE = {"status": _status, "get": _get, "set": _set, "save": _save, "step": _step,
         "analyze": _analyze, "watch": _watch, "record": _record,
         "resume": _simple("resume")}


def run_tune_command(cfg, args) -> int:
    """``balancer tune SUBCOMMAND``."""
    try:
        return _TUNE[args.tune_command](cfg, args)
    except DaemonError as exc:
        print(f"balancer: the daemon says: {exc}", file=sys.stderr)
        return EXIT_FAILURE


def run_level_command(cfg, args) -> int:
    """``balancer level``: the daemon levels the plate and holds it there."""
    try:
        return _simple("level")(cfg, args)
    except DaemonError as exc:
        print(f"balancer: the daemon says: {exc}", file=sys.stderr)
        return EXIT_FAILURE


def run_plot_command(cfg, args) -> int:
    """``balancer plot FILE.csv``: the figure of ``balancer sim --plot`` for a recorded run."""
    from .telemetry import plot_run, read_csv

    try:
        records, truth = read_csv(args.file)
    except FileNotFoundError:
        raise UsageError(f"{args.file}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{args.file}: cannot read: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not records:
        raise UsageError(f"{args.file}: no rows")
    # time from the file's first row (a daemon's records carry its own clock)
    t0 = records[0].t
    for r in records:
        r.t -= t0
    truth = [(t - t0, x, y) for t, x, y in truth] if truth else None
    lo = -math.inf if args.t_from is None else args.t_from
    hi = math.inf if args.t_to is None else args.t_to
    keep = [i for i, r in enumerate(records) if lo <= r.t <= hi]
    if not keep:
        raise UsageError(f"{args.file}: no rows between --from and --to (the file spans 0 to "
                         f"{records[-1].t:.3f} s)")
    records = [records[i] for i in keep]
    truth = [truth[i] for i in keep] if truth else None
    out = args.output or str(Path(args.file).with_suffix(".png"))
    plot_run(out, records, truth, title=f"{Path(args.file).name}: {len(records)} ticks, "
             f"{records[0].t:.2f} to {records[-1].t:.2f} s from its first row",
             plate_half_m=cfg.rig.L / 2, phi_limit_rad=cfg.limits.phi_max,
             servo_limit_rad=cfg.servo.angle_max_rad)
    print(json.dumps({"plot": out}) if args.json else f"plot: {out}")
    return EXIT_OK


# --------------------------------------------------------------------------- argparse

def _examples(*lines: str) -> str:
    return "example:\n" + "\n".join(f"  {ln}" for ln in lines)


def add_parsers(sub, add_config, delegate) -> None:
    """The ``tune``, ``level`` and ``plot`` subcommands of ``balancer`` (``cli`` calls this;
    ``delegate(module, function)`` makes a command that loads the config first)."""
    import argparse

    raw = argparse.RawDescriptionHelpFormatter

    def common(p, json_help="print JSON instead of text"):
        add_config(p)
        p.add_argument("--socket", metavar="PATH",
                       help="the daemon's control socket (default: daemon.control_socket of the config)")
        p.add_argument("--json", action="store_true", help=json_help)

    tune = sub.add_parser("tune", help="talk to the running daemon: status, live gains, step tests",
                          description="Live tuning of the running daemon through its control "
                                      "socket (docs/CONTROL.md).", formatter_class=raw,
                          epilog=_examples("balancer tune status", "balancer tune set kp=45 kd=11",
                                           "balancer tune step --axis x --amplitude-mm 30"))
    tsub = tune.add_subparsers(dest="tune_command", metavar="SUBCOMMAND")
    tsub.required = True
    cmd = delegate(".tune", "run_tune_command")

    def sp(name, help_, *examples):
        p = tsub.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                            epilog=_examples(*examples), formatter_class=raw)
        common(p)
        p.set_defaults(func=cmd)
        return p

    sp("status", "supervisor state and reason, link, loop timing, reference, firmware",
       "balancer tune status", "balancer tune status --json | jq .loop")
    p = sp("get", "read live settings (all when no KEY is named)", "balancer tune get",
           "balancer tune get kp ki kd")
    p.add_argument("keys", nargs="*", metavar="KEY",
                   help="kp ki kd setpoint_weight integral_limit_m_s2 integral_zone_m "
                        "feedforward phi_max phidot_max setpoint trajectory")
    p = sp("set", "change live settings together, bumplessly, at a tick boundary (all or none)",
           "balancer tune set kp=45", "balancer tune set kd=11 feedforward=false",
           "balancer tune set setpoint=[0.01,0]   # metres, a smooth move there")
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    sp("save", "write the live tuning into the config file (comments kept; refused if the "
       "file changed on disk)", "balancer tune save")
    sp("resume", "balance again after `balancer level` (or a latched fault)", "balancer tune resume")
    p = sp("record", "stream every tick's telemetry to a new CSV file, or stop",
           "balancer tune record start /tmp/run.csv", "balancer tune record stop",
           "balancer plot /tmp/run.csv")
    p.add_argument("action", choices=("start", "stop"))
    p.add_argument("file", nargs="?", metavar="FILE.csv", help="(start) a file that does not exist yet")
    p = sp("step", "a step test on the live rig through the daemon, compared with the lock-step "
           "simulator and the design", "balancer tune step --axis x --amplitude-mm 30",
           "balancer tune step --axis y --amplitude-mm 20 --repeat 4 --plot step.png")
    p.add_argument("--axis", choices=("x", "y"), default="x")
    p.add_argument("--amplitude-mm", type=float, default=30.0, metavar="MM",
                   help="size of each step (default 30)")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="steps, alternately out and back (default 1)")
    p.add_argument("--window", type=float, default=2.5, metavar="S",
                   help="seconds watched after each step (default 2.5)")
    p.add_argument("--shape-s", type=float, default=0.0, metavar="S",
                   help="min-jerk shaping of the step (default 0: a hard step, what the design "
                        "predicts)")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the steps")
    p.add_argument("--no-sim", action="store_true", help="skip the lock-step simulation")
    p = sp("analyze", "the gain design analysis for the daemon's current gains; with --design, "
           "proposes gains and offers to set them", "balancer tune analyze",
           "balancer tune analyze --design ts=0.6 po=3 --apply")
    p.add_argument("--design", nargs="+", metavar="ts=S po=PCT",
                   help="wanted 2%% settling time (s) and overshoot (%%) of a hard step")
    p.add_argument("--apply", action="store_true", help="set the proposed gains without asking")
    p = sp("watch", "a live view: state, position, error, servo angles, latency",
           "balancer tune watch", "balancer tune watch --rate 2 --count 10 > log.txt")
    p.add_argument("--rate", type=float, default=5.0, metavar="HZ", help="refresh rate (default 5)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="stop after N records")

    p = sub.add_parser("level", help="tell the running daemon to level the plate and hold it",
                       description="The daemon commands the level pose and holds it until "
                                   "`balancer tune resume`.", formatter_class=raw,
                       epilog=_examples("balancer level", "balancer tune resume"))
    common(p)
    p.set_defaults(func=delegate(".tune", "run_level_command"))

    p = sub.add_parser("plot", help="draw a recorded telemetry CSV",
                       description="The figure of `balancer sim --plot` for any telemetry CSV "
                                   "(`balancer sim --csv`, `balancer run --csv`, `tune record`).",
                       formatter_class=raw,
                       epilog=_examples("balancer plot run.csv", "balancer plot run.csv -o run.png "
                                        "--from 2 --to 5"))
    add_config(p)
    p.add_argument("file", metavar="FILE.csv")
    p.add_argument("-o", "--output", metavar="FILE.png", help="default: FILE.png beside the CSV")
    p.add_argument("--from", dest="t_from", type=float, metavar="S",
                   help="first second drawn (from the file's first row)")
    p.add_argument("--to", dest="t_to", type=float, metavar="S", help="last second drawn")
    p.add_argument("--json", action="store_true", help="print {\"plot\": PATH}")
    p.set_defaults(func=delegate(".tune", "run_plot_command"))
