r"""Backlash inverse: servo commands that put the plate where the controller wants it.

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

The controller and the estimator keep working in plate angles (the estimator is told
``p``); only what goes to the servo changes.  Plain floats (per-tick path).
"""

from __future__ import annotations

__all__ = ["BacklashInverse"]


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
