"""ReconnectPolicy: quick retries for a just-vanished device, then exponential backoff."""

from __future__ import annotations

import math

from balancer_daemon.reconnect import QUICK_WINDOW_S, ReconnectPolicy


def _waits(p: ReconnectPolicy, n: int, now: float = 0.0) -> list[float]:
    waits = []
    for _ in range(n):
        p.attempt_started(now)
        nxt = p.attempt_failed(now)
        waits.append(round(nxt - now, 9))
        now = p.next_attempt(now)
    return waits


def test_first_attempt_is_due_at_once_then_quick_then_doubling_up_to_the_cap():
    p = ReconnectPolicy(0.05, 0.4, quick_window_s=0.2)
    assert p.next_attempt(0.0) == -math.inf
    # lost at 0: retried every 0.05 s until 0.2 s have passed, then 0.1, 0.2, 0.4, 0.4
    assert _waits(p, 9) == [0.05, 0.05, 0.05, 0.05, 0.05, 0.1, 0.2, 0.4, 0.4]
    assert p.attempts == 9


def test_a_just_vanished_device_is_polled_every_min_s_for_the_whole_window():
    p = ReconnectPolicy(0.05, 2.0)
    waits = _waits(p, int(QUICK_WINDOW_S / 0.05))
    assert set(waits) == {0.05}                  # back within min_s of returning
    assert max(_waits(p, 12, now=QUICK_WINDOW_S)) == 2.0   # long absent: rarely


def test_a_session_resets_the_wait_and_the_window_but_not_the_attempt_count():
    p = ReconnectPolicy(0.05, 2.0, quick_window_s=0.0)
    for k in range(3):
        p.attempt_started(float(k))
        p.attempt_failed(float(k))
    assert p.delay_s == 0.4
    p.connected()
    assert p.delay_s == 0.05 and p.attempts == 3
    assert p.attempt_failed(10.0) == 10.05
