"""The loop's state machine: what the daemon is doing, and why it changed.

States
------
DISCONNECTED  no link to the firmware: send nothing.
HANDSHAKE     link open, HELLO/IDENTIFY in progress: send nothing.
LEVEL         link up, waiting for a ball: ramp the plate to level (SERVO, slew-limited).
BALANCING     closed loop on the ball.
BALL_LOST     the ball vanished while balancing: ramp to level, controller reset; back to
              LEVEL as soon as a ball is seen again.
FAULT         latched safe state (firmware fault, internal error): command LEVEL.  Left
              only by :meth:`ControlLoop.clear_fault` or a firmware reboot (a fresh firmware
              must report a fault again to re-enter).

Every transition is recorded as ``(t, from, to, reason)`` in :attr:`Supervisor.transitions`
(the most recent ``max_transitions``) and passed to the optional ``on_transition``
callback, which is where the runner logs it: the supervisor itself does no I/O.
"""

from __future__ import annotations

import enum
from typing import Callable

__all__ = ["State", "Supervisor", "InvalidTransition", "ALLOWED"]


class State(enum.Enum):
    """Supervisor states (values are lower-case names, handy in telemetry)."""

    DISCONNECTED = "disconnected"
    HANDSHAKE = "handshake"
    LEVEL = "level"
    BALANCING = "balancing"
    BALL_LOST = "ball_lost"
    FAULT = "fault"


S = State
#: Which transitions exist.  Anything else is a bug in the caller.
ALLOWED: dict[State, frozenset[State]] = {
    S.DISCONNECTED: frozenset({S.HANDSHAKE, S.LEVEL, S.FAULT}),
    S.HANDSHAKE: frozenset({S.DISCONNECTED, S.LEVEL, S.FAULT}),
    S.LEVEL: frozenset({S.DISCONNECTED, S.HANDSHAKE, S.BALANCING, S.FAULT}),
    S.BALANCING: frozenset({S.DISCONNECTED, S.HANDSHAKE, S.BALL_LOST, S.LEVEL, S.FAULT}),
    S.BALL_LOST: frozenset({S.DISCONNECTED, S.HANDSHAKE, S.LEVEL, S.FAULT}),
    S.FAULT: frozenset({S.HANDSHAKE, S.LEVEL}),
}
del S


class InvalidTransition(ValueError):
    """A transition that :data:`ALLOWED` does not list."""


class Supervisor:
    """Explicit state machine with a reason for every transition.

    Parameters
    ----------
    initial : State
    on_transition : callable(t, from_state, to_state, reason), optional
        Called after every transition (e.g. to log it).
    max_transitions : int
        How many transitions :attr:`transitions` keeps (oldest dropped first).

    Attributes
    ----------
    state : State
    state_name : str
        ``state.name``, kept ready (telemetry reads it every tick).
    reason : str
        Why the current state was entered.
    since : float
        When it was entered, s (loop time).
    transitions : list of (float, State, State, str)
    """

    def __init__(self, initial: State = State.DISCONNECTED,
                 on_transition: Callable[[float, State, State, str], None] | None = None,
                 max_transitions: int = 1000):
        self.state = initial
        self.state_name = initial.name
        self.reason = "start"
        self.since = 0.0
        self.transitions: list[tuple[float, State, State, str]] = []
        self.on_transition = on_transition
        self.max_transitions = int(max_transitions)

    def can(self, to: State) -> bool:
        """Is ``state -> to`` a transition of the machine?"""
        return to in ALLOWED[self.state]

    def to(self, t: float, to: State, reason: str) -> bool:
        """Go to ``to`` at time ``t`` for ``reason``.

        Returns False (and records nothing) if already in ``to``.

        Raises
        ------
        InvalidTransition
            If :data:`ALLOWED` has no such transition.
        """
        frm = self.state
        if to is frm:
            return False
        if to not in ALLOWED[frm]:
            raise InvalidTransition(f"{frm.name} -> {to.name} is not a transition ({reason})")
        self.state, self.reason, self.since = to, reason, t
        self.state_name = to.name
        tr = self.transitions
        tr.append((t, frm, to, reason))
        if len(tr) > self.max_transitions:
            del tr[: len(tr) - self.max_transitions]
        if self.on_transition is not None:
            self.on_transition(t, frm, to, reason)
        return True

    @property
    def name(self) -> str:
        """Current state's name (``"BALANCING"`` ...)."""
        return self.state.name

    def __repr__(self) -> str:
        return f"Supervisor({self.state.name}, reason={self.reason!r})"
