"""One hobby position servo (one axis) as the simulated rig sees it.

Model
-----
* **PWM hold.**  The servo only learns a new command at a PWM frame edge.  Edges are at the
  absolute times ``k / pwm_rate_hz`` (k = 1, 2, ...; the servo starts at ``t = 0``).
  :meth:`Servo.command` writes the "duty register" (the firmware's latest command); the
  next edge latches it.  An edge that falls exactly on the time an :meth:`Servo.advance`
  call ends is processed by that call, so a command written at that time waits one whole
  frame ("takes effect at the next edge", strictly after the command).
* **Deadband.**  At an edge the register is compared with the current *target*: a change of
  less than ``deadband_rad`` is ignored (the target stays).  The register keeps its value
  and is compared again at every edge, so a later, larger change is taken.
* **Clamp.**  Commands are clamped to ``+/- angle_max_rad`` when written.
* **Motion.**  Between edges the angle follows a first-order lag toward the target,
  ``phi' = (target - phi) / tau``, with the rate limited to ``slew_max_rad_s``.  That is
  integrated exactly: while ``|target - phi| > slew * tau`` the servo moves at the slew
  rate (a straight line), then the error decays as ``exp(-t / tau)``.  ``tau = 0`` is a
  pure slew limiter.

The angle is continuous; its rate jumps at an edge that changes the target and bends where
the slew segment ends.  :attr:`Servo.next_kink` says when the next such point can come, so
the rig can put a plant step boundary there.

Everything is plain floats: :meth:`Servo.advance` runs several times per plant step.

:class:`Backlash` is the gear train's play between the servo and the plate, applied by the
rig to the servo's angle on its way to the plate.
"""

from __future__ import annotations

import math

__all__ = ["Servo", "Backlash"]

_INF = math.inf


