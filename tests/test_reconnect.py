"""ReconnectPolicy: exponential backoff between attempts, reset by a session."""

from __future__ import annotations

import math

from balancer_daemon.reconnect import ReconnectPolicy


def test_first_attempt_is_due_at_once_then_the_wait_doubles_up_to_the_cap():
    p = ReconnectPolicy(0.05, 0.4)
    assert p.next_attempt(0.0) == -math.inf
    now, waits = 0.0, []
    for _ in range(5):
        assert p.attempt_started(now) == len(waits) + 1
        nxt = p.attempt_failed(now)
        waits.append(round(nxt - now, 9))
        now = p.next_attempt(now)
    assert waits == [0.05, 0.1, 0.2, 0.4, 0.4]


def test_a_session_resets_the_wait_but_not_the_attempt_count():
    p = ReconnectPolicy(0.05, 2.0)
    for k in range(3):
        p.attempt_started(float(k))
        p.attempt_failed(float(k))
    assert p.delay_s == 0.4
    p.connected()
    assert p.delay_s == 0.05 and p.attempts == 3
    assert p.attempt_failed(10.0) == 10.05
