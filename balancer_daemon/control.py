"""The control socket: live tuning, status and telemetry of the running daemon.

A Unix domain socket (``daemon.control_socket``, mode 0660, group ``daemon.control_group``;
never TCP) speaking line-delimited JSON: one request object per line, one reply object per
line, plus the stream of a subscription.  The protocol, with an example per request, is
``docs/CONTROL.md``.

The loop never waits for a client.  :meth:`ControlServer.service` runs in the loop's own
thread once per tick, after the tick (so every change lands on a tick boundary): it accepts,
reads and writes non-blocking sockets, handles at most :data:`REQUESTS_PER_TICK` requests
and stops early when its :data:`SERVICE_BUDGET_S` is spent (the rest wait a tick).  What may
take long (the fsync of ``save``, opening a recording's file) runs in a worker thread; its
reply is sent from a later tick.  A subscriber whose socket does not drain loses records
(and is told how many in the next record it gets), a client that sends an over-long line
gets an error, a client that disconnects mid-line is forgotten.

A change is validated whole before anything is applied (the config's own declarations give
types and bounds, :func:`~.config.override`): a request that fails changes nothing.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import socket
import stat
import threading
from dataclasses import dataclass, field, fields as dc_fields
from pathlib import Path
from typing import Any, Callable, Mapping

from . import trajectories as tr
from .clock import MonotonicClock
from .config import Config, ConfigError, override

__all__ = ["ControlServer", "Tuning", "YamlSaver", "RequestError", "TUNABLES", "LIVE_KEYS",
           "MAX_LINE_BYTES", "bind_control_socket", "open_control_server", "RECORD_FIELDS"]

log = logging.getLogger("balancer.control")

#: A request line longer than this (bytes, newline excluded) is refused.
MAX_LINE_BYTES = 16384
#: Requests handled per tick, all clients together (the rest wait for the next tick).
REQUESTS_PER_TICK = 8
#: Time the server may take per tick before it leaves the rest for the next one, s.
SERVICE_BUDGET_S = 0.0005
#: Clients connected at once; one more is told so and closed.
MAX_CLIENTS = 16
#: Bytes read from one client per tick.
RECV_BYTES = 65536
#: Unsent bytes a subscriber may have queued before its records are dropped.
SUBSCRIBER_BACKLOG_BYTES = 65536
#: Unsent bytes (replies) after which a client that never reads is disconnected.
CLIENT_BACKLOG_BYTES = 1 << 20
#: A setpoint change is a minimum-jerk move of this long (the reference never jumps), s.
SETPOINT_MOVE_S = 0.5

#: Live-tunable config keys, by short name.
TUNABLES: dict[str, str] = {
    "kp": "controller.kp",
    "ki": "controller.ki",
    "kd": "controller.kd",
    "setpoint_weight": "controller.setpoint_weight",
    "integral_limit_m_s2": "controller.integral_limit_m_s2",
    "integral_zone_m": "controller.integral_zone_m",
    "feedforward": "controller.feedforward",
    "phi_max": "limits.phi_max",
    "phidot_max": "limits.phidot_max",
}
#: Keys of ``get``/``set``: the tunables plus the reference.
LIVE_KEYS = tuple(TUNABLES) + ("setpoint", "trajectory")


_NO_LINE = object()


class RequestError(Exception):
    """A request that is refused; ``str(exc)`` is the reply's ``error``."""


# --------------------------------------------------------------------------- tuning

def _short(key: str) -> str:
    """``controller.kp`` -> ``kp``; short names and the reference keys stay."""
    for short, dotted in TUNABLES.items():
        if key == dotted:
            return short
    return key


def _build_trajectory(spec: Any):
    """A trajectory from ``{"kind": "Step", "args": {...}}``; RequestError if it is not one."""
    if not isinstance(spec, Mapping):
        raise RequestError("trajectory must be an object {\"kind\": ..., \"args\": {...}}")
    unknown = set(spec) - {"kind", "args", "start_in_s"}
    if unknown:
        raise RequestError(f"trajectory: unknown field {sorted(unknown)[0]!r} "
                           "(known: kind, args, start_in_s)")
    kind = spec.get("kind")
    if not isinstance(kind, str) or kind not in tr.kinds():
        raise RequestError(f"trajectory.kind must be one of {', '.join(tr.kinds())}, got {kind!r}")
    args = spec.get("args", {})
    if not isinstance(args, Mapping):
        raise RequestError("trajectory.args must be an object of keyword arguments")
    for k, v in args.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise RequestError(f"trajectory.args.{k} must be a number, got {v!r}")
    try:
        return tr.build(kind, args)
    except (TypeError, ValueError) as exc:
        raise RequestError(f"trajectory {kind}: {exc}") from None


