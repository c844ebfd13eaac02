"""The session with the firmware on an open port: handshake, firmware resets, silence.

:class:`Session` is the link's state machine (``closed -> handshaking -> ready``, see
:mod:`.link`): it sends HELLO until an IDENTIFY matches (:class:`~.handshake.Handshake`),
refuses a firmware that speaks another protocol (for good), starts over on a BOOT or when
the firmware falls silent while ready, and keeps a quiet link alive with HEARTBEATs.  Each
received frame comes here, dispatched by message type (``{type: handler}``); it says
whether the link's caller gets it.  Opening and losing the port is the link's business.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum

from firmware_protocol import FIRMWARE_TO_HOST, Boot, Hello, Identify, Message

from .handshake import Handshake, ProtocolMismatch
from .link_connection import Connection
from .link_counters import LinkCounters, SeqTracker
from .link_events import EventLog, LinkEventKind
from .link_tx import Transmitter
from .reconnect import ReconnectPolicy

__all__ = ["LinkState", "Session"]


class LinkState(str, Enum):
    """Where the link is.  A ``str`` enum: ``link.state == "ready"`` works."""

    CLOSED = "closed"
    HANDSHAKING = "handshaking"
    READY = "ready"

    def __str__(self) -> str:
        return self.value


_READY, _HANDSHAKING, _CLOSED = LinkState.READY, LinkState.HANDSHAKING, LinkState.CLOSED


class Session:
    """The link's session state, its handshake and its timers.

    Parameters
    ----------
    tx : Transmitter
        Sends HELLO and HEARTBEAT.
    conn : Connection
        Dropped for good on a protocol mismatch.
    counters : LinkCounters
    events : EventLog
    reconnect : ReconnectPolicy
        Told when the link is up (the backoff starts over).
    handshake_timeout_s : float
        HELLO is resent this often until IDENTIFY answers.
    link_lost_after_s : float
        Silence while ready after which the session starts over.

    Attributes
    ----------
    state : LinkState
    identify : Identify or None
        The last IDENTIFY the firmware sent (kept across resets until a new one arrives).
    mismatch : ProtocolMismatch or None
        The mismatch that stopped the link, if any.
    handshake : Handshake
    last_rx_s : float
        Host time of the last valid frame (-inf before any), s.
    """

    def __init__(self, tx: Transmitter, conn: Connection, counters: LinkCounters,
                 events: EventLog, reconnect: ReconnectPolicy, handshake_timeout_s: float,
                 link_lost_after_s: float):
        self._tx = tx
        self._conn = conn
        self.counters = counters
        self._events = events
        self._reconnect = reconnect
        self.handshake = Handshake(handshake_timeout_s)
        self.link_lost_after_s = float(link_lost_after_s)
        self._seq = SeqTracker(counters)
        self.state = _CLOSED
        self.identify: Identify | None = None
        self.mismatch: ProtocolMismatch | None = None
        self.last_rx_s = -math.inf
        # received firmware messages by type; any other type goes to _rx_other
        self._rx_handlers: dict[type, Callable[[float, Message], bool]] = {
            Boot: self._rx_boot, Identify: self._rx_identify}

    def start(self, now: float) -> None:
        """Handshake from the start (a new port, a reset, a silence): HELLO right away."""
        self.state = _HANDSHAKING
        self._seq.restart()
        self.handshake.restart()
        self._send_hello(now)

    def refuse(self, now: float, mismatch: ProtocolMismatch) -> None:
        """Stop for good: the firmware speaks another protocol."""
        self.mismatch = mismatch
        self._events.add(now, LinkEventKind.PROTOCOL_MISMATCH, str(mismatch))
        self._conn.drop()
        self.state = _CLOSED

    def on_drop(self, reason: str, frame: bytes) -> None:
        """The decoder dropped a frame: while handshaking it may say the protocol differs."""
        if self.state is _HANDSHAKING and self.mismatch is None:
            self.mismatch = Handshake.mismatch_in_drop(reason, frame)

    def accept(self, now: float, msg: Message) -> bool:
        """Update the session from one decoded frame; return whether the caller gets it."""
        if msg.DIRECTION != FIRMWARE_TO_HOST:
            self.counters.ignored_rx += 1  # our own frames echoed (loop://), or a confused peer
            return False
        self.counters.frames_rx += 1
        self.last_rx_s = now
        return self._rx_handlers.get(type(msg), self._rx_other)(now, msg)

    def run_timers(self, now: float) -> None:
        """HELLO resends while handshaking; silence and keepalive while ready."""
        if self.state is _HANDSHAKING:
            if self.handshake.due(now):
                self._send_hello(now)
        elif self.state is _READY:
            if now - self.last_rx_s > self.link_lost_after_s:
                self.counters.link_losses += 1
                self._events.add(now, LinkEventKind.LINK_LOST,
                                 f"no valid frame for {now - self.last_rx_s:.3f} s; "
                                 "re-handshaking")
                self.start(now)
            else:
                self._tx.keepalive(now)

    # ------------------------------------------------------------------ internals
    def _send_hello(self, now: float) -> None:
        if self.handshake.hello_sent(now):
            n = self.handshake.hellos
            self._events.add(now, LinkEventKind.HANDSHAKE_RETRY,
                             f"no IDENTIFY after {n - 1} HELLO(s); resending")
        if self._tx.put(Hello(), now):
            self.counters.hellos_sent += 1

    def _rx_other(self, now: float, msg: Message) -> bool:
        self._seq.track(msg.seq, self.state is _READY)
        if self.state is _READY:
            return True
        self.counters.ignored_rx += 1
        return False

    def _rx_identify(self, now: float, msg: Identify) -> bool:
        self._seq.track(msg.seq, self.state is _READY)
        mismatch = Handshake.mismatch(msg)
        if mismatch is not None:
            self.refuse(now, mismatch)
            return False
        was_ready = self.state is _READY
        self.identify = msg
        if not was_ready:
            self._ready(now, msg)
        return True

    def _rx_boot(self, now: float, msg: Boot) -> bool:
        self._seq.restart(msg.seq)  # the firmware's counter restarted
        detail = f"reset cause {msg.reset_cause}, firmware build 0x{msg.firmware_build:08X}"
        if self.state is _READY:
            self.counters.firmware_resets += 1
            self._events.add(now, LinkEventKind.FIRMWARE_RESET,
                             f"firmware reset while ready ({detail})")
            self.start(now)  # it just booted and is listening: HELLO right away
            return True
        self._events.add(now, LinkEventKind.BOOT, f"firmware booted ({detail})")
        self.handshake.restart()  # a fresh start for the firmware, not a retry
        self._send_hello(now)
        return False

    def _ready(self, now: float, msg: Identify) -> None:
        self.state = _READY
        self.counters.handshakes += 1
        self._reconnect.connected()
        self.handshake.answered()
        self._events.add(now, LinkEventKind.READY,
                         f"firmware build 0x{msg.firmware_build:08X}, protocol "
                         f"{msg.protocol_version}, schema 0x{msg.schema_hash:08X}, "
                         f"{msg.scan_rate_hz:g} Hz scans, watchdog {msg.watchdog_s * 1e3:g} ms")
