"""Frames out: a host-to-firmware message encoded, numbered and written whole on the port.

:class:`Transmitter` encodes with the open port's own frame number
(:attr:`~.link_port.LinkPort.tx_seq`), writes the frame whole or not at all, counts what did
not go out, and remembers when bytes last went out (the keepalive's clock).  A write that
fails is a lost device: it tells the link, which closes the port and reconnects.  Which
message may go out when (a SERVO only while ready) is the link's business, not this one's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from firmware_protocol import Heartbeat, Message, encode

from .link_connection import Connection
from .link_counters import LinkCounters
from .link_port import IO_ERRORS

__all__ = ["Transmitter"]


class Transmitter:
    """Writes the link's frames on the connection's current port.

    Parameters
    ----------
    conn : Connection
        Whose port is written (none while closed: the frame is dropped and counted).
    counters : LinkCounters
        ``tx_dropped`` and ``heartbeats_sent`` are counted here.
    device_lost : callable(now, exc)
        Called when a write fails (the link closes the port and schedules a reconnect).
    keepalive_s : float
        Send a HEARTBEAT when nothing went out for this long (:meth:`keepalive`), s.

    Attributes
    ----------
    last_tx_s : float
        Host time bytes last went out, whole or not (-inf before any), s.
    """

    __slots__ = ("_conn", "_counters", "_device_lost", "keepalive_s", "last_tx_s")

    def __init__(self, conn: Connection, counters: LinkCounters,
                 device_lost: Callable[[float, BaseException], None], keepalive_s: float):
        self._conn = conn
        self._counters = counters
        self._device_lost = device_lost
        self.keepalive_s = float(keepalive_s)
        self.last_tx_s = -math.inf

    def put(self, message: Message, now: float) -> bool:
        """Encode ``message`` (its own ``seq`` ignored) and write it at host time ``now``;
        return whether the frame went out whole.  I/O errors never escape.

        Raises
        ------
        ValueError
            A non-finite or out-of-range field, before any I/O (``firmware_protocol``).
        """
        port = self._conn.port
        frame = encode(message, seq=port.tx_seq if port is not None else 0)
        if port is None:
            self._counters.tx_dropped += 1
            return False
        try:
            whole = port.write(frame)
        except IO_ERRORS as exc:
            self._device_lost(now, exc)
            self._counters.tx_dropped += 1
            return False
        if whole is not None:
            self.last_tx_s = now  # bytes went out, whole or not
        return bool(whole)

    def keepalive(self, now: float) -> None:
        """A HEARTBEAT if nothing went out for :attr:`keepalive_s`: the firmware's session
        must survive a host that is holding level, not commanding."""
        if now - self.last_tx_s >= self.keepalive_s and self.put(Heartbeat(), now):
            self._counters.heartbeats_sent += 1
