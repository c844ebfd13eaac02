r"""The dead-time predictor: the ball state when a command issued now takes effect.

The controller acts on this predicted state (a Smith predictor in state form), so neither
the sensor latency nor the PWM wait is inside the feedback loop; the servo lag itself is
part of the modelled plant.  From the last filtered state ``xi`` (the rolling centre, see
:mod:`.ball`) at sensor time ``t0`` to ``t1``, with ``T = t1 - t0`` and the servo angle
``phi`` of the :class:`~.servo_model.ServoCommandModel` (the commands already sent):

    xi(t1)  = xi + xi' T + (int (t1 - s) phi ds) / alpha - f T^2 / 2
    xi'(t1) = xi' + (int phi ds) / alpha - f T

``f`` is friction as an acceleration less any bias (:mod:`.bias`), evaluated once at the start of the horizon (the
velocity cannot change enough over a dead time to matter).  The result is converted back to
the ball relative to the plate, ``x = xi - r_ball theta(phi)``, ``x' = xi' - r_ball theta'``.
"""

from __future__ import annotations

import math

from ..model import InverseModel, friction_phi_2d
from .rolling import RollingGeometry
from .servo_model import ServoCommandModel

__all__ = ["DeadTimePredictor"]


class DeadTimePredictor:
    """Runs the filtered state forward through the servo-command model (read-only).

    Parameters
    ----------
    servo : ServoCommandModel
    model : InverseModel
        ``alpha`` (rad per m/s^2) and friction.
    rolling : RollingGeometry
        ``xi - x`` for a servo state.
    max_horizon_s : float
        Longest horizon predicted across, s.

    Attributes
    ----------
    xi : tuple of 4 floats
        The rolling-centre state ``(xi_x, xi_x', xi_y, xi_y')`` of the last prediction.
    """

    __slots__ = ("servo", "model", "rolling", "_ainv", "max_horizon_s", "xi")

    def __init__(self, servo: ServoCommandModel, model: InverseModel, rolling: RollingGeometry,
                 max_horizon_s: float):
        self.servo = servo
        self.model = model
        self.rolling = rolling
        self._ainv = 1.0 / model.alpha
        self.max_horizon_s = float(max_horizon_s)
        self.xi = (math.nan, math.nan, math.nan, math.nan)

    def predict(self, t0: float, t1: float, kx, ky, rel_vx: float, rel_vy: float,
                bias_x: float = 0.0, bias_y: float = 0.0) -> tuple:
        """Predict the filters' state from sensor time ``t0`` to ``t1`` (s).

        Parameters
        ----------
        kx, ky : AxisKalman
            The filters, at ``t0``: their state is the rolling centre ``xi`` (m, m/s).
        rel_vx, rel_vy : float
            Ball velocity relative to the plate at ``t0`` (m/s), for friction.
        bias_x, bias_y : float
            An acceleration the model misses (m/s^2, :mod:`.bias`), added to the model's.

        Returns
        -------
        tuple of 4 floats
            ``(x, vx, y, vy)`` of the ball relative to the plate at ``t1``; the rolling-centre
            state is kept in :attr:`xi`.
        """
        fx, fy = friction_phi_2d(rel_vx, rel_vy, self.model)
        return self.across(t0, t1, kx, ky, fx, fy, bias_x, bias_y)

    def across(self, t0: float, t1: float, kx, ky, fx: float, fy: float,
               bias_x: float = 0.0, bias_y: float = 0.0) -> tuple:
        """:meth:`predict` with the friction given as the servo angles that cancel it
        (``fx, fy``, rad: :func:`~balancer_daemon.model.friction_phi_2d` at ``t0``, e.g.
        :meth:`.ProcessModel.friction`, which keeps it for the filter's next step)."""
        T = t1 - t0
        if T > self.max_horizon_s:
            t1 = t0 + self.max_horizon_s
            T = t1 - t0
        ainv = self._ainv
        # f = friction / alpha - bias: everything but the servo angle, as a deceleration
        fx = fx * ainv - bias_x
        fy = fy * ainv - bias_y
        # (one name a line: four targets at once build and unpack a tuple)
        x = kx.pos
        vx = kx.vel
        y = ky.pos
        vy = ky.vel
        if T > 0.0:
            i1x, i1y, i2x, i2y, px, py, cx, cy = self.servo.integrate(t0, t1)
            hh = 0.5 * T * T
            # xi(t1) = xi + xi' T + int (t1 - s) phi / alpha - f T^2/2
            x += vx * T + i2x * ainv - fx * hh
            y += vy * T + i2y * ainv - fy * hh
            # xi'(t1) = xi' + int phi / alpha - f T
            vx += i1x * ainv - fx * T
            vy += i1y * ainv - fy * T
        else:
            servo = self.servo
            px, py, cx, cy = servo.px, servo.py, servo.cx, servo.cy
        self.xi = (x, vx, y, vy)
        # back to the ball relative to the plate: x = xi - r theta, x' = xi' - r theta'
        ox, oxd, oy, oyd = self.rolling.offsets(px, py, cx, cy)
        return (x - ox, vx - oxd, y - oy, vy - oyd)
