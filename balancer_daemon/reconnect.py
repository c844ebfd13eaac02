"""When the link tries to reopen a port that failed or vanished: exponential backoff.

The link asks :meth:`ReconnectPolicy.next_attempt` when it may try again, and tells the
policy how each attempt went (:meth:`attempt_failed`, :meth:`connected`).  All times are
the ``now`` the link is given (seconds of its clock); the policy never reads a clock.
"""

from __future__ import annotations

import math

__all__ = ["ReconnectPolicy"]


class ReconnectPolicy:
    """Exponential backoff between attempts to open the port.

    Quick when a USB hub hiccups, gentle when the rig is unplugged for the day: the wait
    starts at ``min_s``, doubles after each failure up to ``max_s``, and drops back to
    ``min_s`` once a session is up.

    Parameters
    ----------
    min_s, max_s : float
        Bounds of the wait between two attempts, s (``0 < min_s <= max_s``).
    """

    __slots__ = ("min_s", "max_s", "_delay_s", "_next_s", "attempts")

    def __init__(self, min_s: float, max_s: float):
        self.min_s = float(min_s)
        self.max_s = float(max_s)
        self._delay_s = self.min_s
        self._next_s = -math.inf  # the first attempt is due at once
        #: Attempts started so far (the first open included).
        self.attempts = 0

    @property
    def delay_s(self) -> float:
        """The wait the next failure schedules, s (what a log line announces)."""
        return self._delay_s

    def next_attempt(self, now: float) -> float:
        """When the next attempt is due (<= ``now``: try now), s."""
        return self._next_s

    def attempt_started(self, now: float) -> int:
        """Count an attempt; returns how many there were (1 for the first open)."""
        self.attempts += 1
        return self.attempts

    def attempt_failed(self, now: float) -> float:
        """An attempt failed (or the open port was lost) at ``now``: schedule the next one.

        Returns the time of the next attempt, s.
        """
        self._next_s = now + self._delay_s
        self._delay_s = min(self.max_s, self._delay_s * 2.0)
        return self._next_s

    def connected(self) -> None:
        """A session came up: the next failure waits ``min_s`` again."""
        self._delay_s = self.min_s
