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

This module holds the per-tick slice (:class:`ControlServer`) and the socket's creation; its
parts are one client's connection (:mod:`.control_clients`), the requests and their dispatch
(:mod:`.control_requests`), a subscription's stream (:mod:`.control_subscribe`) and the CSV
recording (:mod:`.control_recording`).
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import stat
import sys
from pathlib import Path
from typing import Callable

from .clock import MonotonicClock
from .config import Config
from .control_clients import (MAX_LINE_BYTES, NO_LINE, RECV_BYTES, ClientConnection,
                              close_quietly)
from .control_recording import RECORD_FIELDS, Recording
from .control_requests import ControlRequests, parse_request, spawn_inline, spawn_thread
from .control_subscribe import SUBSCRIBER_BACKLOG_BYTES, publish
from .tuning import RequestError, Tuning, YamlSaver

__all__ = ["ControlServer", "MAX_LINE_BYTES", "bind_control_socket", "open_control_server",
           "RECORD_FIELDS", "REQUESTS_PER_TICK", "SERVICE_BUDGET_S", "RECV_BYTES",
           "SUBSCRIBER_BACKLOG_BYTES", "SWITCH_INTERVAL_S", "MAX_CLIENTS"]

log = logging.getLogger("balancer.control")

#: Requests handled per tick, all clients together (the rest wait for the next tick).
REQUESTS_PER_TICK = 8
#: Time the server may take per tick before it leaves the rest for the next one, s.
SERVICE_BUDGET_S = 0.0005
#: Clients connected at once; one more is told so and closed.
MAX_CLIENTS = 16
#: The interpreter's thread switch interval while a server runs, s: the workers (``save``'s
#: YAML round trip, the recorder) hold the GIL at most this long before the loop's thread gets
#: it back (Python's default, 5 ms, is a whole control period).
SWITCH_INTERVAL_S = 0.0005

# the workers of slow requests, by their former names (callers and tests pass them as ``spawn``)
_threaded = spawn_thread
_inline = spawn_inline


# --------------------------------------------------------------------------- the server

class ControlServer:
    """Serves the control socket from the loop's thread, a slice of each tick.

    The server accepts clients, takes their lines, hands at most :data:`REQUESTS_PER_TICK`
    requests a tick to :class:`~.control_requests.ControlRequests`, publishes the tick's
    record to the subscribers (:func:`~.control_subscribe.publish`) and to the recording
    (:class:`~.control_recording.Recording`), and sends what each client's socket takes
    (:class:`~.control_clients.ClientConnection`).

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
                 spawn: Callable = spawn_thread, budget_s: float = SERVICE_BUDGET_S,
                 socket_path: str | None = None):
        self.runner = runner
        self.tuning = tuning
        self.listener = listener
        self.saver = saver
        self.timer = timer if timer is not None else MonotonicClock().now
        self.spawn = spawn
        self.budget_s = budget_s
        self.socket_path = socket_path
        self.clients: list[ClientConnection] = []
        self.recording = Recording()
        self.commands = ControlRequests(self)
        self.requests = 0
        self.errors = 0
        self.over_budget = 0
        self.service_max_s = 0.0
        self.service_sum_s = 0.0
        self.services = 0
        self.last_record = None
        if listener is not None:
            listener.setblocking(False)

    # ------------------------------------------------------------------ per tick
    def service(self, now: float, record=None) -> None:
        """One slice of work: accept, read, handle, publish, write.  Never blocks."""
        t_start = self.timer()
        if record is not None:
            self.last_record = record
            self.recording.offer(record)
        self._accept()
        for c in self.clients:
            c.read()
        self._handle(now, t_start)
        if record is not None:
            publish(self.clients, now, record, self.runner.period_s)
        for c in self.clients:
            c.poll_pending()
            c.flush()
        if any(c.closed for c in self.clients):
            for c in self.clients:
                if c.closed:
                    c.close()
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
        c = ClientConnection(sock)
        if len(self.clients) >= MAX_CLIENTS:
            c.send({"ok": False, "error": f"too many clients ({MAX_CLIENTS})"})
            c.flush()
            c.close()
            return
        self.clients.append(c)

    def close(self) -> None:
        """Close every client and the listener, stop a recording, remove the socket file."""
        for c in self.clients:
            c.close()
        self.clients = []
        self.recording.close()
        if self.listener is not None:
            close_quietly(self.listener)
            self.listener = None
            if self.socket_path:
                try:
                    os.unlink(self.socket_path)
                except OSError:
                    pass

    # ------------------------------------------------------------------ within a slice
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

    def _handle(self, now: float, t_start: float) -> None:
        """Requests round-robin over the clients, within the tick's count and time budget."""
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
                line = c.next_line()
                if line is NO_LINE:
                    continue
                progress = True
                budget -= 1
                self._request(c, now, line)

    def _request(self, c: ClientConnection, now: float, line: bytes | None) -> None:
        self.requests += 1
        rid = None
        try:
            req = parse_request(line)
            rid = req.get("id")
            reply = self.commands.dispatch(c, now, req)
        except RequestError as exc:
            self.errors += 1
            reply = {"ok": False, "error": str(exc)}
        if reply is None:
            return              # deferred: sent when the worker is done
        if rid is not None:
            reply["id"] = rid
        c.send(reply)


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