class Servo:
    """One position servo with PWM hold, deadband, clamp, slew limit and first-order lag.

    Attributes
    ----------
    phi : float
        Current angle, rad.
    phidot : float
        Current rate, rad/s: the right derivative at ``t`` (after an edge latched at ``t``).
    phidot_before : float
        The left derivative at ``t``: the rate just before ``t``, before an edge at ``t``
        changed the target (equal to ``phidot`` unless an edge fell exactly on ``t``).
    target : float
        The latched target angle, rad.
    t : float
        Current time, s (absolute simulation time, starts at 0).
    next_kink : float
        Earliest time after ``t`` at which the rate may jump or bend: the next PWM edge or
        the end of the current slew segment, whichever comes first.
    """

    __slots__ = ("tau", "slew", "deadband", "pwm_rate_hz", "angle_max", "phi", "phidot",
                 "phidot_before", "target", "t", "next_kink", "_register", "_writes",
                 "_next_edge", "_edge_k", "_thr", "_thr_hi")

    def __init__(self, time_constant_s: float, slew_max_rad_s: float, deadband_rad: float,
                 pwm_rate_hz: float, angle_max_rad: float, phi0: float = 0.0):
        if not time_constant_s >= 0.0:
            raise ValueError(f"time_constant_s must be >= 0, got {time_constant_s!r}")
        if not slew_max_rad_s > 0.0:
            raise ValueError(f"slew_max_rad_s must be > 0, got {slew_max_rad_s!r}")
        if not deadband_rad >= 0.0:
            raise ValueError(f"deadband_rad must be >= 0, got {deadband_rad!r}")
        if not pwm_rate_hz > 0.0:
            raise ValueError(f"pwm_rate_hz must be > 0, got {pwm_rate_hz!r}")
        if not angle_max_rad > 0.0:
            raise ValueError(f"angle_max_rad must be > 0, got {angle_max_rad!r}")
        self.tau = float(time_constant_s)
        self.slew = float(slew_max_rad_s)
        self.deadband = float(deadband_rad)
        self.pwm_rate_hz = float(pwm_rate_hz)
        self.angle_max = float(angle_max_rad)
        self.phi = self._clamp(float(phi0))
        self.target = self.phi
        self._register = self.phi                        # what the PWM sends
        self._writes: list[tuple[float, float]] = []     # (time, command) written ahead of t
        self.phidot = self.phidot_before = 0.0
        self.t = 0.0
        self._edge_k = 1
        self._next_edge = 1.0 / self.pwm_rate_hz
        self.next_kink = self._next_edge
        # |error| above which the lag would ask for more than the slew rate; the slew segment
        # is taken to end within a relative 1e-9 (and 1e-15 rad) of it, so rounding cannot
        # leave a sliver of slew to integrate
        self._thr = self.slew * self.tau
        self._thr_hi = self._thr * (1.0 + 1e-9) + 1e-15

    @classmethod
    def from_config(cls, servo_cfg, phi0: float = 0.0, axis: int = 0) -> "Servo":
        """Build from the ``servo`` config section (a whole Config is accepted too); ``axis``
        (0 = x, 1 = y) picks a per-axis ``time_constant_s``."""
        s = getattr(servo_cfg, "servo", servo_cfg)
        tau = s.time_constant_s
        if isinstance(tau, (tuple, list)):
            tau = tau[axis]
        return cls(tau, s.slew_max_rad_s, s.deadband_rad, s.pwm_rate_hz, s.angle_max_rad, phi0)

    def _clamp(self, phi: float) -> float:
        if not math.isfinite(phi):
            raise ValueError(f"servo command must be finite, got {phi!r}")
        a = self.angle_max
        return a if phi > a else -a if phi < -a else phi

    @property
    def next_edge(self) -> float:
        """Time of the next PWM edge, s."""
        return self._next_edge

    def command(self, phi_rad: float, at_s: float | None = None) -> None:
        """Write the latest command (rad), clamped to the limit; latched at the next PWM edge.

        ``at_s`` is when the command is written, if that is later than :attr:`t` (the owner
        has not advanced the servo that far yet): edges up to ``at_s`` still latch the
        previous command.  By default the command is written now, at :attr:`t`.
        """
        phi = self._clamp(float(phi_rad))
        if at_s is None or at_s <= self.t:
            self._writes.clear()
            self._register = phi
        else:
            self._writes.append((at_s, phi))

    def advance(self, t_s: float) -> None:
        """Move to absolute time ``t_s`` (>= :attr:`t`), latching at every PWM edge on the way."""
        t = self.t
        if t_s < t:
            raise ValueError(f"servo time cannot go back: at {t!r}, asked for {t_s!r}")
        before = None
        while self._next_edge <= t_s:
            edge = self._next_edge
            self._move(edge - t)
            t = edge
            if edge == t_s:
                before = self._rate()
            self._latch(edge)
        self._move(t_s - t)
        self._settle(t_s, before)

    def advance_mid(self, t_s: float) -> tuple[float, float]:
        """:meth:`advance` to ``t_s`` and return ``(phi, phidot)`` at the midpoint of the way.

        The simulated rig samples the servo like this at every plant step.  When no kink
        lies strictly inside the interval (``next_kink >= t_s``) the motion is one straight
        slew or one exponential, and both points come from a single ``exp``.
        """
        t = self.t
        if self.next_kink < t_s or t_s < t:
            self.advance(0.5 * (t + t_s))
            mid = (self.phi, self.phidot)
            self.advance(t_s)
            return mid
        target = self.target
        phi = self.phi
        e = target - phi
        dt = t_s - t
        if e > self._thr_hi or e < -self._thr_hi:
            rate = self.slew if e > 0.0 else -self.slew
            mid = (phi + 0.5 * dt * rate, rate)
            self.phi = phi + dt * rate
        elif e == 0.0 or self.tau == 0.0:    # at rest (a pure slew limiter has arrived)
            mid = (target, 0.0)
            self.phi = target
        else:
            f = math.exp(-0.5 * dt / self.tau)
            em = e * f
            mid = (target - em, em / self.tau)
            self.phi = target - em * f
        before = None
        if self._next_edge <= t_s:           # only on t_s itself: next_kink >= t_s
            before = self._rate()
            self._latch(self._next_edge)
        self._settle(t_s, before)
        return mid

    def _latch(self, edge: float) -> None:
        """The PWM edge at ``edge``: take the register as the target unless in the deadband."""
        writes = self._writes
        while writes and writes[0][0] < edge:
            self._register = writes.pop(0)[1]
        reg = self._register
        if abs(reg - self.target) >= self.deadband:
            self.target = reg
        self._edge_k += 1
        self._next_edge = self._edge_k / self.pwm_rate_hz

    def _settle(self, t_s: float, before: float | None) -> None:
        """Arrived at ``t_s``: take the writes up to now, set the rates and the next kink."""
        self.t = t_s
        writes = self._writes
        while writes and writes[0][0] <= t_s:
            self._register = writes.pop(0)[1]
        target = self.target
        e = target - self.phi
        thr = self._thr
        kink = self._next_edge
        if e > self._thr_hi or e < -self._thr_hi:
            rate = self.slew if e > 0.0 else -self.slew
            end = t_s + (e - thr if e > 0.0 else -e - thr) / self.slew
            if end > t_s:
                kink = end if end < kink else kink
            else:                            # the slew ends within rounding of now
                self.phi = target - thr if e > 0.0 else target + thr
                if thr == 0.0:
                    rate = 0.0
        else:
            rate = e / self.tau if thr > 0.0 else 0.0
        self.phidot = rate
        self.phidot_before = rate if before is None else before
        self.next_kink = kink

    def _rate(self) -> float:
        """phi' now for the current target: the slew-limited first-order lag."""
        e = self.target - self.phi
        if e > self._thr_hi:
            return self.slew
        if e < -self._thr_hi:
            return -self.slew
        return e / self.tau if self._thr > 0.0 else 0.0

    def _move(self, dt: float) -> None:
        """Exact motion over ``dt`` toward the (fixed) target: slew segment, then exponential."""
        target = self.target
        e = target - self.phi
        if e == 0.0 or dt <= 0.0:
            return
        thr = self._thr
        ae = e if e > 0.0 else -e
        if ae > self._thr_hi:
            t_slew = (ae - thr) / self.slew
            if dt < t_slew:
                self.phi += self.slew * dt if e > 0.0 else -self.slew * dt
                return
            dt -= t_slew
            e = thr if e > 0.0 else -thr
        if self.tau == 0.0:                  # no lag: arrived
            self.phi = target
            return
        self.phi = target - e * math.exp(-dt / self.tau)


