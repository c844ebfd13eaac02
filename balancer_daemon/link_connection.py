"""Keeping the link's port open: open it when the reconnect policy allows, notice its loss.

:class:`Connection` owns the opener and the current :class:`~.link_port.LinkPort` (or
none); it counts opens, failures and device errors and logs them as link events.  What a
new or lost port means for the session (handshake, state) is the link's business.
"""

from __future__ import annotations

import select
from collections.abc import Callable

import serial

from .link_counters import LinkCounters
from .link_events import EventLog, LinkEventKind
from .link_port import IO_ERRORS, LinkPort, SerialLike
from .reconnect import ReconnectPolicy

#: Longest nap of :meth:`Connection.wait_readable` on an open port that has no descriptor to
#: wait on (a pyserial URL handler, the lock-step cable), s.
NAP_S = 0.0005

__all__ = ["Connection", "NAP_S"]


class Connection:
    """The port of one link across reconnects.

    Parameters
    ----------
    url : str
    baudrate : int
    opener : callable(url, baudrate) -> serial-like
    reconnect : ReconnectPolicy
    counters : LinkCounters
    events : EventLog
    """

    def __init__(self, url: str, baudrate: int, opener: Callable[[str, int], SerialLike],
                 reconnect: ReconnectPolicy, counters: LinkCounters, events: EventLog):
        self.url = url
        self.baudrate = baudrate
        self._opener = opener
        self.reconnect = reconnect
        self.counters = counters
        self._events = events
        #: The open port, or None.
        self.port: LinkPort | None = None
        #: The host closed the link: never reopen.
        self.closed_by_user = False

    def wait_readable(self, clock, deadline: float,
                      spin: tuple[float, float] | None = None) -> bool:
        """Block until bytes wait on the port or ``clock`` reaches ``deadline``.

        On a port with a file descriptor (a device, a pty) this is ``select`` with the time
        left; on one without it is the clock's ``sleep_until`` in naps of :data:`NAP_S`, and
        while closed one sleep to ``deadline``.  Returns whether the port may have bytes.
        Never raises: an I/O error is left to the next read.

        ``spin = (from, to)``: between those clock times the descriptor is polled without
        sleeping (``select`` with no timeout, again and again), so the process is running
        when the bytes come instead of being woken from an idle CPU; before and after, it
        blocks as above.  Ignored on a port without a descriptor.
        """
        now = clock.now()
        if not deadline > now:
            return False
        port = self.port
        fd = port.fileno() if port is not None else None
        if fd is None:
            wake = deadline if port is None else min(deadline, now + NAP_S)
            sleep_until = getattr(clock, "sleep_until", None)
            if sleep_until is not None:
                sleep_until(wake)
            return port is not None
        try:
            ready = self._wait_fd(fd, clock, now, deadline, spin)
        except (OSError, ValueError):
            return True          # the descriptor went bad: let poll() find out
        if ready:
            port.readable = True
        return ready

    @staticmethod
    def _wait_fd(fd: int, clock, now: float, deadline: float,
                 spin: tuple[float, float] | None) -> bool:
        """Block until ``spin[0]``, poll until ``spin[1]``, block until ``deadline``."""
        fds = [fd]
        if spin is not None:
            start, stop = spin
            if stop > deadline:
                stop = deadline
            if start > now and stop > start:
                if select.select(fds, [], [], start - now)[0]:
                    return True
                now = clock.now()
            while now < stop:
                if select.select(fds, [], [], 0.0)[0]:
                    return True
                now = clock.now()
            if not deadline > now:
                return False
        return bool(select.select(fds, [], [], deadline - now)[0])

    def open_if_due(self, now: float) -> bool:
        """Try to open the port if it is closed and an attempt is due; returns whether a
        port was opened just now."""
        if self.port is not None or self.closed_by_user or now < self.reconnect.next_attempt(now):
            return False
        attempt = self.reconnect.attempt_started(now)
        if attempt > 1:
            self._events.add(now, LinkEventKind.RECONNECT_ATTEMPT,
                             f"reopening {self.url} (attempt {attempt - 1})")
        try:
            port = self._opener(self.url, self.baudrate)
            if not getattr(port, "is_open", True):
                raise serial.SerialException("port did not open")
        except (*IO_ERRORS, ValueError) as exc:  # ValueError: pyserial's "invalid URL"
            self.counters.open_failures += 1
            self._events.add(now, LinkEventKind.OPEN_FAILED,
                             f"{self.url}: {exc}; next attempt in {self.reconnect.delay_s:.2f} s")
            self.reconnect.attempt_failed(now)
            return False
        self.port = LinkPort(port, self.counters)  # frames from 0, a delimiter first
        self.counters.opens += 1
        self._events.add(now, LinkEventKind.OPENED, f"{self.url} at {self.baudrate} baud")
        return True

    def lost(self, now: float, exc: BaseException) -> None:
        """The open port failed (unplugged, I/O error): drop it, schedule a reopen."""
        self.counters.device_errors += 1
        self.drop()
        self._events.add(now, LinkEventKind.DEVICE_LOST, f"{self.url}: {exc or type(exc).__name__}; "
                         f"reopening in {self.reconnect.delay_s:.2f} s")
        self.reconnect.attempt_failed(now)

    def drop(self) -> None:
        """Close and forget the port, if any (no event: the caller says why)."""
        port, self.port = self.port, None
        if port is not None:
            port.close()

    def close(self) -> bool:
        """Close for good (never reopened); returns whether a port was open."""
        self.closed_by_user = True
        was_open = self.port is not None
        self.drop()
        return was_open
