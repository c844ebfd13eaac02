"""Drives a :class:`~balancer_daemon.loop.ControlLoop` from a clock and a link.

The loop is pure; this is the small impure shell around it, and it is the same shell on the
rig, against the simulated rig behind a pty, and in lock-step virtual time: only the clock
and the link it is given differ.

The sensor is the clock: :meth:`Runner.run` blocks on the port (``link.wait_until``) and runs
one tick per BALL frame, as soon as it is decoded.  If no frame comes within
:data:`FRAME_TIMEOUT_PERIODS` control periods of the last tick, it ticks anyway (the loop
predicts and commands, the runner counts a missed frame), so a lost frame never stalls the
plate and a closed link still runs its timers.  Lock-step drivers follow the same rule with
:meth:`Runner.service` and :attr:`Runner.due_s`: a virtual clock jumps to the next frame's
arrival or to the timeout, whichever comes first.

Per tick (:meth:`Runner.tick`), in this order:

1. ``link.poll(now)`` reads what is waiting (never a fixed count);
2. :meth:`Runner._follow_link`: link events and state changes go to the loop (handshake,
   up, lost, firmware reset);
3. :meth:`Runner._dispatch`: each received message goes to its handler by type
   (:attr:`Runner.handlers`): the newest BALL is kept for the step, STATUS flags become
   loop faults and log lines;
4. ``loop.step(now, ball)``, then the command is sent if the link is ready;
5. the telemetry record goes to ``on_record``.

When the host stalls (a stolen CPU) several frames may wait in one read: the tick uses the
newest (older ones are history) and counts the others as ``coalesced``; no burst of stale
ticks follows.
"""

from __future__ import annotations

import logging
import math
import os
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from firmware_protocol import Ball, Message, Status

from .link import MAX_EVENTS, LinkEventKind, LinkState

__all__ = ["Runner", "RunStats", "ResponseHistogram", "FrameGrid", "wait_options",
           "LATE_TICK_S", "FRAME_TIMEOUT_PERIODS"]

log = logging.getLogger("balancer.runner")

#: A timeout tick that starts more than this after it was due is a deadline miss.
LATE_TICK_S = 0.001
#: Tick anyway when no BALL frame came for this many control periods since the last tick.
FRAME_TIMEOUT_PERIODS = 1.5
#: A gap of this many timeout ticks in a row (while ready) is logged when frames resume
#: (two in a row are common with a lossy sensor: not news).
GAP_LOG_TICKS = 3


class ResponseHistogram:
    """Constant-memory histogram of durations (s): 10 us bins up to 20 ms, one overflow.

    What :meth:`Runner.run` measures per frame tick: from the port turning readable to the
    command written (the host's own part of the frame-to-command latency).
    """

    BIN_S = 1e-5
    BINS = 2000

    __slots__ = ("counts", "n", "max_s")

    def __init__(self):
        self.counts = [0] * (self.BINS + 1)
        self.n = 0
        self.max_s = 0.0

    def add(self, d: float) -> None:
        k = int(d / self.BIN_S) if d > 0.0 else 0
        self.counts[k if k < self.BINS else self.BINS] += 1
        self.n += 1
        if d > self.max_s:
            self.max_s = d

    def quantile(self, q: float) -> float | None:
        """The upper edge of the bin holding the ``q`` quantile, s (None when empty)."""
        if not self.n:
            return None
        rank, seen = math.ceil(q * self.n), 0
        for k, c in enumerate(self.counts):
            seen += c
            if seen >= rank:
                return self.max_s if k == self.BINS else min((k + 1) * self.BIN_S, self.max_s)
        return self.max_s


class FrameGrid:
    """When the next BALL frame is due: the sensor scans on a fixed period, so its frames
    reach the host on a grid, and the host saw each one at or after it came.

    :meth:`observe` is given the time a frame was seen.  One seen before the grid said
    moves the grid there at once (a frame is never seen early); one seen late moves it by
    only ``follow`` of the difference (usually the host woke late, the frame was on time;
    a clock drift is followed slowly).

    Parameters
    ----------
    period_s : float
        The sensor's frame period, s.
    follow : float
        Share of a late sighting the grid moves by, 0-1.
    """

    __slots__ = ("period_s", "follow", "next_s")

    def __init__(self, period_s: float, follow: float = 0.1):
        self.period_s = float(period_s)
        self.follow = float(follow)
        #: The next frame's expected arrival (None until a frame was seen), s.
        self.next_s: float | None = None

    def observe(self, t: float) -> None:
        """A frame was seen at ``t`` (s)."""
        p, e = self.period_s, self.next_s
        if e is None:
            self.next_s = t + p
            return
        # the grid point nearest the sighting (frames may have been lost in between)
        e += round((t - e) / p) * p
        # early: the grid is there; late: mostly the host's wake-up, partly drift
        e = t if t < e else e + self.follow * (t - e)
        self.next_s = e + p

    def window(self, now: float, before_s: float,
               after_s: float | None = None) -> tuple[float, float] | None:
        """``(from, to)``: from ``before_s`` before the next grid point to ``after_s``
        (default ``before_s``) after it, the first such window not over at ``now`` (None
        before the first frame)."""
        e = self.next_s
        if e is None:
            return None
        after_s = before_s if after_s is None else after_s
        if e + after_s < now:
            # missed frames: the first grid point whose window is still ahead
            e += math.ceil((now - after_s - e) / self.period_s) * self.period_s
        return (e - before_s, e + after_s)


