r"""The servo-command model: the servo angle in effect, from the commands sent.

Each command takes effect ``actuator_delay_s`` after it was issued (the PWM frame it waits
for, held until the next) and the servo follows it with a first-order lag of
``servo.time_constant_s``: between two command changes

    phi(s) = c + (p - c) e^{-s/tau}

with ``p`` the angle at the start and ``c`` the command in effect.  The model lives on
sensor time (s).  :meth:`ServoCommandModel.integrate` is the one place this is
integrated: it gives the dead-time predictor (:mod:`.predictor`) the first and second
integrals over its horizon (without moving the model), and
:meth:`~ServoCommandModel.advance` moves the model over the filter's predict step with its
first integral (the mean angle), consuming the commands that took effect.  The integrals of
the lag over a segment are exact.

Units: rad, s.
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["ServoCommandModel", "MAX_PLANNED_COMMANDS"]

#: Commands kept planned ahead; when frames stop the model does not advance, so bound it.
MAX_PLANNED_COMMANDS = 64


class ServoCommandModel:
    """Both axes' servo angle in effect, and the commands planned to take effect.

    Parameters
    ----------
    tau_s : float
        Servo lag time constant, s (0: the servo jumps to the command).

    Attributes
    ----------
    t : float
        Sensor time the present state is at, s.
    px, py : float
        Angle in effect at :attr:`t`, rad.
    cx, cy : float
        Command in effect at :attr:`t`, rad.
    """

    __slots__ = ("tau_s", "t", "px", "py", "cx", "cy", "_sched")

    def __init__(self, tau_s: float):
        self.tau_s = float(tau_s)
        self._sched: deque = deque()          # (t_effect_sensor_s, phi_x, phi_y)
        self.reset()

    def reset(self) -> None:
        """Level servo, no planned commands, at sensor time 0."""
        self.px = self.py = 0.0
        self.cx = self.cy = 0.0
        self.t = 0.0
        self._sched.clear()

    def clear_plan(self) -> None:
        """Drop the planned commands (their host -> sensor time mapping is void)."""
        self._sched.clear()

    def assume(self, phi_x: float, phi_y: float) -> None:
        """No sensor time yet: assume the servo is at this command already (rad)."""
        self.cx = self.px = phi_x
        self.cy = self.py = phi_y

    def plan(self, t_effect: float, phi_x: float, phi_y: float) -> bool:
        """A command (rad) taking effect at sensor time ``t_effect`` (s).  Returns True when it
        is in effect at once (``t_effect`` not after :attr:`t`), so the command changed now."""
        sched = self._sched
        if sched and t_effect < sched[-1][0]:
            # time went backwards (clock step / resync): drop the future we had planned
            sched.clear()
        if t_effect <= self.t:
            self.cx, self.cy = phi_x, phi_y
            sched.clear()
            return True
        sched.append((t_effect, phi_x, phi_y))
        if len(sched) > MAX_PLANNED_COMMANDS:
            _t0, self.cx, self.cy = sched.popleft()
        return False

    def integrate(self, t0: float, t1: float) -> tuple:
        r"""Integrals of the angle from sensor time ``t0`` to ``t1`` (the present state taken
        at ``t0``), through the planned commands; the model does not move (the dead-time
        predictor's horizon).

        Returns
        -------
        tuple of 8 floats
            ``(i1x, i1y, i2x, i2y, px, py, cx, cy)``: ``i1 = int_t0^t1 phi`` (rad s),
            ``i2 = int_t0^t1 (t1 - s) phi(s) ds`` (rad s^2), and the angle and command in
            effect at ``t1``.
        """
        # (one name a line: four targets at once build and unpack a tuple)
        px = self.px
        py = self.py
        cx = self.cx
        cy = self.cy
        if not t1 > t0:
            return 0.0, 0.0, 0.0, 0.0, px, py, cx, cy
        tau = self.tau_s
        i1x = i1y = i2x = i2y = 0.0
        t = t0
        if tau > 0.0:
            ntau = -tau
            expm1 = math.expm1
            # the segments between the planned commands, then the last one up to t1 (a
            # command planned before t0 takes effect at t0: no segment before it)
            for tb, ncx, ncy in self._sched:
                if tb >= t1:
                    break
                if tb > t:
                    h = tb - t
                    # int_0^h phi = c h + (p - c) tau (1 - e^{-h/tau}), with
                    # em = e^{-h/tau} - 1 = -(1 - e^{-h/tau}); written with em and -tau so
                    # no negation is computed (the same floats: IEEE negation is exact)
                    em = expm1(h / ntau)
                    dx, dy = px - cx, py - cy
                    # int_0^h (h - s) phi over this segment, plus what came before held
                    # over h:  c h^2/2 + (p - c) tau (h - tau (1 - e^{-h/tau}))
                    hh = 0.5 * h * h
                    k2 = tau * (h + tau * em)
                    i2x = i2x + i1x * h + (cx * hh + dx * k2)
                    i2y = i2y + i1y * h + (cy * hh + dy * k2)
                    i1x += cx * h - dx * tau * em
                    i1y += cy * h - dy * tau * em
                    # phi(h) = c + (p - c) e^{-h/tau}
                    keep = 1.0 + em
                    px, py = cx + dx * keep, cy + dy * keep
                    t = tb
                cx, cy = ncx, ncy
            # the last segment, up to t1 (t < t1 here)
            h = t1 - t
            em = expm1(h / ntau)
            dx, dy = px - cx, py - cy
            hh = 0.5 * h * h
            k2 = tau * (h + tau * em)
            i2x = i2x + i1x * h + (cx * hh + dx * k2)
            i2y = i2y + i1y * h + (cy * hh + dy * k2)
            i1x += cx * h - dx * tau * em
            i1y += cy * h - dy * tau * em
            keep = 1.0 + em
            return i1x, i1y, i2x, i2y, cx + dx * keep, cy + dy * keep, cx, cy
        # no lag: the angle is the command, piecewise constant
        for tb, ncx, ncy in self._sched:
            if tb >= t1:
                break
            if tb > t:
                h = tb - t
                hh = 0.5 * h * h
                i2x = i2x + i1x * h + cx * hh
                i2y = i2y + i1y * h + cy * hh
                i1x += cx * h
                i1y += cy * h
                t = tb
            cx, cy = ncx, ncy
        h = t1 - t
        hh = 0.5 * h * h
        i2x = i2x + i1x * h + cx * hh
        i2y = i2y + i1y * h + cy * hh
        i1x += cx * h
        i1y += cy * h
        return i1x, i1y, i2x, i2y, cx, cy, cx, cy

    def advance(self, t1: float) -> tuple[float, float]:
        """Move the model to sensor time ``t1`` (the commands that took effect are consumed);
        return the mean angles over the interval (rad), or the present angles when ``t1`` is
        not after :attr:`t`.  The filter's per-tick step: :meth:`integrate`'s first integral
        (the second is computed too and dropped, so the integral is written once)."""
        t = self.t
        T = t1 - t
        if not T > 0.0:
            return self.px, self.py
        i1x, i1y, _i2x, _i2y, px, py, cx, cy = self.integrate(t, t1)
        sched = self._sched
        while sched and sched[0][0] < t1:
            sched.popleft()
        # (one store a line: four targets at once build and unpack a tuple)
        self.px = px
        self.py = py
        self.cx = cx
        self.cy = cy
        self.t = t1
        return i1x / T, i1y / T
