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

Exceptions: serial and OS errors never leave :meth:`poll` or :meth:`send` (they become
``device_lost`` events and a reconnect).  The one exception :meth:`poll` raises is
:class:`ProtocolMismatch`: the firmware speaks another protocol, and running anyway could
turn its bytes into wrong servo commands.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any, Protocol

import serial

from firmware_protocol import (
    FIRMWARE_TO_HOST,
    HOST_TO_FIRMWARE,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Message,
    Servo,
    encode,
)

__all__ = [
    "Link",
    "LinkState",
    "LinkEvent",
    "LinkCounters",
    "ProtocolMismatch",
    "open_serial",
    "KEEPALIVE_S",
    "TX_QUEUE_LIMIT_BYTES",
]

#: Send a HEARTBEAT when nothing was sent for this long while ready, so that the firmware's
#: session (SESSION_TIMEOUT_S = 1 s) survives a host that is holding level, not commanding.
KEEPALIVE_S = 0.25
#: Don't write while more than this is still queued in the OS for the device: at 115200 baud
#: that is ~22 ms of backlog, and stale servo commands only add latency.
TX_QUEUE_LIMIT_BYTES = 256
#: Largest read per poll: bounds one tick's work if a backlog built up.
MAX_READ_BYTES = 65536
#: Events kept for drain_events(); older ones are discarded so an undrained link can't grow.
MAX_EVENTS = 256


class LinkState(str, Enum):
    """Where the link is.  A ``str`` enum: ``link.state == "ready"`` works."""

    CLOSED = "closed"
    HANDSHAKING = "handshaking"
    READY = "ready"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class LinkEvent:
    """Something that happened to the link, for logs and for the runner's state machine.

    ``kind`` is one of: ``opened``, ``open_failed``, ``reconnect_attempt``, ``device_lost``,
    ``handshake_retry``, ``boot``, ``ready``, ``link_lost``, ``firmware_reset``,
    ``protocol_mismatch``, ``closed``.
    """

    time_s: float
    kind: str
    detail: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


class ProtocolMismatch(Exception):
    """The firmware speaks another protocol version or message schema: refuse to run.

    ``str(exc)`` is one line saying what was expected and what was got.
    """

    def __init__(self, expected_version: int, got_version: int, expected_schema_hash: int,
                 got_schema_hash: int | None, firmware_build: int | None = None):
        self.expected_version = expected_version
        self.got_version = got_version
        self.expected_schema_hash = expected_schema_hash
        self.got_schema_hash = got_schema_hash
        self.firmware_build = firmware_build
        got_schema = "unknown" if got_schema_hash is None else f"0x{got_schema_hash:08X}"
        build = "" if firmware_build is None else f", firmware build 0x{firmware_build:08X}"
        super().__init__(
            f"firmware protocol mismatch: expected protocol version {expected_version} "
            f"schema 0x{expected_schema_hash:08X}, got version {got_version} "
            f"schema {got_schema}{build}")


@dataclass
class LinkCounters:
    """Cumulative counts over the link's life (all reconnects included).

    ``seq_gaps`` counts frames the firmware sent but we never decoded while ready (from the
    header sequence numbers, u16 wrap-aware); ``dropped`` is the decoder's count by reason,
    so ``dropped["crc"]`` (also ``crc_errors``) is line noise and ``dropped["version"]`` a
    peer speaking another protocol.
    """

    frames_rx: int = 0
    bytes_rx: int = 0
    frames_tx: int = 0
    bytes_tx: int = 0
    tx_dropped: int = 0  # frames not written: port closed, OS queue full, write timeout
    tx_refused: int = 0  # SERVO not sent because the link was not ready
    seq_gaps: int = 0
    seq_anomalies: int = 0  # a sequence number that went backwards (should never happen)
    ignored_rx: int = 0  # valid frames not for us (echoes) or before the handshake
    opens: int = 0
    open_failures: int = 0
    device_errors: int = 0
    link_losses: int = 0
    firmware_resets: int = 0
    handshakes: int = 0
    hellos_sent: int = 0
    heartbeats_sent: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def crc_errors(self) -> int:
        return self.dropped.get("crc", 0)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["crc_errors"] = self.crc_errors
        return out