class Backlash:
    """Play of total width ``width_rad`` between a servo (input) and the plate (output).

    The output stays where it is while the input moves inside the gap, and is pushed along
    once the input reaches either side of it: ``out = clamp(out, in - w/2, in + w/2)``.
    The rig samples it at the RK4 stage times in order (:meth:`follow`), so a contact that
    starts or ends inside a plant step costs that step its fourth order (not its stability).

    Attributes
    ----------
    out : float
        Output angle, rad (starts centred on the input).
    side : int
        +1 / -1 while the input pushes the output up / down, 0 inside the gap.
    """

    __slots__ = ("half", "out", "side")

    def __init__(self, width_rad: float, phi0: float = 0.0):
        if not width_rad >= 0.0:
            raise ValueError(f"backlash width must be >= 0, got {width_rad!r}")
        self.half = 0.5 * float(width_rad)
        self.out = float(phi0)
        self.side = 0

    def follow(self, phi: float) -> float:
        """Input now at ``phi`` (rad): move the output if the input pushes it; return it."""
        h = self.half
        if phi - self.out >= h:
            self.out, self.side = phi - h, 1
        elif self.out - phi >= h:
            self.out, self.side = phi + h, -1
        else:
            self.side = 0
        return self.out

    def rate(self, phidot: float) -> float:
        """Output rate for an input rate ``phidot`` at the last :meth:`follow` (rad/s)."""
        if (self.side > 0 and phidot > 0.0) or (self.side < 0 and phidot < 0.0):
            return phidot
        return 0.0
