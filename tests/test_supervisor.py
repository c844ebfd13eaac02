"""Supervisor: the state machine's table, reasons, callback and bounded history."""

from __future__ import annotations

import pytest

from balancer_daemon.supervisor import ALLOWED, InvalidTransition, State, Supervisor

S = State


def test_states_are_the_issue_six():
    assert [s.name for s in State] == ["DISCONNECTED", "HANDSHAKE", "LEVEL", "BALANCING",
                                       "BALL_LOST", "FAULT"]
    assert set(ALLOWED) == set(State)


def test_every_state_can_reach_fault_and_fault_is_latched():
    for s in State:
        if s is not S.FAULT:
            assert S.FAULT in ALLOWED[s]
    # FAULT is left only for LEVEL (cleared) or HANDSHAKE (the firmware rebooted)
    assert ALLOWED[S.FAULT] == {S.HANDSHAKE, S.LEVEL}
    assert S.BALANCING not in ALLOWED[S.FAULT]


def test_balancing_is_reached_only_from_level():
    assert [s for s in State if S.BALANCING in ALLOWED[s]] == [S.LEVEL]


def test_transitions_are_recorded_with_reasons_and_reported():
    seen = []
    sup = Supervisor(on_transition=lambda *a: seen.append(a))
    assert sup.state is S.DISCONNECTED and sup.state_name == "DISCONNECTED"
    assert sup.to(1.0, S.HANDSHAKE, "link open")
    assert sup.to(1.5, S.LEVEL, "handshake complete")
    assert not sup.to(1.6, S.LEVEL, "again")          # no self-transitions
    assert sup.transitions == [(1.0, S.DISCONNECTED, S.HANDSHAKE, "link open"),
                               (1.5, S.HANDSHAKE, S.LEVEL, "handshake complete")]
    assert seen == sup.transitions
    assert (sup.reason, sup.since, sup.state_name, sup.name) == ("handshake complete", 1.5,
                                                                 "LEVEL", "LEVEL")


def test_invalid_transition_raises_and_changes_nothing():
    sup = Supervisor()
    with pytest.raises(InvalidTransition, match="DISCONNECTED -> BALANCING"):
        sup.to(0.0, S.BALANCING, "no")
    assert sup.state is S.DISCONNECTED and sup.transitions == []
    assert not sup.can(S.BALANCING) and sup.can(S.HANDSHAKE)


def test_history_is_bounded():
    sup = Supervisor(max_transitions=10)
    for k in range(50):
        sup.to(float(k), S.HANDSHAKE if k % 2 == 0 else S.DISCONNECTED, f"flap {k}")
    assert len(sup.transitions) == 10
    assert sup.transitions[-1][3] == "flap 49"
    assert sup.transitions[0][3] == "flap 40"
