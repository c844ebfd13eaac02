"""The systemd notification protocol (sd_notify), without libsystemd.

systemd passes ``$NOTIFY_SOCKET``: a ``AF_UNIX`` datagram socket, a filesystem path or,
when it starts with ``@``, an abstract socket name.  Each datagram is newline-separated
``KEY=VALUE`` assignments: ``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``.
Without ``$NOTIFY_SOCKET`` every call here does nothing.

The watchdog (``WatchdogSec=`` in the unit, ``$WATCHDOG_USEC`` here) is fed by
:class:`WatchdogFeeder`, which the control loop calls once per tick: it sends ``WATCHDOG=1``
every half period, and only while ticks run on time, so a hung or starved loop gets killed
and restarted by systemd.
"""

from __future__ import annotations

import math
import os
import socket
from typing import Mapping

__all__ = ["Notifier", "WatchdogFeeder", "watchdog_period_s"]


def _address(raw: str) -> str | bytes:
    # "@name" is an abstract socket: its address starts with a NUL byte
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()
    return raw


class Notifier:
    """Sends sd_notify datagrams to ``$NOTIFY_SOCKET`` (or ``address``).

    Sending never raises: a notification that cannot be delivered is counted in
    ``failures`` and the daemon carries on (systemd going away must not stop the loop).

    Parameters
    ----------
    address : str, optional
        The socket, as ``$NOTIFY_SOCKET`` spells it; default: read from ``env``.
    env : mapping, optional
        Default ``os.environ``.
    """

    def __init__(self, address: str | None = None, env: Mapping[str, str] | None = None):
        env = os.environ if env is None else env
        raw = address if address is not None else env.get("NOTIFY_SOCKET", "")
        self.address = _address(raw) if raw else None
        self.sent: int = 0
        self.failures: int = 0
        self.last_status: str | None = None
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        """Whether a supervisor listens (``$NOTIFY_SOCKET`` was set)."""
        return self.address is not None

    def notify(self, **fields: str | int) -> bool:
        """Send one datagram ``KEY=VALUE\\n...``; return whether it went out."""
        if self.address is None:
            return False
        text = "\n".join(f"{k}={_one_line(v)}" for k, v in fields.items())
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(text.encode("utf-8", "replace"), self.address)
        except OSError:
            self.failures += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """Start-up complete (``READY=1``), with an optional status line."""
        if status is None:
            return self.notify(READY=1)
        self.last_status = status
        return self.notify(READY=1, STATUS=status)

    def status(self, text: str) -> bool:
        """What ``systemctl status`` shows as ``Status:``; repeats are not resent."""
        if text == self.last_status:
            return False
        self.last_status = text
        return self.notify(STATUS=text)

    def watchdog(self) -> bool:
        """Feed systemd's watchdog (``WATCHDOG=1``)."""
        return self.notify(WATCHDOG=1)

    def stopping(self, status: str | None = None) -> bool:
        """Shutdown has begun (``STOPPING=1``)."""
        if status is None:
            return self.notify(STOPPING=1)
        return self.notify(STOPPING=1, STATUS=status)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(value: str | int) -> str:
    # a newline would start a new assignment: a STATUS cannot smuggle in a READY=1
    return str(value).replace("\n", " ")


def watchdog_period_s(env: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """systemd's watchdog timeout for this process, s, or None if there is none.

    ``$WATCHDOG_USEC`` is the timeout; ``$WATCHDOG_PID``, when set, names the process it is
    meant for (a child that inherited the environment must not feed it).
    """
    env = os.environ if env is None else env
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    owner = env.get("WATCHDOG_PID")
    if owner and owner.strip() != str(os.getpid() if pid is None else pid):
        return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None


class WatchdogFeeder:
    """Feeds the watchdog from the control loop: call :meth:`tick` once per tick.

    Sends ``WATCHDOG=1`` at most every ``timeout_s / 2``, and only from a tick that ran on
    time: one that started within ``max_gap_s`` of the previous tick.  A loop that hangs
    sends nothing (no tick), a loop that is starved (ticks far apart) sends nothing either,
    and systemd restarts the daemon after ``timeout_s``.

    Parameters
    ----------
    notifier : Notifier
    timeout_s : float
        systemd's watchdog timeout (:func:`watchdog_period_s`).
    max_gap_s : float
        Largest time between two ticks that still counts as on time, s (two control
        periods: one tick may be skipped by a resynchronisation, not more).

    Attributes
    ----------
    pings : int
        WATCHDOG=1 sent.
    late_ticks : int
        Ticks that came later than ``max_gap_s`` after the previous one.
    """

    def __init__(self, notifier: Notifier, timeout_s: float, max_gap_s: float):
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout_s!r}")
        self.notifier = notifier
        self.interval_s = timeout_s / 2.0
        self.max_gap_s = float(max_gap_s)
        self.pings = 0
        self.late_ticks = 0
        self._last_tick: float | None = None
        self._next_ping = -math.inf

    def tick(self, now: float) -> None:
        """One control tick started at ``now`` (s, the loop's clock)."""
        last, self._last_tick = self._last_tick, now
        if last is not None and now - last > self.max_gap_s:
            self.late_ticks += 1
            return
        if now >= self._next_ping:
            if self.notifier.watchdog():
                self.pings += 1
            self._next_ping = now + self.interval_s
