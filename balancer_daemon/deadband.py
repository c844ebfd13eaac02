r"""Servo deadband compensation: the command the servo takes, chosen to follow the wanted one.

A hobby servo ignores a new command that differs from its present target by less than its
deadband ``db`` (``servo.deadband_rad``): the target only moves in jumps of at least
``db``.  A slowly moving wanted angle (a circle's feedforward turns by a few mrad per PWM
frame) is then followed by a staircase that trails it by ``db / 2`` on average, a lag of
tens of milliseconds at that rate which no feedforward lead models.

Per axis, with ``T`` the target the servo is believed to hold and ``phi`` the wanted angle,
``e = phi - T``:

* ``|e| >= db``: send ``phi``; the servo takes it (``T = phi``);
* ``db / 2 <= |e| < db``: send ``T + db sign(e)`` (just beyond the deadband): the
  servo's target steps to the grid point nearest ``phi``;
* ``|e| < db / 2``: send ``T``: the servo would not move anyway, and the target is already
  the nearest it can be.

So the target stays within ``db / 2`` of the wanted angle, centred on it instead of
trailing it.  The loop uses it while the reference moves; at rest the deadband is left
to do what it does well, keeping the quantised feedback's small changes off the plate
(the belief still follows the commands).  The belief ``T`` is what was sent last, which is the servo's target as long as
every command that should move it is held until the servo's next PWM frame (a command
repeats each tick until ``phi`` moves on by ``db / 2``).

Units: rad.  Plain floats (per-tick path).
"""

from __future__ import annotations

import math

__all__ = ["DeadbandCompensator", "STEP_MARGIN"]

#: A step of exactly the deadband may be taken or not depending on rounding: step this much
#: beyond it, as a fraction of the deadband.
STEP_MARGIN = 0.05


class DeadbandCompensator:
    """Both axes' deadband compensation (see the module doc).

    Parameters
    ----------
    deadband_rad : float
        The servo's deadband, rad (0: commands pass unchanged).

    Attributes
    ----------
    tx, ty : float
        The targets the servos are believed to hold, rad (NaN: unknown, the next command
        passes unchanged and becomes the belief).
    """

    __slots__ = ("db", "step", "tx", "ty")

    def __init__(self, deadband_rad: float):
        self.db = float(deadband_rad)
        self.step = self.db * (1.0 + STEP_MARGIN)
        self.reset()

    def reset(self) -> None:
        """Forget the servos' targets (link down, a level pose, a new session)."""
        self.tx = self.ty = math.nan

    def _axis(self, phi: float, t: float) -> float:
        e = phi - t
        db = self.db
        if not (-db < e < db):                    # also NaN (t unknown): take phi
            return phi
        if e >= 0.5 * db:
            return t + self.step
        if e <= -0.5 * db:
            return t - self.step
        return t

    def follow(self, phi_x: float, phi_y: float) -> None:
        """The wanted angles ``phi_x, phi_y`` (rad) are sent unchanged: only follow the
        servos' targets (a change of at least the deadband moves them).  :meth:`command`
        with ``on`` False, without its result (the loop's tick at rest)."""
        db = self.db
        if not -db < phi_x - self.tx < db:        # also NaN: unknown until a command moves it
            self.tx = phi_x
        if not -db < phi_y - self.ty < db:
            self.ty = phi_y

    def command(self, phi_x: float, phi_y: float, limit: float, on: bool = True
                ) -> tuple[float, float]:
        """The commands to send for the wanted angles ``phi_x, phi_y`` (rad), within
        ``+-limit`` (rad).  ``on`` False passes them unchanged and only follows the
        servos' targets (a change of at least the deadband moves them)."""
        db = self.db
        if db <= 0.0:
            return phi_x, phi_y
        if not on:
            self.follow(phi_x, phi_y)
            return phi_x, phi_y
        # max(-limit, min(limit, c)) without the builtins' calls (per tick; NaN -> limit alike)
        nl = -limit
        cx = self._axis(phi_x, self.tx)
        cx = cx if cx < limit else limit
        cx = cx if cx > nl else nl
        cy = self._axis(phi_y, self.ty)
        cy = cy if cy < limit else limit
        cy = cy if cy > nl else nl
        self.tx = cx
        self.ty = cy
        return cx, cy