def wait_options(cfg, realtime: bool | None = None) -> dict:
    """The :class:`Runner` keywords for how :meth:`Runner.run` waits, from ``daemon.*`` and
    the sensor's rate.

    The wait without sleeping (``daemon.spin_before_frame_s``) is used only when this
    process runs under a real-time policy (SCHED_FIFO or SCHED_RR; ``realtime`` None: ask
    the OS): under SCHED_OTHER a process that spins uses up its share of the CPU, the
    scheduler then favours the others, and frames are answered later than with a plain
    block."""
    if realtime is None:
        try:
            realtime = os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
        except (AttributeError, OSError):
            realtime = False
    d = cfg.daemon
    return {"frame_period_s": 1.0 / cfg.sensor.scan_rate_hz,
            "spin_s": d.spin_before_frame_s if realtime else 0.0,
            "spin_after_s": d.spin_after_frame_s}


@dataclass
class RunStats:
    """Timing of a run, for the note and the benchmark.

    ``ticks = frame_ticks + timeout_ticks``; ``missed_frames`` counts the timeout ticks
    while the link was ready (a BALL that should have come did not); ``coalesced`` the
    BALL frames superseded by a newer one in the same read; ``deadline_misses`` the
    timeout ticks that started more than :data:`LATE_TICK_S` after they were due
    (``max_late_s``, ``late_sum_s`` over those ticks); ``response`` the host's part of
    each frame tick of :meth:`Runner.run` (port readable -> command written, or -> the
    tick's end when no command went out).
    """

    ticks: int = 0
    frame_ticks: int = 0
    timeout_ticks: int = 0
    missed_frames: int = 0
    coalesced: int = 0
    deadline_misses: int = 0
    max_late_s: float = 0.0
    late_sum_s: float = 0.0
    response: ResponseHistogram = field(default_factory=ResponseHistogram)

    @property
    def mean_late_s(self) -> float:
        return self.late_sum_s / self.timeout_ticks if self.timeout_ticks else 0.0


