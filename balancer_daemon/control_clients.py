"""One client of the control socket: its line buffering, the line size limit, its write
queue and backpressure, and the JSON line encoding of what it is sent.

Nothing here blocks: the socket is non-blocking, :meth:`ClientConnection.read` takes what has
arrived, :meth:`ClientConnection.flush` sends what the socket takes.  A client that goes away
(perhaps mid-line) or whose replies pile up unread is marked ``closed``; the server forgets it.
"""

from __future__ import annotations

import json
import logging
import math
import socket
from dataclasses import dataclass, field

__all__ = ["ClientConnection", "MAX_LINE_BYTES", "RECV_BYTES", "CLIENT_BACKLOG_BYTES", "NO_LINE",
           "encode_line", "jsonable", "close_quietly"]

log = logging.getLogger("balancer.control")

#: A request line longer than this (bytes, newline excluded) is refused.
MAX_LINE_BYTES = 16384
#: Bytes read from one client per tick.
RECV_BYTES = 65536
#: Unsent bytes (replies) after which a client that never reads is disconnected.
CLIENT_BACKLOG_BYTES = 1 << 20
#: :meth:`ClientConnection.next_line`'s answer when no complete line is waiting.
NO_LINE = object()


@dataclass
class ClientConnection:
    """A connected client: bytes in, lines out, replies queued.

    Attributes
    ----------
    sock : socket.socket
        Non-blocking, connected.
    rbuf, wbuf : bytearray
        Received bytes not yet split into lines; encoded lines not yet sent.
    skipping : bool
        Inside an over-long line: what comes is discarded up to its newline.
    sub : Subscription or None
        The client's telemetry subscription (:mod:`.control_subscribe`).
    closed : bool
        Gone, or disconnected by us: dropped at the end of the server's slice.
    pending : list of (id, poll)
        Replies still being made by a worker; ``poll()`` gives the reply once done.
    """

    sock: socket.socket
    rbuf: bytearray = field(default_factory=bytearray)
    wbuf: bytearray = field(default_factory=bytearray)
    skipping: bool = False
    sub: object = None
    closed: bool = False
    pending: list = field(default_factory=list)

    def read(self) -> None:
        """Take what has arrived (up to :data:`RECV_BYTES`); never waits."""
        if self.closed or len(self.rbuf) >= RECV_BYTES:
            return      # requests still queued: read more once they are handled (the
            #             client's own socket buffer then holds it back, not our memory)
        try:
            data = self.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.closed = True
            return
        if not data:
            self.closed = True       # gone (perhaps mid-line: the partial line is dropped)
            return
        self.rbuf += data

    def next_line(self):
        """The next complete line (bytes, newline excluded), ``None`` for an over-long one,
        or :data:`NO_LINE` when no complete line is waiting."""
        while not self.closed:
            nl = self.rbuf.find(b"\n")
            if self.skipping:
                if nl < 0:
                    self.rbuf.clear()
                    return NO_LINE
                del self.rbuf[: nl + 1]
                self.skipping = False
                continue
            if nl < 0:
                if len(self.rbuf) > MAX_LINE_BYTES:
                    self.rbuf.clear()
                    self.skipping = True
                    return None
                return NO_LINE
            line = bytes(self.rbuf[:nl])
            del self.rbuf[: nl + 1]
            return None if len(line) > MAX_LINE_BYTES else line
        return NO_LINE

    def send(self, obj: dict) -> None:
        """Queue ``obj`` as one line; past :data:`CLIENT_BACKLOG_BYTES` unsent, disconnect."""
        self.wbuf += encode_line(obj)
        if len(self.wbuf) > CLIENT_BACKLOG_BYTES:
            log.warning("control client does not read its replies: disconnected")
            self.closed = True

    def defer(self, rid, poll) -> None:
        """A reply a worker is making: sent by :meth:`poll_pending` once ``poll()`` has it."""
        self.pending.append((rid, poll))

    def poll_pending(self) -> None:
        """Queue the deferred replies that are ready, in the order they became ready."""
        if not self.pending:
            return
        keep = []
        for rid, poll in self.pending:
            reply = poll()
            if reply is None:
                keep.append((rid, poll))
                continue
            if rid is not None:
                reply["id"] = rid
            self.send(reply)
        self.pending = keep

    def flush(self) -> None:
        """Send what the socket takes now; the rest stays queued."""
        while self.wbuf and not self.closed:
            try:
                n = self.sock.send(self.wbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.closed = True
                return
            del self.wbuf[:n]

    def close(self) -> None:
        close_quietly(self.sock)


def jsonable(v):
    """A value for JSON: a NaN or an infinity is null (JSON has neither)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def encode_line(obj: dict) -> bytes:
    """``obj`` as one line of JSON, NaN as null, anything else unknown as its ``str``."""
    return (json.dumps(_clean(obj), default=str, allow_nan=False) + "\n").encode()


def _clean(obj):
    """NaN and infinities as null, all the way down."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def close_quietly(sock: socket.socket) -> None:
    """Close ``sock``; an error closing it changes nothing for anyone."""
    try:
        sock.close()
    except OSError:
        pass
