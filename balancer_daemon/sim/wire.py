"""The serial line between the firmware and the host, emulated in time.

A UART sends one start bit, eight data bits and one stop bit per byte, so ``n`` bytes take
``10 n / baud`` seconds and a line is busy until its last byte left: a 23-byte BALL frame
is 2.0 ms at 115200 baud.  A USB-serial adapter adds its latency timer on top (the bytes
wait in the adapter until the timer fires), modelled as a fixed ``usb_latency_s``.  Fault
latency spikes add more (:meth:`~balancer_daemon.sim.faults.FaultInjector.extra_latency_s`).

:class:`Wire` is one direction: :meth:`Wire.send` says when the bytes written at ``t``
arrive at the far end; :class:`WireQueue` keeps them until then.  The lock-step cable
(:mod:`.loopback`) and the pty rig (:mod:`.pty_rig`) both deliver through these, so the
daemon's dead-time compensation is tested against the line's real timing.
"""

from __future__ import annotations

import heapq
import math
from typing import Callable

__all__ = ["Wire", "WireQueue", "LatencyMeter", "BITS_PER_BYTE", "frame_time_s",
           "command_transit_s"]

#: 8N1: start bit, 8 data bits, stop bit.
BITS_PER_BYTE = 10


def frame_time_s(n_bytes: int, baudrate: float) -> float:
    """Time ``n_bytes`` take on a UART at ``baudrate``: ``10 n / baud`` (s)."""
    return BITS_PER_BYTE * n_bytes / baudrate


class Wire:
    """One direction of a serial line.

    Parameters
    ----------
    baudrate : float or None
        Line rate; ``None`` (no emulation): bytes take no time on the line.
    usb_latency_s : float
        Fixed latency of the USB-serial adapter added to every delivery, s.
    extra_latency : callable(t) -> float, optional
        Extra latency in effect at ``t`` (fault spikes), s.
    """

    def __init__(self, baudrate: float | None, usb_latency_s: float = 0.0,
                 extra_latency: Callable[[float], float] | None = None):
        if baudrate is not None and not baudrate > 0:
            raise ValueError(f"Wire baudrate must be > 0, got {baudrate!r}")
        self.byte_s = 0.0 if baudrate is None else BITS_PER_BYTE / float(baudrate)
        self.usb_latency_s = float(usb_latency_s)
        self.extra_latency = extra_latency
        self.busy_until = -math.inf
        self._last_arrival = -math.inf

    def send(self, t: float, n_bytes: int) -> float:
        """Bytes written at ``t``: return when the last of them arrives at the far end.

        The line sends one byte after another: a write waits for the previous ones
        (``start = max(t, busy_until)``), and nothing overtakes (arrivals never go back,
        even when a latency spike ends).
        """
        start = t if t > self.busy_until else self.busy_until
        self.busy_until = start + n_bytes * self.byte_s
        arrival = self.busy_until + self.usb_latency_s
        if self.extra_latency is not None:
            arrival += self.extra_latency(t)
        if arrival < self._last_arrival:
            arrival = self._last_arrival
        # on a whole microsecond (rounded up): the firmware's clock counts microseconds
        # (PROTOCOL.md 7.0), so every firmware, emulated or native, sees the same instant
        arrival = math.ceil(arrival * 1e6 - 1e-6) / 1e6
        self._last_arrival = arrival
        return arrival


class WireQueue:
    """Bytes in flight on a :class:`Wire`, delivered in order at their arrival times."""

    def __init__(self, wire: Wire):
        self.wire = wire
        self._heap: list[tuple[float, int, bytes]] = []
        self._n = 0

    def put(self, t: float, data: bytes) -> float | None:
        """Send ``data`` at ``t``; return its arrival time (None for no bytes)."""
        if not data:
            return None
        arrival = self.wire.send(t, len(data))
        heapq.heappush(self._heap, (arrival, self._n, data))
        self._n += 1
        return arrival

    def take(self, t: float) -> bytes:
        """Everything that has arrived by ``t``, in order."""
        heap, out = self._heap, []
        while heap and heap[0][0] <= t:
            out.append(heapq.heappop(heap)[2])
        return b"".join(out)

    def take_timed(self, t: float) -> list[tuple[float, bytes]]:
        """Like :meth:`take`, with each chunk's arrival time."""
        heap, out = self._heap, []
        while heap and heap[0][0] <= t:
            a, _, d = heapq.heappop(heap)
            out.append((a, d))
        return out

    @property
    def next_arrival_s(self) -> float:
        """When the next bytes arrive (inf: nothing in flight)."""
        return self._heap[0][0] if self._heap else math.inf

    def clear(self) -> None:
        """Drop what is in flight (the cable was pulled)."""
        self._heap.clear()

    def __len__(self) -> int:
        return len(self._heap)


