"""When the link tries to reopen a port that failed or vanished.

A device that has just vanished (a USB hiccup, a cable pulled and pushed back, a board
re-enumerating after a reset) is likely back within seconds, and every 50 ms of waiting is
50 ms of a levelled plate: it is retried every ``min_s`` for :data:`QUICK_WINDOW_S`.  One
absent for longer (unplugged for the day) is retried with an exponential backoff up to
``max_s``, so a missing device costs next to nothing.

The link asks :meth:`ReconnectPolicy.next_attempt` when it may try again, and tells the
policy how each attempt went (:meth:`attempt_failed`, :meth:`connected`).  All times are
the ``now`` the link is given (seconds of its clock); the policy never reads a clock.
"""

from __future__ import annotations

import math

__all__ = ["ReconnectPolicy", "QUICK_WINDOW_S"]

#: For this long after a device vanished (or the first open failed) it is retried every
#: ``min_s``; the backoff starts after.
QUICK_WINDOW_S = 5.0


class ReconnectPolicy:
    """Quick retries for a just-vanished device, exponential backoff for a long-absent one.

    The wait is ``min_s`` while the device has been gone less than ``quick_window_s``;
    after that it doubles after each failure up to ``max_s``.  A session coming up resets
    both.

    Parameters
    ----------
    min_s, max_s : float
        Bounds of the wait between two attempts, s (``0 < min_s <= max_s``).
    quick_window_s : float
        How long after the loss the device is retried every ``min_s``, s.
    """

    __slots__ = ("min_s", "max_s", "quick_window_s", "_delay_s", "_next_s", "_gone_since",
                 "attempts")

    def __init__(self, min_s: float, max_s: float, quick_window_s: float = QUICK_WINDOW_S):
        self.min_s = float(min_s)
        self.max_s = float(max_s)
        self.quick_window_s = float(quick_window_s)
        self._delay_s = self.min_s
        self._next_s = -math.inf  # the first attempt is due at once
        self._gone_since: float | None = None  # when the device was lost (None: connected)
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
        if self._gone_since is None:
            self._gone_since = now
        self._next_s = now + self._delay_s
        if now - self._gone_since >= self.quick_window_s:
            self._delay_s = min(self.max_s, self._delay_s * 2.0)
        return self._next_s

    def connected(self) -> None:
        """A session came up: the next loss starts quick again."""
        self._delay_s = self.min_s
        self._gone_since = None