def _start_in(spec: Mapping) -> float:
    v = spec.get("start_in_s", 0.0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 60.0:
        raise RequestError(f"trajectory.start_in_s must be a number of seconds in [0, 60], got {v!r}")
    return float(v)


def _check_inside(traj, x_max: float, what: str) -> None:
    """RequestError if ``traj`` leaves the square ``|x|, |y| <= x_max`` (limits.x_max)."""
    horizon = float(getattr(traj, "period_s", 0.0) or 0.0)
    horizon = max(horizon, getattr(traj, "t_step_s", 0.0) + getattr(traj, "shape_s", 0.0) + 1.0)
    for k in range(201):
        x, y = traj.sample(horizon * k / 200.0)[:2]
        if not (abs(x) <= x_max and abs(y) <= x_max):
            raise RequestError(f"{what} reaches ({x * 1e3:.1f}, {y * 1e3:.1f}) mm, beyond "
                               f"limits.x_max = {x_max * 1e3:g} mm")


def _setpoint(loop, now: float) -> list[float]:
    """Where the reference rests: a Hold's point, a Step's end (a setpoint move on its
    way), else where a moving trajectory is now, m."""
    traj = loop.trajectory
    if isinstance(traj, tr.Step):
        return [traj.x1, traj.y1]
    if isinstance(traj, tr.Hold):
        return [traj.x, traj.y]
    return list(loop._sample(now - loop.t0)[:2])


def _describe_trajectory(traj) -> dict:
    kind = type(traj).__name__
    names = [n for n in getattr(type(traj), "__slots__", ()) if not n.startswith("_")]
    args = {n: getattr(traj, n) for n in names if isinstance(getattr(traj, n, None), (int, float))}
    return {"kind": kind, "args": args}


class Tuning:
    """The daemon's live tuning: a validated :class:`~.config.Config` and how to apply it.

    Parameters
    ----------
    cfg : Config
        What the daemon started with.

    Attributes
    ----------
    cfg : Config
        The tuning in force (the loaded config with the live changes).
    """

    def __init__(self, cfg: Config):
        self.cfg = cfg

    def values(self) -> dict[str, Any]:
        """Every tunable's current value, by short name."""
        out = {}
        for short, dotted in TUNABLES.items():
            sec, key = dotted.split(".")
            out[short] = getattr(getattr(self.cfg, sec), key)
        return out

    def dotted_values(self) -> dict[str, Any]:
        """The tunables by dotted config key (what ``save`` writes)."""
        vals = self.values()
        return {TUNABLES[k]: v for k, v in vals.items()}

    def prepare(self, changes: Any, loop, now: float) -> Callable[[], dict]:
        """Validate ``changes`` whole; return the function that applies them (bumplessly).

        Raises
        ------
        RequestError
            Naming the first problem; nothing has been changed.
        """
        if not isinstance(changes, Mapping) or not changes:
            raise RequestError("set needs \"values\": a non-empty object of key: value")
        dotted: dict[str, Any] = {}
        setpoint = trajectory = None
        for key, value in changes.items():
            short = _short(str(key))
            if short in TUNABLES:
                dotted[TUNABLES[short]] = value
            elif short == "setpoint":
                setpoint = value
            elif short == "trajectory":
                trajectory = value
            else:
                import difflib

                close = difflib.get_close_matches(str(key), LIVE_KEYS, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(LIVE_KEYS)}"
                raise RequestError(f"unknown key {key!r}{hint}")
        if setpoint is not None and trajectory is not None:
            raise RequestError("set either setpoint or trajectory, not both")
        try:
            new_cfg = override(self.cfg, dotted, source="request")
        except ConfigError as exc:
            raise RequestError(f"{exc.key_path}: {exc.problem}") from None
        x_max = new_cfg.limits.x_max
        new_traj, t0 = None, now
        if setpoint is not None:
            if (not isinstance(setpoint, (list, tuple)) or len(setpoint) != 2 or
                    any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                        for v in setpoint)):
                raise RequestError(f"setpoint must be [x, y] in metres, got {setpoint!r}")
            x1, y1 = float(setpoint[0]), float(setpoint[1])
            if not (abs(x1) <= x_max and abs(y1) <= x_max):
                raise RequestError(f"setpoint ({x1 * 1e3:.1f}, {y1 * 1e3:.1f}) mm is beyond "
                                   f"limits.x_max = {x_max * 1e3:g} mm")
            x0, y0 = loop._sample(now - loop.t0)[:2]
            # from where the reference is now, without a jump
            new_traj = tr.Step(0.0, x0, y0, x1, y1, shape_s=SETPOINT_MOVE_S)
        elif trajectory is not None:
            new_traj = _build_trajectory(trajectory)
            t0 = now + _start_in(trajectory)
            _check_inside(new_traj, x_max, "trajectory")

        def apply() -> dict:
            self._apply(loop, new_cfg)
            out = {"t0": t0} if new_traj is not None else {}
            if new_traj is not None:
                loop.set_trajectory(new_traj, t0)
            return out

        return apply

    def _apply(self, loop, new: Config) -> None:
        old, self.cfg = self.cfg, new
        c, o = new.controller, old.controller
        ctl = loop.controller
        if (c.kp, c.ki, c.kd, c.setpoint_weight) != (o.kp, o.ki, o.kd, o.setpoint_weight):
            loop.set_gains(c.kp, c.ki, c.kd, c.setpoint_weight)
        for pid in (ctl.pid_x, ctl.pid_y):
            pid.integral_limit = float(c.integral_limit_m_s2)
            pid.integral_zone = float(c.integral_zone_m)
        if c.feedforward != o.feedforward:
            ctl.set_feedforward(c.feedforward)
        set_limits = getattr(ctl, "set_limits", None)
        if set_limits is not None:        # keeps a firmware's tighter angle limit in force
            set_limits(new.limits.phi_max, new.limits.phidot_max)
        else:
            ctl.phi_max = float(new.limits.phi_max)
            ctl.phidot_max = float(new.limits.phidot_max)


