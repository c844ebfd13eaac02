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
import sys
import threading
from dataclasses import dataclass, field, fields as dc_fields
from pathlib import Path
from typing import Callable

from .clock import MonotonicClock
from .config import Config
from .tuning import (LIVE_KEYS, RequestError, Tuning, YamlSaver, _short, describe_trajectory,
                     setpoint)

__all__ = ["ControlServer", "MAX_LINE_BYTES", "bind_control_socket", "open_control_server",
           "RECORD_FIELDS", "REQUESTS_PER_TICK", "SERVICE_BUDGET_S"]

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
#: The interpreter's thread switch interval while a server runs, s: the workers (``save``'s
#: YAML round trip, the recorder) hold the GIL at most this long before the loop's thread gets
#: it back (Python's default, 5 ms, is a whole control period).
SWITCH_INTERVAL_S = 0.0005
_NO_LINE = object()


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
            "pid": os.getpid(),           # whom to send SIGHUP (reload) or SIGTERM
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
            "trajectory": describe_trajectory(loop.trajectory),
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
                out[k] = setpoint(loop, now)
            elif short == "trajectory":
                out[k] = describe_trajectory(loop.trajectory)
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
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    return ControlServer(runner, Tuning(cfg), listener, saver=saver, socket_path=path)
