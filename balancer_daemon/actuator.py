r"""What goes to the servo beyond the plate angle the controller asks for.

The controller and the estimator work in plate angles; two imperfections of a hobby servo
train are taken out of the command on its way to the wire.

Backlash inverse (:class:`BacklashInverse`)
-------------------------------------------

Between the servo and the plate sits a gap of total width ``w`` (``servo.backlash_rad``,
measured by ``balancer identify``): the plate stays put while the servo moves inside the
gap, and is pushed along once the servo reaches either side (``plate = clamp(plate,
servo - w/2, servo + w/2)``, :class:`~.sim.servo.Backlash`).  Commanding the plate angle
``p`` as such, every reversal of the command is lost in the gap: a limit cycle of the
hold.  The inverse of the clamp asks for

    s = p + c w/2   when p rises above the plate's last angle
    s = p - c w/2   when p falls below it
    s unchanged     otherwise

so that the servo pushes the plate from the side it must.  ``c`` is how much of the
believed gap is taken out (``controller.backlash_compensation``, off by default): a gap
believed larger than it is makes the plate jump at every reversal, which costs the hold
more than the play itself.

Deadband dither (:class:`DeadbandDither`)
-----------------------------------------
The servo ignores a new target closer than ``servo.deadband_rad`` to its present one, so a
controller asking for small corrections moves the plate in steps of the deadband: the ball
rests anywhere within ``+- deadband / (alpha kp)`` of the target (a dead zone of position).
A sensor coarser than that zone hides it; a finer one shows the ball parked off target.
Alternating the command by ``+- deadband / 2`` from one PWM frame to the next makes every
frame a change the servo takes: its lag averages the square wave (``tau`` against a
``2 / pwm_rate`` period), so the plate follows the mean -- the command -- without the dead
zone, and the ripple left on the ball is of the order of micrometres.

The estimator is told the plate angle the controller asked for, never these commands.
:class:`ServoOutput` composes the two with the believed level pose into the SERVO sent.
Plain floats (per-tick path).
"""

from __future__ import annotations

import math

from firmware_protocol import Servo

__all__ = ["BacklashInverse", "DeadbandDither", "ServoOutput", "DITHER_CHOICES"]

#: ``controller.deadband_dither``: always, never, or when the sensor resolves the dead zone
#: (not on/off: YAML reads those as booleans).
DITHER_CHOICES = ("auto", "always", "never")
_new = object.__new__
_set_x, _set_y, _set_seq = Servo.phi_x_rad.__set__, Servo.phi_y_rad.__set__, Servo.seq.__set__


class _Axis:
    __slots__ = ("half", "plate", "servo")

    def __init__(self, half: float):
        self.half = half
        self.plate = self.servo = 0.0

    def command(self, p: float, lim: float) -> float:
        if not p - p == 0.0:            # not finite: passed on (the caller's safety net)
            return p
        # the inverse of plate = clamp(plate, servo - h, servo + h), within +-lim
        h = self.half
        if p > self.plate:
            s = p + h
            self.servo = s if s < lim else lim
        elif p < self.plate:
            s = p - h
            self.servo = s if s > -lim else -lim
        self.plate = p
        return self.servo


class BacklashInverse:
    """Per-axis backlash inverse from the believed gap (``c w / 2`` each side).

    Parameters
    ----------
    width_rad : float
        Believed total gap between servo and plate, rad (0: commands pass unchanged).
    compensation : float
        Share of it taken out (``c``; 0: off).

    Attributes
    ----------
    enabled : bool
    """

    __slots__ = ("enabled", "_x", "_y")

    def __init__(self, width_rad: float, compensation: float):
        half = 0.5 * float(width_rad) * float(compensation)
        self.enabled = half > 0.0
        self._x = _Axis(half)
        self._y = _Axis(half)

    def reset(self, phi_x: float = 0.0, phi_y: float = 0.0) -> None:
        """The servo is at ``(phi_x, phi_y)`` with the plate centred in the gap (rad)."""
        for a, p in ((self._x, phi_x), (self._y, phi_y)):
            a.plate = a.servo = p

    def command(self, phi_x: float, phi_y: float, limit: float) -> tuple[float, float]:
        """Servo angles (rad, within ``+-limit``) that put the plate at ``(phi_x, phi_y)``
        (rad, from level)."""
        if not self.enabled:
            return phi_x, phi_y
        return self._x.command(phi_x, limit), self._y.command(phi_y, limit)

    @classmethod
    def from_config(cls, cfg) -> "BacklashInverse":
        """From ``servo.backlash_rad`` and ``controller.backlash_compensation``."""
        return cls(cfg.servo.backlash_rad, getattr(cfg.controller, "backlash_compensation", 0.0))