class Runner:
    """One control tick at a time, or a paced run.

    Parameters
    ----------
    loop : ControlLoop
    link : Link
        Anything with ``poll(now) -> list[Message]``, ``send(msg)``, ``state`` (a
        :class:`~balancer_daemon.link.LinkState`) and ``drain_events()`` (the serial link,
        over a real port or a loopback cable); :meth:`run` also needs
        ``wait_until(deadline)`` (block until bytes wait or the clock reaches it).
    clock : MonotonicClock or VirtualClock
        ``now()`` (the link's ``wait_until`` does the waiting).
    period_s : float
        Control period (1 / controller.rate_hz): the frame timeout is
        :data:`FRAME_TIMEOUT_PERIODS` of it.
    on_record : callable(record), optional
        Receives every telemetry record (a ring buffer's ``append``).
    on_tick : callable(now, record), optional
        Called at the end of every tick, after the command went out: the control socket's
        ``ControlServer.service`` (what it changes applies from the next tick on).
    spin_s : float
        :meth:`run` waits for the next frame without sleeping from ``spin_s`` before its
        expected arrival (:class:`FrameGrid`) to ``spin_after_s`` after it
        (``link.wait_until``'s ``spin``; the wait ends when the frame comes); 0: it always
        blocks.  :func:`wait_options` gives these from the config.
    frame_period_s : float, optional
        The sensor's frame period (default ``period_s``).
    spin_after_s : float, optional
        Default ``spin_s``.
    idle : callable(), optional
        Called by :meth:`run` after each tick, once the command is out and the hooks ran:
        the time until the next frame is the host's idle time (the garbage collector's).
    """

    def __init__(self, loop, link, clock, period_s: float,
                 on_record: Callable[[object], None] | None = None,
                 on_tick: Callable[[float, object], None] | None = None,
                 spin_s: float = 0.0, frame_period_s: float | None = None,
                 spin_after_s: float | None = None,
                 idle: Callable[[], None] | None = None):
        self.loop = loop
        self.link = link
        self.clock = clock
        self.period_s = period_s
        self.on_record = on_record
        self.on_tick = on_tick
        self.stats = RunStats()
        self.timeout_s = FRAME_TIMEOUT_PERIODS * period_s
        self.spin_s = float(spin_s)
        self.spin_after_s = self.spin_s if spin_after_s is None else float(spin_after_s)
        self.grid = FrameGrid(period_s if frame_period_s is None else frame_period_s)
        self.idle = idle
        #: When the next tick is due if no frame comes (None: at once).
        self.due_s: float | None = None
        self._balls = 0
        self._missed_run = 0                  # timeout ticks in a row while ready
        self._last_frame_s: float | None = None
        self._link_state = None
        #: ``(t, text)`` of link events and gaps, the newest MAX_EVENTS (a service that runs
        #: for months must not grow a list without bound).
        self.events: deque[tuple[float, str]] = deque(maxlen=MAX_EVENTS)
        self.last_status: Status | None = None
        self._ball: Ball | None = None
        self._sent_s: float | None = None     # when this tick's command was written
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
    def service(self, now: float):
        """Poll; tick if a BALL came, or if the frame timeout (:attr:`due_s`) has passed.

        Returns the tick's telemetry record, or None when there was nothing to tick for
        (no frame yet, or only STATUS / handshake traffic)."""
        ball = self._receive(now)
        due = self.due_s
        if ball is None:
            if due is not None and now < due:
                return None
            self._count_timeout(now, due)
        else:
            self.stats.frame_ticks += 1
            self._frames_resumed(now)
        self.stats.ticks += 1
        return self._step(now, ball)

    def _frames_resumed(self, now: float) -> None:
        """A BALL after timeout ticks: say how long the frames stopped (once per gap)."""
        missed = self._missed_run
        if missed >= GAP_LOG_TICKS and self._last_frame_s is not None:
            gap_ms = (now - self._last_frame_s) * 1e3
            self.events.append((now, f"BALL frames resumed after {gap_ms:.0f} ms "
                                     f"({missed} timeout ticks)"))
            log.info("BALL frames resumed after %.0f ms (%d timeout ticks)", gap_ms, missed)
        self._missed_run = 0
        self._last_frame_s = now

    def tick(self, now: float):
        """Poll, follow the link, dispatch, step, send, whatever came: one unconditional
        tick (not counted in :attr:`stats`, which times the run).  Returns the loop's
        telemetry record."""
        return self._step(now, self._receive(now))

    def _receive(self, now: float) -> Ball | None:
        messages = self.link.poll(now)
        self._follow_link(now)
        return self._dispatch(now, messages)

    def _step(self, now: float, ball: Ball | None):
        self.due_s = now + self.timeout_s
        command, record = self.loop.step(now, ball)
        if command is not None and self.link.state is LinkState.READY:
            self.link.send(command)
            self._sent_s = self.clock.now()
        if self.on_record is not None:
            self.on_record(record)
        if self.on_tick is not None:
            self.on_tick(now, record)
        return record

    def _count_timeout(self, now: float, due: float | None) -> None:
        s = self.stats
        s.timeout_ticks += 1
        if due is None:
            return                          # the first tick: nothing was due yet
        if self.link.state is LinkState.READY:
            s.missed_frames += 1
            self._missed_run += 1
        late = now - due
        if late > 0.0:
            s.late_sum_s += late
            if late > s.max_late_s:
                s.max_late_s = late
            if late > LATE_TICK_S:
                s.deadline_misses += 1

    def _dispatch(self, now: float, messages) -> Ball | None:
        """Each message to its handler; returns the newest BALL of this poll (or None)."""
        self._ball = None
        self._balls = 0
        handlers = self.handlers
        for msg in messages:
            handler = handlers.get(type(msg))
            if handler is not None:
                handler(now, msg)
        if self._balls > 1:
            self.stats.coalesced += self._balls - 1
        return self._ball

    def _on_ball(self, now: float, msg: Ball) -> None:
        self._ball = msg  # only the newest counts: older ones are already history
        self._balls += 1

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

    # ------------------------------------------------------------------ the run
    def run(self, duration_s: float | None = None,
            should_stop: Callable[[], bool] | None = None) -> RunStats:
        """Tick on every BALL frame (and on the frame timeout) until ``duration_s`` passes
        or ``should_stop()``.  Blocks in ``link.wait_until`` between ticks."""
        clock = self.clock
        start = clock.now()
        end = start + duration_s if duration_s is not None else math.inf
        while True:
            if should_stop is not None and should_stop():
                break
            now = clock.now()
            if now >= end:
                break
            due = self.due_s
            if due is None or due > now:
                self._wait(min(end, due if due is not None else now), now)
                now = clock.now()
            frames, ticks = self.stats.frame_ticks, self.stats.ticks
            self._sent_s = None
            self.service(now)
            if self.stats.frame_ticks != frames:
                # up to the command's write: the hooks after it (telemetry, watchdog,
                # control socket) are not on the path from the BALL to its SERVO
                sent = self._sent_s
                self.stats.response.add((clock.now() if sent is None else sent) - now)
                self.grid.observe(now)
            if self.idle is not None and self.stats.ticks != ticks:
                self.idle()
        return self.stats

    def _wait(self, deadline: float, now: float) -> None:
        # frames are expected only from a ready link (handshaking or closed: just block)
        spin = (self.grid.window(now, self.spin_s, self.spin_after_s)
                if self.spin_s > 0.0 and self.link.state is LinkState.READY else None)
        if spin is None:
            self.link.wait_until(deadline)
        else:
            self.link.wait_until(deadline, spin)
