"""The serial link to the rig's microcontroller: open, handshake, frames in and out, survive.

Non-blocking and single-threaded: the runner's loop calls :meth:`Link.poll` every tick, which
reads whatever bytes are waiting (never a fixed count under a timeout), decodes them, and runs
the link's timers from the ``now`` it is given -- HELLO resends, silence detection, keepalive,
reconnect backoff.  Nothing here sleeps, so the same link runs against a real port, a pty and
an in-process cable in lock-step virtual time.

State machine (``link.state``)::

    closed --open ok--> handshaking --IDENTIFY ok--> ready
      ^                    ^    |                      |
      |                    |    +-- mismatch: closed for good, poll() raises ProtocolMismatch
      |                    +------- silence > link_lost_after_s, or BOOT (firmware reset)
      +--- I/O error (device unplugged): retry opening with exponential backoff

Its parts: :mod:`.link_session` (the state machine above: handshake, timers, the dispatch
of received frames by type), :mod:`.link_tx` (frames out), :mod:`.link_connection` and
:mod:`.link_port` (the port across reconnects; reads, whole-frame writes, frame numbers),
:mod:`.reconnect` (when to reopen a port), :mod:`.link_counters` (what is counted); this
module puts them together behind the link's API.

Exceptions: serial and OS errors never leave :meth:`poll` or :meth:`send` (they become
``device_lost`` events and a reconnect).  The one exception :meth:`poll` raises is
:class:`ProtocolMismatch`: the firmware speaks another protocol, and running anyway could
turn its bytes into wrong servo commands.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import attrgetter
from typing import Protocol

from firmware_protocol import HOST_TO_FIRMWARE, FrameDecoder, Identify, Level, Message, Servo

from .clock import MonotonicClock
from .handshake import ProtocolMismatch
from .link_connection import Connection
from .link_counters import LinkCounters
from .link_events import MAX_EVENTS, EventLog, LinkEvent, LinkEventKind
from .link_port import IO_ERRORS, TX_QUEUE_LIMIT_BYTES, SerialLike, open_serial
from .link_session import LinkState, Session
from .link_tx import Transmitter
from .reconnect import ReconnectPolicy

__all__ = [
    "Link",
    "LinkState",
    "LinkEvent",
    "LinkEventKind",
    "LinkCounters",
    "ReconnectPolicy",
    "ProtocolMismatch",
    "open_serial",
    "KEEPALIVE_S",
    "TX_QUEUE_LIMIT_BYTES",
    "MAX_EVENTS",
]

#: Send a HEARTBEAT when nothing was sent for this long while ready, so that the firmware's
#: session (SESSION_TIMEOUT_S = 1 s) survives a host that is holding level, not commanding.
KEEPALIVE_S = 0.25
_READY = LinkState.READY


class Clock(Protocol):
    def now(self) -> float: ...




def _check_settings(**seconds: float) -> None:
    """Every setting a positive finite number of seconds, and the backoff bounds in order."""
    for name, value in seconds.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"Link {name} must be a positive number of seconds, got {value!r}")
    if seconds["reconnect_max_s"] < seconds["reconnect_min_s"]:
        raise ValueError(f"Link reconnect_max_s ({seconds['reconnect_max_s']}) < reconnect_min_s "
                         f"({seconds['reconnect_min_s']})")


class Link:
    """Serial link to the firmware: handshake, decode, counters, reconnects.

    Parameters
    ----------
    url : str
        What to open: ``/dev/ttyACM0``, a pty or symlink path, ``loop://``, ``spy://...``.
    baudrate : int
        UART baud rate (ignored by USB-CDC, which runs at USB speed).
    link_lost_after_s : float
        Silence (no valid frame) while ready after which the link counts as lost and
        re-handshakes (a few tens of BALL periods: one lost frame is not a lost link).
    handshake_timeout_s : float
        HELLO is resent this often until IDENTIFY answers.
    reconnect_min_s, reconnect_max_s : float
        Bounds of the exponential backoff between attempts to reopen a vanished device:
        quick when a USB hub hiccups, gentle when the rig is unplugged for the day.
    clock : object with ``now() -> float``, optional
        Monotonic seconds; used when ``poll()`` is given no ``now`` and by ``send`` and
        ``wait_ready``.  Injected so tests and lock-step runs control time.  Default:
        :class:`~balancer_daemon.clock.MonotonicClock`.
    opener : callable(url, baudrate) -> serial-like, optional
        Opens the port; default :func:`open_serial`.  Injected so tests can use fakes.
    keepalive_s : float
        HEARTBEAT interval while ready and otherwise silent (see :data:`KEEPALIVE_S`).
    """

    def __init__(
        self,
        url: str,
        baudrate: int = 115200,
        link_lost_after_s: float = 0.2,
        handshake_timeout_s: float = 0.5,
        reconnect_min_s: float = 0.05,
        reconnect_max_s: float = 2.0,
        *,
        clock: Clock | None = None,
        opener: Callable[[str, int], SerialLike] | None = None,
        keepalive_s: float = KEEPALIVE_S,
    ):
        _check_settings(link_lost_after_s=link_lost_after_s,
                        handshake_timeout_s=handshake_timeout_s, reconnect_min_s=reconnect_min_s,
                        reconnect_max_s=reconnect_max_s, keepalive_s=keepalive_s)
        self.url = url
        self.baudrate = int(baudrate)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        #: When to (re)open the port after a failure.
        self.reconnect = ReconnectPolicy(reconnect_min_s, reconnect_max_s)
        self.decoder = FrameDecoder(on_drop=self._on_drop)
        self.counters = LinkCounters(dropped=self.decoder.dropped)  # the decoder's live dict
        self._events = EventLog(MAX_EVENTS)
        self._conn = Connection(url, self.baudrate, opener if opener is not None else open_serial,
                                self.reconnect, self.counters, self._events)
        self._tx = Transmitter(self._conn, self.counters, self._device_lost, keepalive_s)
        self._session = Session(self._tx, self._conn, self.counters, self._events, self.reconnect,
                                handshake_timeout_s, link_lost_after_s)

    @classmethod
    def from_config(cls, serial_cfg, url: str, *, clock: "Clock",
                    opener: Callable[[str, int], SerialLike] | None = None) -> "Link":
        """The link as the config's ``serial`` section sets it up (daemon and simulator).

        Parameters
        ----------
        serial_cfg : the ``serial`` section of a Config
        url : str
            What to open (the config's ``serial.url`` is only the daemon's default).
        clock : object with ``now()``
        opener : callable(url, baudrate) -> serial-like, optional
        """
        s = serial_cfg
        return cls(url=url, baudrate=s.baudrate, link_lost_after_s=s.link_lost_after_s,
                   handshake_timeout_s=s.handshake_timeout_s, reconnect_min_s=s.reconnect_min_s,
                   reconnect_max_s=s.reconnect_max_s, clock=clock, opener=opener)

    # ------------------------------------------------------------------ public API
    def _set_state(self, value: LinkState) -> None:
        self._session.state = value

    # (a C-level getter: the runner reads it every tick)
    state = property(attrgetter("_session.state"), _set_state,
                     doc="Where the link is (:class:`LinkState`).")

    @property
    def identify(self) -> Identify | None:
        """The last IDENTIFY the firmware sent (kept across resets until a new one arrives)."""
        return self._session.identify

    @property
    def mismatch(self) -> ProtocolMismatch | None:
        """The ProtocolMismatch that stopped the link, if any."""
        return self._session.mismatch

    @property
    def link_lost_after_s(self) -> float:
        return self._session.link_lost_after_s

    @property
    def keepalive_s(self) -> float:
        return self._tx.keepalive_s

    @property
    def reconnect_min_s(self) -> float:
        return self.reconnect.min_s

    @property
    def reconnect_max_s(self) -> float:
        return self.reconnect.max_s

    @property
    def handshake_timeout_s(self) -> float:
        return self._session.handshake.timeout_s

    @property
    def is_open(self) -> bool:
        return self._conn.port is not None

    def drain_events(self) -> list[LinkEvent]:
        """Return and forget the events since the last call, oldest first."""
        return self._events.drain()

    @property
    def events(self) -> list[LinkEvent]:
        """The undrained events (a copy), oldest first."""
        return self._events.snapshot()

    def poll(self, now: float | None = None) -> list[Message]:
        """Read what is waiting, run the timers; return the firmware's messages.

        Returned: every valid firmware message received while ready, plus the IDENTIFY that
        completes a handshake and the BOOT that ends a session (a firmware reset).  Messages
        arriving while closed or handshaking are counted in ``ignored_rx``, not returned:
        until IDENTIFY matched, nobody knows what the bytes mean.

        Raises
        ------
        ProtocolMismatch
            The firmware speaks another protocol version or schema (raised on this and
            every later call; the port is closed and never reopened).
        """
        if now is None:
            now = self.clock.now()
        session = self._session
        if session.mismatch is not None:
            raise session.mismatch
        if self._conn.port is None:
            if not self._conn.open_if_due(now):
                return []
            self.decoder.reset()  # a partial frame from before belongs to no one
            session.start(now)
        messages = self._read(now)
        if session.mismatch is not None:
            raise session.mismatch
        if self._conn.port is not None:
            session.run_timers(now)
        return messages

    def wait_until(self, deadline: float, spin: tuple[float, float] | None = None) -> bool:
        """Block until bytes wait on the port or the clock reaches ``deadline``; returns
        whether the port may have bytes (the caller polls either way); within ``spin``
        ``(from, to)`` it waits without sleeping.  Never raises
        (:meth:`~.link_connection.Connection.wait_readable`)."""
        return self._conn.wait_readable(self.clock, deadline, spin)

    def send(self, message: Message) -> bool:
        """Write one host-to-firmware message; return whether its frame went out whole.

        The link numbers frames itself (one u16 sequence counter per connection), so the
        message's own ``seq`` is ignored.  A SERVO is refused (``tx_refused``) unless the
        link is ready: until IDENTIFY matched, nobody knows what the firmware makes of it.
        I/O errors never escape: they close the port and schedule a reconnect.

        Raises
        ------
        ValueError
            The message has a non-finite or out-of-range field (see ``firmware_protocol``).
        TypeError
            ``message`` is not a host-to-firmware protocol message.
        """
        if getattr(message, "DIRECTION", None) != HOST_TO_FIRMWARE:
            raise TypeError(f"Link.send takes host-to-firmware messages, not {message!r}")
        if isinstance(message, Servo) and self._session.state is not _READY:
            self.counters.tx_refused += 1
            return False
        return self._tx.put(message, self.clock.now())

    def wait_ready(self, timeout_s: float) -> bool:
        """Poll until ready or ``timeout_s`` passes (CLI convenience; the loop never needs it).

        Waits with the clock's ``sleep_until`` if it has one, else the monotonic clock's, in
        millisecond steps.  Returns whether the link is ready.  Raises ProtocolMismatch.
        """
        deadline = self.clock.now() + timeout_s
        while True:
            now = self.clock.now()
            self.poll(now)
            if self.state is LinkState.READY:
                return True
            if now >= deadline or self._conn.closed_by_user:
                return False
            wake = min(deadline, now + 0.001)
            sleep_until = getattr(self.clock, "sleep_until", None) or MonotonicClock().sleep_until
            sleep_until(wake)

    def close(self) -> None:
        """Close the port and stay closed (poll() no longer reopens it)."""
        if self._conn.close():
            self._events.add(self.clock.now(), LinkEventKind.CLOSED,
                             f"{self.url} closed by the host")
        self._session.state = LinkState.CLOSED

    def level_and_close(self) -> None:
        """Send LEVEL (best effort, whatever the state) and close: the orderly way out."""
        if self._conn.port is not None:
            self._tx.put(Level(), self.clock.now())
        self.close()

    # ------------------------------------------------------------------ internals
    def _device_lost(self, now: float, exc: BaseException) -> None:
        self._conn.lost(now, exc)
        self._session.state = LinkState.CLOSED

    def _on_drop(self, reason: str, frame: bytes) -> None:
        self._session.on_drop(reason, frame)

    def _read(self, now: float) -> list[Message]:
        try:
            data = self._conn.port.read()
        except IO_ERRORS as exc:
            self._device_lost(now, exc)
            return []
        if not data:
            return []
        out: list[Message] = []
        session = self._session
        for msg in self.decoder.feed(data):
            if session.mismatch is not None or self._conn.port is None:
                break
            if session.accept(now, msg):
                out.append(msg)
        if session.mismatch is not None and self._conn.port is not None:
            session.refuse(now, session.mismatch)
        return out