class DeadbandDither:
    """``+- deadband / 2`` added to the servo command, the sign flipping every PWM frame.

    Parameters
    ----------
    deadband_rad : float
        The servo's deadband (``servo.deadband_rad``), rad.
    pwm_rate_hz : float
        PWM frame rate, Hz.
    enabled : bool

    Attributes
    ----------
    amplitude_rad : float
        ``deadband / 2`` when enabled, else 0.
    """

    __slots__ = ("amplitude_rad", "pwm_rate_hz")

    def __init__(self, deadband_rad: float, pwm_rate_hz: float, enabled: bool):
        on = enabled and deadband_rad > 0.0 and pwm_rate_hz > 0.0
        self.amplitude_rad = 0.5 * float(deadband_rad) if on else 0.0
        self.pwm_rate_hz = float(pwm_rate_hz)

    @staticmethod
    def wanted(cfg, alpha: float) -> bool:
        """``controller.deadband_dither``: ``auto`` means the sensor's pitch is finer than
        the dead zone's width ``2 deadband / (alpha kp)`` (alpha in rad per m/s^2)."""
        mode = getattr(cfg.controller, "deadband_dither", "never")
        if mode != "auto":
            return mode == "always"
        kp = cfg.controller.kp
        if not kp > 0.0:
            return False
        return cfg.sensor.pitch_m < 2.0 * cfg.servo.deadband_rad / (alpha * kp)

    @classmethod
    def from_config(cls, cfg, alpha: float) -> "DeadbandDither":
        s = cfg.servo
        return cls(s.deadband_rad, s.pwm_rate_hz, cls.wanted(cfg, alpha))

    def offset(self, now: float) -> float:
        """The dither to add at host time ``now`` (s), rad: ``+a`` in odd frames, ``-a`` in
        even ones (0 when off, or at a non-finite time)."""
        a = self.amplitude_rad
        if a == 0.0 or not now - now == 0.0:
            return 0.0
        return a if math.floor(now * self.pwm_rate_hz) % 2 else -a


class ServoOutput:
    """The plate angle the loop wants -> the SERVO it sends.

    The believed gear play is taken out (:class:`BacklashInverse`), the deadband dithered
    while the ball is held at rest (:class:`DeadbandDither`), and the believed level pose
    (``servo.zero_offset_rad``) added: the controller and the estimator work from level.

    Parameters
    ----------
    backlash : BacklashInverse
    dither : DeadbandDither
    zero_offset_rad : (float, float)
        Servo angles (x, y) at which the plate is level, rad.
    """

    __slots__ = ("backlash", "dither", "zero_x", "zero_y", "_backlash", "_dither")

    def __init__(self, backlash: BacklashInverse, dither: DeadbandDither,
                 zero_offset_rad: tuple[float, float]):
        self.backlash = backlash
        self.dither = dither
        self.zero_x, self.zero_y = (float(v) for v in zero_offset_rad)
        # the parts that are off are skipped, not called (per tick)
        self._backlash = backlash.command if backlash.enabled else None
        self._dither = dither.offset if dither.amplitude_rad != 0.0 else None

    @classmethod
    def from_config(cls, cfg, alpha: float, zero_offset_rad: tuple[float, float]) -> "ServoOutput":
        """From the config's servo and controller sections (``alpha`` in rad per m/s^2)."""
        return cls(BacklashInverse.from_config(cfg), DeadbandDither.from_config(cfg, alpha),
                   zero_offset_rad)

    def command(self, now: float, phi_x: float, phi_y: float, limit: float, at_rest: bool):
        """The :class:`~firmware_protocol.Servo` that puts the plate at ``(phi_x, phi_y)``
        (rad from level; servo angles within ``+-limit`` before the level pose) at host
        time ``now`` (s); ``at_rest``: the ball is balanced on a reference at rest (dither)."""
        backlash = self._backlash
        if backlash is None:
            sx = phi_x
            sy = phi_y
        else:
            sx, sy = backlash(phi_x, phi_y, limit)
        if self._dither is not None and at_rest:
            dz = self._dither(now)
            sx += dz
            sy += dz
        # firmware_protocol.servo_command, inlined (one call fewer per tick): the frozen
        # message's slots set directly
        m = _new(Servo)
        _set_x(m, sx + self.zero_x)
        _set_y(m, sy + self.zero_y)
        _set_seq(m, 0)
        return m