class Clock(Protocol):
    def now(self) -> float: ...


class SerialLike(Protocol):
    """The part of ``serial.Serial`` the link uses (``out_waiting`` is optional)."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def close(self) -> None: ...


class _MonotonicClock:
    def now(self) -> float:
        return time.monotonic()


def open_serial(url: str, baudrate: int) -> serial.SerialBase:
    """Open ``url`` (device path, pty path, ``loop://``, ``spy://...``) for the link.

    ``timeout=0``: reads return what is there at once.  A short write timeout bounds how long
    a write can stall the loop if the device stops reading (it is never reached while the OS
    queue is below ``TX_QUEUE_LIMIT_BYTES``).  ``exclusive``: two daemons on one rig would
    fight over the servos, so the second one fails to open instead.
    """
    write_timeout_s = max(0.01, 2 * 10 * 64 / baudrate)  # loop:// refuses slower "writes"
    return serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                 write_timeout=write_timeout_s, exclusive=True)


_IO_ERRORS = (serial.SerialException, OSError)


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
        re-handshakes.  BALL arrives every 5-10 ms, so 0.2 s is twenty-odd missing frames.
    handshake_timeout_s : float
        HELLO is resent this often until IDENTIFY answers.
    reconnect_min_s, reconnect_max_s : float
        Bounds of the exponential backoff between attempts to reopen a vanished device:
        quick when a USB hub hiccups, gentle when the rig is unplugged for the day.
    clock : object with ``now() -> float``, optional
        Monotonic seconds; used when ``poll()`` is given no ``now`` and by ``send`` and
        ``wait_ready``.  Injected so tests and lock-step runs control time.  Default:
        ``time.monotonic``.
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
        for name, value in (("link_lost_after_s", link_lost_after_s),
                            ("handshake_timeout_s", handshake_timeout_s),
                            ("reconnect_min_s", reconnect_min_s),
                            ("reconnect_max_s", reconnect_max_s), ("keepalive_s", keepalive_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"Link {name} must be a positive number of seconds, got {value!r}")
        if reconnect_max_s < reconnect_min_s:
            raise ValueError(f"Link reconnect_max_s ({reconnect_max_s}) < reconnect_min_s "
                             f"({reconnect_min_s})")
        self.url = url
        self.baudrate = int(baudrate)
        self.link_lost_after_s = float(link_lost_after_s)
        self.handshake_timeout_s = float(handshake_timeout_s)
        self.reconnect_min_s = float(reconnect_min_s)
        self.reconnect_max_s = float(reconnect_max_s)
        self.keepalive_s = float(keepalive_s)
        self.clock: Clock = clock if clock is not None else _MonotonicClock()
        self._opener = opener if opener is not None else open_serial

        self.state = LinkState.CLOSED
        #: The last IDENTIFY the firmware sent (kept across resets until a new one arrives).
        self.identify: Identify | None = None
        #: The ProtocolMismatch that stopped the link, if any.
        self.mismatch: ProtocolMismatch | None = None
        self.decoder = FrameDecoder(on_drop=self._on_drop)
        self.counters = LinkCounters(dropped=self.decoder.dropped)  # the decoder's live dict
        self._events: deque[LinkEvent] = deque(maxlen=MAX_EVENTS)

        self._port: SerialLike | None = None
        self._can_query_out = False
        self._closed_by_user = False
        self._next_open_s = -math.inf  # open on the first poll
        self._backoff_s = self.reconnect_min_s
        self._open_attempts = 0
        self._hello_due_s = math.inf
        self._hellos_this_handshake = 0
        self._last_rx_s = -math.inf
        self._last_tx_s = -math.inf
        self._rx_seq_next: int | None = None
        self._tx_seq = 0
        self._tx_resync = False  # start the next write with 0x00 (a frame was cut short)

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
    @property
    def is_open(self) -> bool:
        return self._port is not None

    def drain_events(self) -> list[LinkEvent]:
        """Return and forget the events since the last call, oldest first."""
        events = list(self._events)
        self._events.clear()
        return events

    @property
    def events(self) -> list[LinkEvent]:
        """The undrained events (a copy), oldest first."""
        return list(self._events)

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
        if self.mismatch is not None:
            raise self.mismatch
        if self._port is None:
            if self._closed_by_user or now < self._next_open_s:
                return []
            self._open(now)
            if self._port is None:
                return []
        messages = self._read(now)
        if self.mismatch is not None:
            raise self.mismatch
        if self._port is not None:
            self._run_timers(now)
        return messages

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
        if isinstance(message, Servo) and self.state is not LinkState.READY:
            self.counters.tx_refused += 1
            return False
        frame = encode(message, seq=self._tx_seq)  # before any I/O: ValueError leaves no trace
        return self._write(frame, self.clock.now())

    def wait_ready(self, timeout_s: float) -> bool:
        """Poll until ready or ``timeout_s`` passes (CLI convenience; the loop never needs it).

        Waits with the clock's ``sleep_until`` if it has one, else ``time.sleep``, in
        millisecond steps.  Returns whether the link is ready.  Raises ProtocolMismatch.
        """
        deadline = self.clock.now() + timeout_s
        while True:
            now = self.clock.now()
            self.poll(now)
            if self.state is LinkState.READY:
                return True
            if now >= deadline or self._closed_by_user:
                return False
            wake = min(deadline, now + 0.001)
            sleep_until = getattr(self.clock, "sleep_until", None)
            if sleep_until is not None:
                sleep_until(wake)
            else:
                time.sleep(max(0.0, wake - now))

    def close(self) -> None:
        """Close the port and stay closed (poll() no longer reopens it)."""
        self._closed_by_user = True
        if self._port is not None:
            self._close_port()
            self._event(self.clock.now(), "closed", f"{self.url} closed by the host")
        self.state = LinkState.CLOSED

    def level_and_close(self) -> None:
        """Send LEVEL (best effort, whatever the state) and close: the orderly way out."""
        if self._port is not None:
            self._write(encode(Level(), seq=self._tx_seq), self.clock.now())
        self.close()

    # ------------------------------------------------------------------ opening
    def _open(self, now: float) -> None:
        self._open_attempts += 1
        if self._open_attempts > 1:
            self._event(now, "reconnect_attempt",
                        f"reopening {self.url} (attempt {self._open_attempts - 1})")
        try:
            port = self._opener(self.url, self.baudrate)
            if not getattr(port, "is_open", True):
                raise serial.SerialException("port did not open")
        except (*_IO_ERRORS, ValueError) as exc:  # ValueError: pyserial's "invalid URL"
            self.counters.open_failures += 1
            self._event(now, "open_failed",
                        f"{self.url}: {exc}; next attempt in {self._backoff_s:.2f} s")
            self._schedule_reopen(now)
            return
        self._port = port
        self._can_query_out = hasattr(type(port), "out_waiting")
        self.counters.opens += 1
        self.decoder.reset()  # a partial frame from before belongs to no one
        self._tx_seq = 0
        self._tx_resync = True  # a leading 0x00 ends whatever the firmware half-received
        self._event(now, "opened", f"{self.url} at {self.baudrate} baud")
        self._start_handshake(now)

    def _schedule_reopen(self, now: float) -> None:
        self._next_open_s = now + self._backoff_s
        self._backoff_s = min(self.reconnect_max_s, self._backoff_s * 2.0)

    def _device_lost(self, now: float, exc: BaseException) -> None:
        self.counters.device_errors += 1
        self._close_port()
        self.state = LinkState.CLOSED
        self._event(now, "device_lost",
                    f"{self.url}: {exc or type(exc).__name__}; reopening in {self._backoff_s:.2f} s")
        self._schedule_reopen(now)

    def _close_port(self) -> None:
        port, self._port = self._port, None
        try:
            port.close()
        except Exception:  # a vanished device may fail to close; it is gone either way
            pass

    # ------------------------------------------------------------------ handshake
    def _start_handshake(self, now: float) -> None:
        self.state = LinkState.HANDSHAKING
        self._rx_seq_next = None
        self._hellos_this_handshake = 0
        self._send_hello(now)

    def _send_hello(self, now: float) -> None:
        self._hello_due_s = now + self.handshake_timeout_s
        self._hellos_this_handshake += 1
        n = self._hellos_this_handshake
        if n > 1 and n & (n - 1) == 0:  # 2, 4, 8, ...: say so, without a line per resend
            self._event(now, "handshake_retry", f"no IDENTIFY after {n - 1} HELLO(s); resending")
        if self._write(encode(Hello(), seq=self._tx_seq), now):
            self.counters.hellos_sent += 1

    def _check_identify(self, now: float, msg: Identify) -> bool:
        if msg.protocol_version == PROTOCOL_VERSION and msg.schema_hash == SCHEMA_HASH:
            return True
        self._refuse(now, ProtocolMismatch(PROTOCOL_VERSION, msg.protocol_version, SCHEMA_HASH,
                                           msg.schema_hash, msg.firmware_build))
        return False

    def _refuse(self, now: float, mismatch: ProtocolMismatch) -> None:
        self.mismatch = mismatch
        self._event(now, "protocol_mismatch", str(mismatch))
        if self._port is not None:
            self._close_port()
        self.state = LinkState.CLOSED

    def _on_drop(self, reason: str, frame: bytes) -> None:
        # A CRC-valid IDENTIFY of another protocol version: the answer to our HELLO from a
        # firmware we must not talk to (HELLO is version-independent, see PROTOCOL.md).
        if (reason == "version" and len(frame) >= 2 and frame[1] == Identify.TYPE_ID
                and self.state is LinkState.HANDSHAKING and self.mismatch is None):
            self.mismatch = ProtocolMismatch(PROTOCOL_VERSION, frame[0], SCHEMA_HASH, None)

    # ------------------------------------------------------------------ receiving
    def _read(self, now: float) -> list[Message]:
        port = self._port
        try:
            waiting = port.in_waiting
            data = port.read(min(waiting, MAX_READ_BYTES)) if waiting else b""
        except _IO_ERRORS as exc:
            self._device_lost(now, exc)
            return []
        if not data:
            return []
        self.counters.bytes_rx += len(data)
        out: list[Message] = []
        for msg in self.decoder.feed(data):
            if self.mismatch is not None or self._port is None:
                break
            if self._accept(now, msg):
                out.append(msg)
        if self.mismatch is not None and self._port is not None:
            self._refuse(now, self.mismatch)
        return out

    def _accept(self, now: float, msg: Message) -> bool:
        """Update state from one decoded frame; return whether the caller gets it."""
        if msg.DIRECTION != FIRMWARE_TO_HOST:
            self.counters.ignored_rx += 1  # our own frames echoed (loop://), or a confused peer
            return False
        self.counters.frames_rx += 1
        self._last_rx_s = now
        if isinstance(msg, Boot):
            return self._boot(now, msg)
        self._track_seq(msg.seq)
        if isinstance(msg, Identify):
            if not self._check_identify(now, msg):
                return False
            was_ready = self.state is LinkState.READY
            self.identify = msg
            if not was_ready:
                self._ready(now, msg)
            return True
        if self.state is LinkState.READY:
            return True
        self.counters.ignored_rx += 1
        return False

    def _boot(self, now: float, msg: Boot) -> bool:
        self._rx_seq_next = (msg.seq + 1) & 0xFFFF  # the firmware's counter restarted
        detail = f"reset cause {msg.reset_cause}, firmware build 0x{msg.firmware_build:08X}"
        if self.state is LinkState.READY:
            self.counters.firmware_resets += 1
            self._event(now, "firmware_reset", f"firmware reset while ready ({detail})")
            self._start_handshake(now)  # it just booted and is listening: HELLO right away
            return True
        self._event(now, "boot", f"firmware booted ({detail})")
        self._hellos_this_handshake = 0  # a fresh start for the firmware, not a retry
        self._send_hello(now)
        return False

    def _ready(self, now: float, msg: Identify) -> None:
        self.state = LinkState.READY
        self.counters.handshakes += 1
        self._backoff_s = self.reconnect_min_s
        self._hello_due_s = math.inf
        self._event(now, "ready",
                    f"firmware build 0x{msg.firmware_build:08X}, protocol {msg.protocol_version}, "
                    f"schema 0x{msg.schema_hash:08X}, {msg.scan_rate_hz:g} Hz scans, "
                    f"watchdog {msg.watchdog_s * 1e3:g} ms")

    def _track_seq(self, seq: int) -> None:
        expected = self._rx_seq_next
        self._rx_seq_next = (seq + 1) & 0xFFFF
        if expected is None or self.state is not LinkState.READY:
            return
        gap = (seq - expected) & 0xFFFF
        if gap == 0:
            return
        if gap < 0x8000:
            self.counters.seq_gaps += gap
        else:
            self.counters.seq_anomalies += 1

    # ------------------------------------------------------------------ timers
    def _run_timers(self, now: float) -> None:
        if self.state is LinkState.HANDSHAKING:
            if now >= self._hello_due_s:
                self._send_hello(now)
        elif self.state is LinkState.READY:
            if now - self._last_rx_s > self.link_lost_after_s:
                self.counters.link_losses += 1
                self._event(now, "link_lost",
                            f"no valid frame for {now - self._last_rx_s:.3f} s; re-handshaking")
                self._start_handshake(now)
            elif now - self._last_tx_s >= self.keepalive_s:
                if self._write(encode(Heartbeat(), seq=self._tx_seq), now):
                    self.counters.heartbeats_sent += 1

    # ------------------------------------------------------------------ sending
    def _write(self, frame: bytes, now: float) -> bool:
        port = self._port
        if port is None:
            self.counters.tx_dropped += 1
            return False
        if self._tx_resync:
            frame = b"\x00" + frame
        try:
            if self._can_query_out and self._queued(port) > TX_QUEUE_LIMIT_BYTES:
                self.counters.tx_dropped += 1  # nothing written: the stream stays in sync
                return False
            written = port.write(frame)
        except serial.SerialTimeoutException:
            # Part of the frame may be on the wire: start the next one with a delimiter.
            self.counters.tx_dropped += 1
            self._tx_resync = True
            self._tx_seq = (self._tx_seq + 1) & 0xFFFF
            return False
        except _IO_ERRORS as exc:
            self._device_lost(now, exc)
            self.counters.tx_dropped += 1
            return False
        if written is None:
            written = len(frame)  # some URL handlers don't report a count
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        self.counters.bytes_tx += written
        self._last_tx_s = now
        if written < len(frame):
            self.counters.tx_dropped += 1
            self._tx_resync = True
            return False
        self._tx_resync = False
        self.counters.frames_tx += 1
        return True

    def _queued(self, port: SerialLike) -> int:
        try:
            return port.out_waiting
        except (NotImplementedError, AttributeError, TypeError):
            self._can_query_out = False  # this kind of port can't tell; just write
            return 0

    def _event(self, now: float, kind: str, detail: str) -> None:
        self._events.append(LinkEvent(now, kind, detail))