class LatencyMeter:
    """Frame-to-command latency as the rig sees it.

    The firmware calls :meth:`ball_sent` for every BALL it hands to the line and
    :meth:`command_arrived` for every SERVO (or LEVEL) that reaches it; the transport says
    when each BALL reached the host (:meth:`delivered_at`, or :meth:`lost`).  A command
    answers the newest BALL that had reached the host before the command left it (its
    arrival minus ``command_transit_s``, the line's time for a SERVO), if that BALL has no
    answer yet; its latency is the command's arrival minus the BALL's sending.  BALL frames
    no command answered are *unanswered*.  Only BALLs sent while the host is commanding
    (``expected``: a command came within the watchdog time) count: before the first command
    and after the host went quiet nobody answers.

    Parameters
    ----------
    command_transit_s : float
        Time a SERVO frame takes on the line (0 when the line is not emulated), s.
    """

    #: BALL frames still open for an answer (older ones can no longer be the newest).
    WINDOW = 16

    __slots__ = ("balls", "answered", "command_transit_s", "_recent", "_last", "latencies_s")

    def __init__(self, command_transit_s: float = 0.0):
        from array import array
        from collections import deque

        self.balls = 0
        self.answered = 0
        self.command_transit_s = float(command_transit_s)
        self._recent: deque = deque(maxlen=self.WINDOW)   # [t_sent, t_delivered, answered]
        self._last: list | None = None                    # the BALL just sent
        self.latencies_s = array("d")

    def ball_sent(self, t: float, expected: bool = True) -> None:
        if not expected:
            self._last = None
            return
        self.balls += 1
        self._last = [t, t, False]          # delivered when sent, unless the line says later
        self._recent.append(self._last)

    def sent_at(self, t: float) -> None:
        """The BALL just sent really left at ``t`` (a real-time rig that woke late for its
        scan: the rig's own lateness is not the host's)."""
        e = self._last
        if e is not None and t > e[0]:
            e[0] = t
            e[1] = max(e[1], t)

    def delivered_at(self, t: float) -> None:
        """The BALL just sent reaches the host at ``t``."""
        if self._last is not None:
            self._last[1] = t
            self._last = None

    def lost(self) -> None:
        """The BALL just sent never reaches the host (dropped, unplugged)."""
        if self._last is not None:
            self._last[1] = math.inf
            self._last = None

    def command_arrived(self, t: float) -> None:
        left = t - self.command_transit_s + 1e-9      # when it left the host (float slack)
        for e in reversed(self._recent):
            if e[1] <= left:
                if not e[2]:
                    e[2] = True
                    self.answered += 1
                    self.latencies_s.append(t - e[0])
                return

    def summary(self) -> dict:
        """``latency_ms_p50/p99/p999/max``, ``frames_unanswered_pct``, ``balls_sent`` (None
        where there is no sample)."""
        lat = sorted(self.latencies_s)

        def q(p: float):
            if not lat:
                return None
            # nearest rank: the smallest sample with at least p of them at or below it
            k = min(len(lat) - 1, max(0, math.ceil(p * len(lat)) - 1))
            return round(lat[k] * 1e3, 4)

        unanswered = self.balls - self.answered
        return {"latency_ms_p50": q(0.50), "latency_ms_p99": q(0.99),
                "latency_ms_p999": q(0.999), "latency_ms_max": q(1.0),
                "frames_unanswered_pct": (round(100.0 * unanswered / self.balls, 4)
                                          if self.balls else None),
                "balls_sent": self.balls}


def command_transit_s(wire: Wire) -> float:
    """The time a SERVO frame spends on ``wire`` (its bytes and the adapter's latency), s."""
    from firmware_protocol import Servo, encode

    return len(encode(Servo(0.0, 0.0))) * wire.byte_s + wire.usb_latency_s