# --------------------------------------------------------------------------- save

class YamlSaver:
    """Writes tuning back into the YAML file, comments and all, atomically.

    The file's bytes are fingerprinted when the saver is made (the daemon makes it as it
    loads the config); :meth:`save` refuses if they changed since, so an edit made by hand
    meanwhile is never overwritten.  The new text is checked by the config loader before it
    replaces the old (write a temporary file beside it, fsync, rename, fsync the directory).

    Parameters
    ----------
    path : path of the YAML file the daemon loaded
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.fingerprint = self._fingerprint()

    def _fingerprint(self) -> str:
        import hashlib

        return hashlib.sha256(self.path.read_bytes()).hexdigest()

    def save(self, values: Mapping[str, Any]) -> dict:
        """Write ``{"controller.kp": 45.0, ...}`` into the file.

        Returns ``{"path", "changed": [dotted keys written]}``.

        Raises
        ------
        RequestError
            The file changed on disk since it was loaded, is unreadable, or the result
            would not load.
        """
        from io import StringIO

        from ruamel.yaml import YAML
        from ruamel.yaml.comments import CommentedMap

        from .config import SECTIONS, load_config

        try:
            text = self.path.read_text(encoding="utf-8")
            current = self._fingerprint()
        except OSError as exc:
            raise RequestError(f"cannot read {self.path}: {exc.strerror or exc}") from None
        if current != self.fingerprint:
            raise RequestError(f"{self.path} changed on disk since the daemon loaded it: not "
                               "overwriting it (reload the daemon, or copy the values from "
                               "`balancer tune get` by hand)")
        yaml = YAML()                 # round-trip: comments, order and quoting survive
        yaml.width = 4096
        yaml.preserve_quotes = True
        yaml.indent(mapping=2, sequence=4, offset=2)
        doc = yaml.load(text)
        changed = []
        for dotted, value in values.items():
            sec, key = dotted.split(".")
            section = doc.get(sec)
            if section is None:
                section = doc[sec] = CommentedMap()
            default = next((f.default for f in dc_fields(SECTIONS[sec]) if f.name == key), None)
            if key in section:
                old = section[key]
                if old == value and isinstance(old, bool) == isinstance(value, bool):
                    continue
            elif value == default:
                continue
            section[key] = value
            changed.append(dotted)
        if not changed:
            return {"path": str(self.path), "changed": []}
        buf = StringIO()
        yaml.dump(doc, buf)
        new_text = buf.getvalue()
        self._replace(new_text)
        return {"path": str(self.path), "changed": changed}

    def _replace(self, text: str) -> None:
        from .config import load_config

        d = self.path.parent
        tmp = d / f".{self.path.name}.{os.getpid()}.tmp"
        try:
            st = self.path.stat()
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, stat.S_IMODE(st.st_mode))
            try:
                os.write(fd, text.encode("utf-8"))
                try:
                    os.fchown(fd, st.st_uid, st.st_gid)
                except PermissionError:
                    pass
                os.fsync(fd)
            finally:
                os.close(fd)
            try:
                load_config(tmp)
            except ConfigError as exc:
                raise RequestError(f"the saved file would not load ({exc.problem}): not saved") from None
            os.replace(tmp, self.path)
            dfd = os.open(d, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError as exc:
            raise RequestError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        finally:
            if tmp.exists():
                tmp.unlink()
        self.fingerprint = self._fingerprint()


# --------------------------------------------------------------------------- the server

#: Columns of ``record start`` and the fields ``subscribe`` may ask for (TelemetryRecord).
def _record_fields() -> tuple[str, ...]:
    from .loop import TelemetryRecord

    return tuple(f.name for f in dc_fields(TelemetryRecord))


RECORD_FIELDS = _record_fields()


def _threaded(fn: Callable[[], dict]) -> Callable[[], dict | None]:
    """Run ``fn`` in a worker thread; the returned poll gives its reply once done."""
    box: dict = {}

    def run():
        try:
            box["reply"] = fn()
        except RequestError as exc:
            box["reply"] = {"ok": False, "error": str(exc)}
        except Exception as exc:  # pragma: no cover - a bug must not kill the daemon
            box["reply"] = {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}

    th = threading.Thread(target=run, name="balancer-control-job", daemon=True)
    th.start()
    return lambda: box.get("reply")


def _inline(fn: Callable[[], dict]) -> Callable[[], dict | None]:
    """Run ``fn`` at once (tests: the reply is ready on the next service)."""
    try:
        reply = fn()
    except RequestError as exc:
        reply = {"ok": False, "error": str(exc)}
    return lambda: reply


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


@dataclass
class _Subscription:
    period_s: float
    fields: tuple[str, ...]
    next_t: float = -math.inf
    dropped: int = 0            # since the last record sent
    dropped_total: int = 0
    sent: int = 0


@dataclass
class _Client:
    sock: socket.socket
    rbuf: bytearray = field(default_factory=bytearray)
    wbuf: bytearray = field(default_factory=bytearray)
    skipping: bool = False      # inside an over-long line: discard up to its newline
    sub: _Subscription | None = None
    closed: bool = False
    pending: list = field(default_factory=list)   # (id, poll) of replies still being made


class ControlServer:
    """Serves the control socket from the loop's thread, a slice of each tick.

    Parameters
    ----------
    runner : Runner
        Its loop is what is tuned; its link and stats are what ``status`` reports.
    tuning : Tuning
    listener : socket.socket, optional
        A bound, listening Unix socket (:func:`bind_control_socket`); None: clients only
        come through :meth:`add_client` (tests use socketpairs).
    saver : YamlSaver, optional
        ``save`` is refused without one (the config did not come from a file).
    timer : callable() -> float, optional
        Seconds, for the per-tick budget; the monotonic clock by default (tests give a
        fake one).
    spawn : callable(fn) -> poll
        Where slow work runs: a worker thread by default.
    """

    def __init__(self, runner, tuning: Tuning, listener: socket.socket | None = None,
                 saver: YamlSaver | None = None, timer: Callable[[], float] | None = None,
                 spawn: Callable = _threaded, budget_s: float = SERVICE_BUDGET_S,
                 socket_path: str | None = None):
        self.runner = runner
        self.tuning = tuning
        self.listener = listener
        self.saver = saver
        self.timer = timer if timer is not None else MonotonicClock().now
        self.spawn = spawn
        self.budget_s = budget_s
        self.socket_path = socket_path
        self.clients: list[_Client] = []
        self.recorder = None
        self.record_path: str | None = None
        self.requests = 0
        self.errors = 0
        self.over_budget = 0
        self.service_max_s = 0.0
        self.service_sum_s = 0.0
        self.services = 0
        self._last_record = None
        if listener is not None:
            listener.setblocking(False)

    # ------------------------------------------------------------------ per tick
    def service(self, now: float, record=None) -> None:
        """One slice of work: accept, read, handle, publish, write.  Never blocks."""
        t_start = self.timer()
        if record is not None:
            self._last_record = record
            rec = self.recorder
            if rec is not None:
                rec.offer(record)
        self._accept()
        for c in self.clients:
            self._read(c)
        self._handle(now, t_start)
        if record is not None:
            self._publish(now, record)
        for c in self.clients:
            self._poll_pending(c)
            self._flush(c)
        if any(c.closed for c in self.clients):
            for c in self.clients:
                if c.closed:
                    _close(c.sock)
            self.clients = [c for c in self.clients if not c.closed]
        dt = self.timer() - t_start
        self.services += 1
        self.service_sum_s += dt
        if dt > self.service_max_s:
            self.service_max_s = dt

    def reloaded(self, cfg: Config) -> None:
        """The daemon re-read its config (SIGHUP): the file's tunables are applied to the
        loop (bumplessly, between ticks: call it from the loop's thread), and ``save``
        compares against the file as it is now."""
        self.tuning._apply(self.runner.loop, cfg)
        if self.saver is not None:
            try:
                self.saver = YamlSaver(cfg.source)
            except OSError as exc:
                log.warning("tune save disabled: cannot read %s: %s", cfg.source, exc)
                self.saver = None

    def add_client(self, sock: socket.socket) -> None:
        """Serve an already connected socket (the listener's accept, or a socketpair end)."""
        sock.setblocking(False)
        c = _Client(sock)
        if len(self.clients) >= MAX_CLIENTS:
            c.wbuf += _line({"ok": False, "error": f"too many clients ({MAX_CLIENTS})"})
            self._flush(c)
            _close(sock)
            return
        self.clients.append(c)

    def close(self) -> None:
        """Close every client and the listener, stop a recording, remove the socket file."""
        for c in self.clients:
            _close(c.sock)
        self.clients = []
        if self.recorder is not None:
            self.recorder.stop()
            self.recorder.join(2.0)
            self.recorder = None
        if self.listener is not None:
            _close(self.listener)
            self.listener = None
            if self.socket_path:
                try:
                    os.unlink(self.socket_path)
                except OSError:
                    pass

    # ------------------------------------------------------------------ I/O
    def _accept(self) -> None:
        if self.listener is None:
            return
        for _ in range(4):
            try:
                sock, _addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("control socket accept failed: %s", exc)
                return
            self.add_client(sock)

    def _read(self, c: _Client) -> None:
        if c.closed or len(c.rbuf) >= RECV_BYTES:
            return      # requests still queued: read more once they are handled (the
            #             client's own socket buffer then holds it back, not our memory)
        try:
            data = c.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            c.closed = True
            return
        if not data:
            c.closed = True       # gone (perhaps mid-line: the partial line is dropped)
            return
        c.rbuf += data

    @staticmethod
    def _next_line(c: _Client):
        """The next complete line of ``c`` (bytes), ``None`` for an over-long one, or
        :data:`_NO_LINE` when no complete line is waiting."""
        while not c.closed:
            nl = c.rbuf.find(b"\n")
            if c.skipping:
                if nl < 0:
                    c.rbuf.clear()
                    return _NO_LINE
                del c.rbuf[: nl + 1]
                c.skipping = False
                continue
            if nl < 0:
                if len(c.rbuf) > MAX_LINE_BYTES:
                    c.rbuf.clear()
                    c.skipping = True
                    return None
                return _NO_LINE
            line = bytes(c.rbuf[:nl])
            del c.rbuf[: nl + 1]
            return None if len(line) > MAX_LINE_BYTES else line
        return _NO_LINE

    def _handle(self, now: float, t_start: float) -> None:
        budget = REQUESTS_PER_TICK
        progress = True
        while budget > 0 and progress:
            progress = False
            for c in self.clients:
                if budget <= 0:
                    break
                if self.timer() - t_start > self.budget_s:
                    self.over_budget += 1
                    return
                line = self._next_line(c)
                if line is _NO_LINE:
                    continue
                progress = True
                budget -= 1
                self._request(c, now, line)

    def _request(self, c: _Client, now: float, line: bytes | None) -> None:
        self.requests += 1
        rid = None
        try:
            if line is None:
                raise RequestError(f"request line longer than {MAX_LINE_BYTES} bytes: ignored")
            if not line.strip():
                raise RequestError("empty request line")
            try:
                req = json.loads(line)
            except (ValueError, UnicodeDecodeError) as exc:
                raise RequestError(f"malformed JSON: {exc}") from None
            if not isinstance(req, dict):
                raise RequestError("a request is a JSON object such as {\"cmd\": \"status\"}")
            rid = req.get("id")
            reply = self._dispatch(c, now, req)
        except RequestError as exc:
            self.errors += 1
            reply = {"ok": False, "error": str(exc)}
        if reply is None:
            return              # deferred: sent when the worker is done
        if rid is not None:
            reply["id"] = rid
        self._send(c, reply)

    def _send(self, c: _Client, obj: dict) -> None:
        c.wbuf += _line(obj)
        if len(c.wbuf) > CLIENT_BACKLOG_BYTES:
            log.warning("control client does not read its replies: disconnected")
            c.closed = True

    def _flush(self, c: _Client) -> None:
        while c.wbuf and not c.closed:
            try:
                n = c.sock.send(c.wbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                c.closed = True
                return
            del c.wbuf[:n]

    def _poll_pending(self, c: _Client) -> None:
        if not c.pending:
            return
        keep = []
        for rid, poll in c.pending:
            reply = poll()
            if reply is None:
                keep.append((rid, poll))
                continue
            if rid is not None:
                reply["id"] = rid
            self._send(c, reply)
        c.pending = keep

    def _publish(self, now: float, record) -> None:
        cache: dict = {}
        # due within half a tick counts as due: the rate's grid and the ticks' need not
        # agree to the last bit
        soon = now + 0.5 * self.runner.period_s
        for c in self.clients:
            sub = c.sub
            if sub is None or c.closed or soon < sub.next_t:
                continue
            # the next due time on the rate's grid; after a stall, start afresh from now
            if sub.next_t + sub.period_s <= now:
                sub.next_t = now + sub.period_s
            else:
                sub.next_t += sub.period_s
            if len(c.wbuf) > SUBSCRIBER_BACKLOG_BYTES:
                sub.dropped += 1
                sub.dropped_total += 1
                continue
            body = cache.get(sub.fields)
            if body is None:
                body = cache[sub.fields] = json.dumps(
                    {f: _jsonable(getattr(record, f)) for f in sub.fields}, allow_nan=False)
            head = {"event": "record", "n": sub.sent, "dropped": sub.dropped}
            if sub.dropped:
                head["dropped_total"] = sub.dropped_total
            c.wbuf += (json.dumps(head)[:-1] + ', "record": ' + body + "}\n").encode()
            sub.sent += 1
            sub.dropped = 0

    # ------------------------------------------------------------------ requests
    def _dispatch(self, c: _Client, now: float, req: dict) -> dict | None:
        cmd = req.get("cmd")
        handler = _COMMANDS.get(cmd) if isinstance(cmd, str) else None
        if handler is None:
            raise RequestError(f"unknown cmd {cmd!r}; known: {', '.join(_COMMANDS)}")
        allowed = _FIELDS[cmd] | {"cmd", "id"}
        extra = sorted(set(req) - allowed)
        if extra:
            raise RequestError(f"{cmd}: unknown field {extra[0]!r} (known: "
                               f"{', '.join(sorted(allowed))})")
        return handler(self, c, now, req)

    def _status(self, c, now, req) -> dict:
        r = self.runner
        loop = r.loop
        sup = loop.supervisor
        link = r.link
        st = r.stats
        ref = loop._sample(now - loop.t0)
        counters = getattr(link, "counters", None)
        ident = getattr(link, "identify", None)
        rec = self._last_record
        out = {
            "ok": True,
            "t": now,
            "state": sup.state.name,
            "reason": sup.reason,
            "since_s": now - sup.since,
            "link": {"state": str(getattr(link, "state", "?")), "url": getattr(link, "url", None),
                     "counters": counters.as_dict() if counters is not None else None},
            "firmware": None if ident is None else {
                "protocol_version": ident.protocol_version,
                "schema_hash": f"0x{ident.schema_hash:08X}",
                "firmware_build": f"0x{ident.firmware_build:08X}",
                "watchdog_s": ident.watchdog_s, "scan_rate_hz": ident.scan_rate_hz},
            "loop": {"rate_hz": 1.0 / r.period_s,
                     # the runner's counters, whatever it counts (ticks, deadline misses, ...)
                     **{k: v for k, v in vars(st).items() if isinstance(v, int)
                        and not isinstance(v, bool)},
                     "mean_late_ms": getattr(st, "mean_late_s", math.nan) * 1e3,
                     "max_late_ms": getattr(st, "max_late_s", math.nan) * 1e3,
                     "control_mean_ms": 1e3 * self.service_sum_s / max(1, self.services),
                     "control_max_ms": 1e3 * self.service_max_s},
            "reference": {"x": ref[0], "y": ref[1], "vx": ref[2], "vy": ref[3]},
            "trajectory": _describe_trajectory(loop.trajectory),
            "ball": None if rec is None else {k: _jsonable(getattr(rec, k)) for k in
                                              ("x_est", "y_est", "vx_est", "vy_est", "phi_x", "phi_y")},
            "recording": None if self.recorder is None else self._record_info(),
            "clients": len(self.clients),
        }
        return out

    def _get(self, c, now, req) -> dict:
        keys = req.get("keys") or list(LIVE_KEYS)
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            raise RequestError("get: keys must be a list of key names")
        vals = self.tuning.values()
        loop = self.runner.loop
        out = {}
        for k in keys:
            short = _short(k)
            if short in vals:
                out[k] = vals[short]
            elif short == "setpoint":
                out[k] = _setpoint(loop, now)
            elif short == "trajectory":
                out[k] = _describe_trajectory(loop.trajectory)
            else:
                raise RequestError(f"unknown key {k!r}; known: {', '.join(LIVE_KEYS)}")
        return {"ok": True, "values": out}

    def _set(self, c, now, req) -> dict:
        apply = self.tuning.prepare(req.get("values"), self.runner.loop, now)
        extra = apply()
        log.info("tuning changed at %.3f s: %s", now, json.dumps(req.get("values"))[:300])
        return {"ok": True, "t": now, "values": self._get(c, now, {})["values"], **extra}

    def _level(self, c, now, req) -> dict:
        loop = self.runner.loop
        loop.fault(now, "level requested (balancer level); `balancer tune resume` to balance")
        return {"ok": True, "state": loop.supervisor.state.name}

    def _resume(self, c, now, req) -> dict:
        loop = self.runner.loop
        if loop.supervisor.state.name != "FAULT":
            return {"ok": True, "state": loop.supervisor.state.name, "note": "nothing to resume"}
        link_state = str(getattr(self.runner.link, "state", "ready"))
        if link_state != "ready":
            raise RequestError(f"the link to the rig is {link_state}: resume once it is connected "
                               "(the plate stays level meanwhile)")
        loop.clear_fault(now, "resumed by the operator (balancer tune resume)")
        return {"ok": True, "state": loop.supervisor.state.name}

    def _record_info(self) -> dict:
        rec = self.recorder
        return {"path": str(rec.path), "rows": rec.rows, "dropped": rec.dropped,
                "error": rec.error or None}

    def _record(self, c, now, req) -> dict | None:
        from .telemetry import CsvRecorder

        action = req.get("action")
        if action == "start":
            path = req.get("path")
            if not isinstance(path, str) or not os.path.isabs(path):
                raise RequestError("record start needs \"path\": an absolute path of a new CSV file")
            if self.recorder is not None:
                raise RequestError(f"already recording to {self.recorder.path}")
            rec = self.recorder = CsvRecorder(path, RECORD_FIELDS)

            def opened() -> dict:
                rec.opened.wait(5.0)
                if rec.error:
                    if self.recorder is rec:
                        self.recorder = None
                    raise RequestError(rec.error)
                return {"ok": True, "recording": {"path": path}}

            c.pending.append((req.get("id"), self.spawn(opened)))
            return None
        if action == "stop":
            rec = self.recorder
            if rec is None:
                raise RequestError("not recording")
            self.recorder = None
            rec.stop()

            def closed() -> dict:
                rec.join(10.0)
                return {"ok": True, "recorded": {"path": str(rec.path), "rows": rec.rows,
                                                 "dropped": rec.dropped, "error": rec.error or None}}

            c.pending.append((req.get("id"), self.spawn(closed)))
            return None
        raise RequestError(f"record: action must be \"start\" or \"stop\", got {action!r}")

    def _save(self, c, now, req) -> dict | None:
        saver = self.saver
        if saver is None:
            raise RequestError("the daemon's config did not come from a file: nothing to save to")
        values = self.tuning.dotted_values()     # a snapshot, taken at this tick

        def job() -> dict:
            return {"ok": True, **saver.save(values)}

        c.pending.append((req.get("id"), self.spawn(job)))
        return None

    def _subscribe(self, c, now, req) -> dict:
        rate_max = 1.0 / self.runner.period_s
        rate = req.get("rate_hz", 10.0)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= rate_max:
            raise RequestError(f"subscribe: rate_hz must be a number in (0, {rate_max:g}] "
                               f"(the loop rate), got {rate!r}")
        names = req.get("fields") or list(RECORD_FIELDS)
        if not isinstance(names, list) or not all(isinstance(f, str) for f in names):
            raise RequestError("subscribe: fields must be a list of record field names")
        bad = [f for f in names if f not in RECORD_FIELDS]
        if bad:
            raise RequestError(f"subscribe: unknown field {bad[0]!r}; known: {', '.join(RECORD_FIELDS)}")
        # a rate at or near the loop's gets every record
        period = 1.0 / rate if rate < 0.95 * rate_max else 0.0
        c.sub = _Subscription(period, tuple(names))
        return {"ok": True, "subscribed": {"rate_hz": rate, "fields": names}}

    def _unsubscribe(self, c, now, req) -> dict:
        sub, c.sub = c.sub, None
        return {"ok": True, "sent": sub.sent if sub else 0,
                "dropped_total": sub.dropped_total if sub else 0}


_COMMANDS: dict[str, Callable] = {
    "status": ControlServer._status,
    "get": ControlServer._get,
    "set": ControlServer._set,
    "level": ControlServer._level,
    "resume": ControlServer._resume,
    "record": ControlServer._record,
    "save": ControlServer._save,
    "subscribe": ControlServer._subscribe,
    "unsubscribe": ControlServer._unsubscribe,
}
_FIELDS: dict[str, set] = {
    "status": set(), "get": {"keys"}, "set": {"values"}, "level": set(), "resume": set(),
    "record": {"action", "path"}, "save": set(), "subscribe": {"rate_hz", "fields"},
    "unsubscribe": set(),
}


def _line(obj: dict) -> bytes:
    return (json.dumps(_clean(obj), default=_fallback, allow_nan=False) + "\n").encode()


def _clean(obj):
    """NaN and infinities as null (JSON has neither), all the way down."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def _fallback(obj):
    return str(obj)


def _close(sock: socket.socket) -> None:
    try:
        sock.close()
    except OSError:
        pass


# --------------------------------------------------------------------------- the socket

def bind_control_socket(path: str, group: str = "") -> socket.socket:
    """A listening Unix socket at ``path``, mode 0660, group ``group`` (if given).

    Bound under a temporary name, given its mode and group, then renamed into place, so no
    client ever sees it with looser permissions.  A stale socket (no one listening) is
    replaced; a live one is not.

    Raises
    ------
    OSError
        With a message saying what to do (``strerror`` kept).
    """
    p = Path(path)
    if p.exists() or p.is_symlink():
        if not stat.S_ISSOCK(os.lstat(p).st_mode):
            raise OSError(errno.EEXIST, f"{p} exists and is not a socket: not replacing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(p))
        except OSError:
            pass                       # stale: nobody listens
        else:
            raise OSError(errno.EADDRINUSE, f"another daemon already listens on {p}")
        finally:
            probe.close()
    gid = -1
    if group:
        import grp

        try:
            gid = grp.getgrnam(group).gr_gid
        except KeyError:
            raise OSError(errno.EINVAL, f"daemon.control_group {group!r} is not a group on this "
                                        "host") from None
    tmp = p.with_name(f".{p.name}.{os.getpid()}")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        if tmp.exists():
            tmp.unlink()
        sock.bind(str(tmp))
        os.chmod(tmp, 0o660)
        if gid >= 0:
            os.chown(tmp, -1, gid)
        sock.listen(8)
        os.replace(tmp, p)
    except OSError:
        sock.close()
        if tmp.exists():
            tmp.unlink()
        raise
    sock.setblocking(False)
    return sock


def open_control_server(cfg: Config, runner) -> ControlServer | None:
    """The daemon's control server on ``daemon.control_socket`` (None when it is empty).

    A socket that cannot be made is a warning, not a reason to leave the rig unbalanced.
    """
    path = cfg.daemon.control_socket
    if not path:
        return None
    try:
        listener = bind_control_socket(path, cfg.daemon.control_group)
    except OSError as exc:
        why = exc.strerror or str(exc)
        log.warning("no control socket at %s: %s (set daemon.control_socket to a writable path)",
                    path, why)
        return None
    saver = None
    if cfg.source and os.path.isfile(cfg.source):
        try:
            saver = YamlSaver(cfg.source)
        except OSError as exc:
            log.warning("tune save disabled: cannot read %s: %s", cfg.source, exc)
    log.info("control socket on %s", path)
    return ControlServer(runner, Tuning(cfg), listener, saver=saver, socket_path=path)
