"""The control socket's requests: a line parsed into a request, dispatched by its ``cmd``
through a table ``{request name: handler}``, each handler answering with its reply.

A handler answers a dict (the reply), or None when a worker makes the reply (``save``,
``record``: the client's :meth:`~.control_clients.ClientConnection.defer` holds its poll), or
raises :class:`~.tuning.RequestError`, whose words are the refusal.  The protocol is
``docs/CONTROL.md``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
from typing import Callable

from .control_clients import MAX_LINE_BYTES, jsonable
from .control_subscribe import Subscription
from .tuning import LIVE_KEYS, RequestError, _short, describe_trajectory, setpoint

__all__ = ["ControlRequests", "parse_request", "spawn_thread", "spawn_inline"]

log = logging.getLogger("balancer.control")


def spawn_thread(fn: Callable[[], dict]) -> Callable[[], dict | None]:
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


def spawn_inline(fn: Callable[[], dict]) -> Callable[[], dict | None]:
    """Run ``fn`` at once (tests: the reply is ready on the next service)."""
    try:
        reply = fn()
    except RequestError as exc:
        reply = {"ok": False, "error": str(exc)}
    return lambda: reply


def parse_request(line: bytes | None) -> dict:
    """The request object of one line (None: the line was over-long).

    Raises
    ------
    RequestError
        An over-long or empty line, malformed JSON, JSON that is not an object.
    """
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
    return req


class ControlRequests:
    """The handlers of the protocol's requests, on the state of one server.

    Parameters
    ----------
    server : ControlServer
        What the handlers read and change: ``runner`` (its loop is tuned, its link and
        stats reported), ``tuning``, ``saver``, ``spawn``, ``recording``, ``clients``, the
        per-tick timing and ``last_record``.  Read at each request (a reload replaces
        ``saver``; tests replace ``spawn``).
    """

    def __init__(self, server):
        self.server = server

    def dispatch(self, c, now: float, req: dict) -> dict | None:
        """The reply to ``req`` from client ``c`` at loop time ``now`` (None: deferred)."""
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
        srv = self.server
        r = srv.runner
        loop = r.loop
        sup = loop.supervisor
        link = r.link
        st = r.stats
        ref = loop._sample(now - loop.t0)
        counters = getattr(link, "counters", None)
        ident = getattr(link, "identify", None)
        rec = srv.last_record
        return {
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
                     "control_mean_ms": 1e3 * srv.service_sum_s / max(1, srv.services),
                     "control_max_ms": 1e3 * srv.service_max_s},
            "reference": {"x": ref[0], "y": ref[1], "vx": ref[2], "vy": ref[3]},
            "trajectory": describe_trajectory(loop.trajectory),
            "ball": None if rec is None else {k: jsonable(getattr(rec, k)) for k in
                                              ("x_est", "y_est", "vx_est", "vy_est", "phi_x", "phi_y")},
            "recording": srv.recording.info(),
            "clients": len(srv.clients),
        }

    def _get(self, c, now, req) -> dict:
        keys = req.get("keys") or list(LIVE_KEYS)
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            raise RequestError("get: keys must be a list of key names")
        vals = self.server.tuning.values()
        loop = self.server.runner.loop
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
        apply = self.server.tuning.prepare(req.get("values"), self.server.runner.loop, now)
        extra = apply()
        log.info("tuning changed at %.3f s: %s", now, json.dumps(req.get("values"))[:300])
        return {"ok": True, "t": now, "values": self._get(c, now, {})["values"], **extra}

    def _level(self, c, now, req) -> dict:
        loop = self.server.runner.loop
        loop.fault(now, "level requested (balancer level); `balancer tune resume` to balance")
        return {"ok": True, "state": loop.supervisor.state.name}

    def _resume(self, c, now, req) -> dict:
        loop = self.server.runner.loop
        if loop.supervisor.state.name != "FAULT":
            return {"ok": True, "state": loop.supervisor.state.name, "note": "nothing to resume"}
        link_state = str(getattr(self.server.runner.link, "state", "ready"))
        if link_state != "ready":
            raise RequestError(f"the link to the rig is {link_state}: resume once it is connected "
                               "(the plate stays level meanwhile)")
        loop.clear_fault(now, "resumed by the operator (balancer tune resume)")
        return {"ok": True, "state": loop.supervisor.state.name}

    def _record(self, c, now, req) -> None:
        action = req.get("action")
        recording, spawn = self.server.recording, self.server.spawn
        if action == "start":
            c.defer(req.get("id"), recording.start(req.get("path"), spawn))
        elif action == "stop":
            c.defer(req.get("id"), recording.stop(spawn))
        else:
            raise RequestError(f"record: action must be \"start\" or \"stop\", got {action!r}")
        return None

    def _save(self, c, now, req) -> None:
        saver = self.server.saver
        if saver is None:
            raise RequestError("the daemon's config did not come from a file: nothing to save to")
        values = self.server.tuning.dotted_values()     # a snapshot, taken at this tick

        def job() -> dict:
            return {"ok": True, **saver.save(values)}

        c.defer(req.get("id"), self.server.spawn(job))
        return None

    def _subscribe(self, c, now, req) -> dict:
        c.sub = Subscription.from_request(req, self.server.runner.period_s)
        names = list(c.sub.fields)
        return {"ok": True, "subscribed": {"rate_hz": req.get("rate_hz", 10.0), "fields": names}}

    def _unsubscribe(self, c, now, req) -> dict:
        sub, c.sub = c.sub, None
        return {"ok": True, **(sub.summary() if sub else {"sent": 0, "dropped_total": 0})}


_COMMANDS: dict[str, Callable] = {
    "status": ControlRequests._status,
    "get": ControlRequests._get,
    "set": ControlRequests._set,
    "level": ControlRequests._level,
    "resume": ControlRequests._resume,
    "record": ControlRequests._record,
    "save": ControlRequests._save,
    "subscribe": ControlRequests._subscribe,
    "unsubscribe": ControlRequests._unsubscribe,
}
#: The fields each request takes besides ``cmd`` and ``id``.
_FIELDS: dict[str, set] = {
    "status": set(), "get": {"keys"}, "set": {"values"}, "level": set(), "resume": set(),
    "record": {"action", "path"}, "save": set(), "subscribe": {"rate_hz", "fields"},
    "unsubscribe": set(),
}
