"""Clocks: the only place in the daemon that reads time.

Everything else takes time as an argument (``ControlLoop.step(now, frame)``) or a clock
(the runner, the link, the simulation harness), so the same loop runs from the real
monotonic clock on the rig and from a :class:`VirtualClock` in lock-step simulations and
tests, where "sleeping" just moves the clock forward.  The simulated rig (``sim/``) is the
hardware's stand-in and keeps its own time, as a microcontroller would.

Both clocks count seconds as floats.
"""

from __future__ import annotations

import time

__all__ = ["MonotonicClock", "SinceStartClock", "VirtualClock"]


class MonotonicClock:
    """The host's monotonic clock (``time.monotonic``), seconds.

    Never goes backwards, is not affected by wall-clock changes (NTP steps, DST).
    """

    __slots__ = ()

    def now(self) -> float:
        """Current time, s."""
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        """Block until :meth:`now` >= ``t`` (returns at once if ``t`` is already past)."""
        # time.sleep may return early on some platforms/signals: loop until the deadline.
        while True:
            remaining = t - self.now()
            if remaining <= 0.0:
                return
            time.sleep(remaining)


class SinceStartClock(MonotonicClock):
    """The monotonic clock counted from this object's creation, seconds: the service makes
    one at start, so every time in its log, telemetry and link events reads as seconds since
    the daemon started."""

    __slots__ = ("_t0",)

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        """Seconds since the clock was made."""
        return time.monotonic() - self._t0


class VirtualClock:
    """A clock that only moves when told to: deterministic tests and lock-step simulation.

    Parameters
    ----------
    start : float
        Initial reading, s.
    """

    __slots__ = ("_t",)

    def __init__(self, start: float = 0.0):
        self._t = float(start)

    def now(self) -> float:
        """Current virtual time, s."""
        return self._t

    def advance(self, dt: float) -> None:
        """Move the clock forward by ``dt`` seconds (``dt`` < 0 is refused: time is monotonic)."""
        if not dt >= 0.0:
            raise ValueError(f"VirtualClock.advance needs dt >= 0, got {dt!r}")
        self._t += dt

    def sleep_until(self, t: float) -> None:
        """Jump to ``t`` if it is in the future; never really sleeps, never goes back."""
        if t > self._t:
            self._t = float(t)

    def __repr__(self) -> str:
        return f"VirtualClock({self._t!r})"
