"""Drives a :class:`~balancer_daemon.loop.ControlLoop` from a clock and a link.

The loop is pure; this is the small impure shell around it, and it is the same shell on the
rig, against the simulated rig behind a pty, and in lock-step virtual time: only the clock
and the link it is given differ.

Per tick (:meth:`Runner.tick`), in this order:

1. ``link.poll(now)`` reads what is waiting (never a fixed count);
2. :meth:`Runner._follow_link`: link events and state changes go to the loop (handshake,
   up, lost, firmware reset);
3. :meth:`Runner._dispatch`: each received message goes to its handler by type
   (:attr:`Runner.handlers`): the newest BALL is kept for the step, STATUS flags become
   loop faults and log lines;
4. ``loop.step(now, ball)``, then the command is sent if the link is ready;
5. the telemetry record goes to ``on_record``.

:meth:`Runner.run` paces ticks on deadlines and, when the host stalls (a stolen CPU),
resynchronises instead of bursting to catch up.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from firmware_protocol import Ball, Message, Status

from .link import LinkEventKind, LinkState

__all__ = ["Runner", "RunStats", "LATE_TICK_S"]

log = logging.getLogger("balancer.runner")

#: A tick that starts more than this after its deadline is a deadline miss.
LATE_TICK_S = 0.001


@dataclass
class RunStats:
    """Timing of a run, for the note and the benchmark."""

    ticks: int = 0
    deadline_misses: int = 0
    resyncs: int = 0
    max_late_s: float = 0.0
    late_sum_s: float = 0.0

    @property
    def mean_late_s(self) -> float:
        return self.late_sum_s / self.ticks if self.ticks else 0.0


class Runner:
    """One control tick at a time, or a paced run.

    Parameters
    ----------
    loop : ControlLoop
    link : Link
        Anything with ``poll(now) -> list[Message]``, ``send(msg)``, ``state`` (a
        :class:`~balancer_daemon.link.LinkState`) and ``drain_events()`` (the serial link,
        over a real port or a loopback cable).
    clock : MonotonicClock or VirtualClock
        ``now()`` and ``sleep_until(t)``.
    period_s : float
        Control period (1 / controller.rate_hz).
    on_record : callable(record), optional
        Receives every telemetry record (a ring buffer's ``append``).
    on_tick : callable(now, record), optional
        Called at the end of every tick, after the command went out: the control socket's
        ``ControlServer.service`` (what it changes applies from the next tick on).
    """

    def __init__(self, loop, link, clock, period_s: float,
                 on_record: Callable[[object], None] | None = None,
                 on_tick: Callable[[float, object], None] | None = None):
        self.loop = loop
        self.link = link
        self.clock = clock
        self.period_s = period_s
        self.on_record = on_record
        self.on_tick = on_tick
        self.stats = RunStats()
        self._link_state = None
        self.events: list[tuple[float, str]] = []
        self.last_status: Status | None = None
        self._ball: Ball | None = None
        #: ``{message type: handler(now, msg)}`` for the messages a poll returns; other
        #: types (IDENTIFY, BOOT) are the link's business and are ignored here.
        self.handlers: dict[type, Callable[[float, Message], None]] = {
            Ball: self._on_ball, Status: self._status}
        # the supervisor does no I/O: its transitions are logged here, with their reasons
        loop.supervisor.on_transition = self._log_transition

    @staticmethod
    def _log_transition(t: float, frm, to, reason: str) -> None:
        log.info("state %s -> %s at %.3f s: %s", frm.name, to.name, t, reason)

    # ------------------------------------------------------------------ one tick
    def tick(self, now: float):
        """Poll, follow the link, dispatch, step, send.  Returns the loop's telemetry record."""
        messages = self.link.poll(now)
        self._follow_link(now)
        ball = self._dispatch(now, messages)
        command, record = self.loop.step(now, ball)
        if command is not None and self.link.state is LinkState.READY:
            self.link.send(command)
        if self.on_record is not None:
            self.on_record(record)
        if self.on_tick is not None:
            self.on_tick(now, record)
        return record

    def _dispatch(self, now: float, messages) -> Ball | None:
        """Each message to its handler; returns the newest BALL of this poll (or None)."""
        self._ball = None
        handlers = self.handlers
        for msg in messages:
            handler = handlers.get(type(msg))
            if handler is not None:
                handler(now, msg)
        return self._ball

    def _on_ball(self, now: float, msg: Ball) -> None:
        self._ball = msg  # only the newest counts: older ones are already history

    def _follow_link(self, now: float) -> None:
        for event in self.link.drain_events():
            text = str(event)
            self.events.append((now, text))
            log.info("link: %s", text)
            if event.kind == LinkEventKind.FIRMWARE_RESET:
                self.loop.firmware_reset(now)
        state = self.link.state
        if state is self._link_state:
            return
        previous, self._link_state = self._link_state, state
        self.last_status = None  # a new session's flags are news again (a fault that persists)
        if state is LinkState.READY:
            self.loop.link_up(now)
        elif state is LinkState.HANDSHAKING:
            self.loop.link_handshaking(now)
        elif previous is not None:
            self.loop.link_down(now, f"link {state.value}")

    def _status(self, now: float, msg: Status) -> None:
        prev, self.last_status = self.last_status, msg
        if msg.servo_fault and (prev is None or not prev.servo_fault):
            self.loop.fault(now, "firmware reports a servo fault")
        if msg.watchdog_tripped and (prev is None or not prev.watchdog_tripped):
            self.events.append((now, "firmware watchdog tripped: plate levelled by the rig"))
            log.warning("firmware watchdog tripped")

    # ------------------------------------------------------------------ paced run
    def run(self, duration_s: float | None = None, should_stop: Callable[[], bool] | None = None) -> RunStats:
        """Tick at ``period_s`` on deadlines until ``duration_s`` passes or ``should_stop()``."""
        start = self.clock.now()
        deadline = start
        while True:
            if should_stop is not None and should_stop():
                break
            now = self.clock.now()
            if duration_s is not None and now - start >= duration_s:
                break
            now = self._wait_for_tick(deadline)
            self._count(now - deadline)
            self.tick(now)
            deadline = self._next_deadline(now, deadline)
        return self.stats

    def _wait_for_tick(self, deadline: float) -> float:
        """Block until the tick due at ``deadline``; returns the time it starts at."""
        self.clock.sleep_until(deadline)
        return self.clock.now()

    def _next_deadline(self, now: float, deadline: float) -> float:
        """The deadline after ``deadline``, for a tick that started at ``now``."""
        deadline += self.period_s
        if now - deadline > self.period_s:
            # We fell more than a whole period behind (the host stole the CPU): start
            # afresh from now rather than firing a burst of stale ticks.
            self.stats.resyncs += 1
            deadline = now + self.period_s
        return deadline

    def _count(self, late: float) -> None:
        s = self.stats
        s.ticks += 1
        late = max(0.0, late)
        s.late_sum_s += late
        s.max_late_s = max(s.max_late_s, late)
        if late > LATE_TICK_S:
            s.deadline_misses += 1

