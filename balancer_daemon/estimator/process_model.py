r"""The process model: what the rolling centre does between two sensor instants.

Per axis the filter's coordinate is the rolling centre ``xi = x + r_ball theta(phi)``, which
obeys the still-plate forward model, so over a step ``[t0, t1]`` its expected acceleration is

    u = (mean servo angle over the step - friction_phi(x')) / alpha
        + plate_rate_accel(x, servo angle, its rate)            (m/s^2)

with friction (:func:`~balancer_daemon.model.friction_phi_2d`) on the velocity relative to
the plate ``x' = xi' - r theta'`` and the plate's fling from :class:`~.plate_rate.PlateRateModel`
(optional).  The mean servo angle comes from the :class:`~.servo_model.ServoCommandModel`,
which this class moves forward in sensor time, keeping the rolling offsets ``xi - x`` of its
present state (:class:`~.rolling.RollingGeometry`) at hand for the estimator.

Units: m, m/s, m/s^2, rad, s.  No numpy: this is the per-tick path.
"""

from __future__ import annotations

import math

from ..model import InverseModel, RigParams, friction_phi_2d
from .plate_rate import PlateRateModel
from .rolling import RollingGeometry
from .servo_model import ServoCommandModel

__all__ = ["ProcessModel"]


class ProcessModel:
    """The acceleration of the rolling centre over a step, and the plate's present offsets.

    Parameters
    ----------
    servo : ServoCommandModel
        The servo angle in effect (shared with the dead-time predictor); moved forward here.
    rolling : RollingGeometry
        ``xi - x`` from the servo state.
    model : InverseModel
        The forward model's coefficients (``alpha``, friction).
    plate : PlateRateModel or None
        The plate's fling on the ball; None leaves it out of the model.

    Attributes
    ----------
    ox, oxd, oy, oyd : float
        ``r theta_x, r theta_x', r theta_y, r theta_y'`` (m, m/s) of the servo model's
        present state: the rolling centre minus the ball relative to the plate.
    """

    __slots__ = ("servo", "rolling", "model", "plate", "_ainv", "ox", "oxd", "oy", "oyd",
                 "_fvx", "_fvy", "_ffx", "_ffy")

    def __init__(self, servo: ServoCommandModel, rolling: RollingGeometry, model: InverseModel,
                 plate: PlateRateModel | None):
        self.servo = servo
        self.rolling = rolling
        self.model = model
        self.plate = plate
        self._ainv = 1.0 / model.alpha
        self._forget_friction()
        self.refresh()

    @classmethod
    def for_rig(cls, params: RigParams, model: InverseModel, servo_tau_s: float, *,
                rolling: bool = True, plate_rate: bool = True) -> "ProcessModel":
        """The rig's process model: a servo model with lag ``servo_tau_s`` (s), the rolling
        geometry of ``params`` (none without ``rolling``: ``xi = x``) and, with
        ``plate_rate``, the plate's fling (the servo model's recent angles give its rate)."""
        p = params
        return cls(ServoCommandModel(servo_tau_s),
                   RollingGeometry(p.r_ball if rolling else 0.0, p.r_p, p.d, servo_tau_s),
                   model, PlateRateModel(p) if plate_rate else None)

    def reset(self) -> None:
        """Level servo at sensor time 0, no plan, no angle history (link down, reset)."""
        self.servo.reset()
        if self.plate is not None:
            self.plate.reset()
        self._forget_friction()
        self.refresh()

    def refresh(self) -> None:
        """Recompute the offsets from the servo model's present state."""
        s = self.servo
        self.ox, self.oxd, self.oy, self.oyd = self.rolling.offsets(s.px, s.py, s.cx, s.cy)

    def command(self, t_effect: float | None, phi_x: float, phi_y: float) -> None:
        """A command (rad) taking effect at sensor time ``t_effect`` (s); None: there is no
        sensor time yet, so the servo is assumed to be there already."""
        if t_effect is None:
            self.servo.assume(phi_x, phi_y)
            self.refresh()
        elif self.servo.plan(t_effect, phi_x, phi_y):
            self.refresh()

    def friction(self, xi_vx: float, xi_vy: float) -> tuple[float, float]:
        """:func:`~balancer_daemon.model.friction_phi_2d` (rad) on the velocity relative to
        the plate, ``x' = xi' - r theta'``, of the rolling-centre velocity ``xi'`` (m/s) at the
        servo model's present state.

        Remembered: the dead-time predictor asks at the filter's state, and the next predict
        step (:meth:`accel`) starts from that same state, so it takes the value from here.
        """
        vx = xi_vx - self.oxd
        vy = xi_vy - self.oyd
        fx, fy = friction_phi_2d(vx, vy, self.model)
        # (a velocity with a zero component is not kept: the sign of that zero, which the
        # key's == does not see, is the sign of the friction's)
        if vx * vy != 0.0:
            self._fvx = vx
            self._fvy = vy
            self._ffx = fx
            self._ffy = fy
        else:
            self._fvx = math.nan
        return fx, fy

    def _forget_friction(self) -> None:
        self._fvx = self._fvy = self._ffx = self._ffy = math.nan

    def clock_restarted(self, t_s: float, first: bool) -> None:
        """The sensor clock (re)started at ``t_s`` (s): the commands planned on the old host
        -> sensor mapping are void (the servo model itself lives on sensor time and stays);
        on the ``first`` frame ever the model starts at ``t_s``."""
        self.servo.clear_plan()
        if first:
            self.servo.t = t_s

    def advance(self, t1: float) -> tuple[float, float]:
        """Move the servo model to sensor time ``t1``; the mean angles over the step (rad), or
        the present angles when ``t1`` is not after the model's time."""
        s = self.servo
        if not t1 > s.t:
            return s.px, s.py
        m = s.advance(t1)
        # refresh, inlined (per-tick path)
        self.ox, self.oxd, self.oy, self.oyd = self.rolling.offsets(s.px, s.py, s.cx, s.cy)
        return m

    def catch_up(self, t: float) -> None:
        """Bring the servo model to sensor time ``t`` if it is behind."""
        if self.servo.t < t:
            self.advance(t)

    def accel(self, t0: float, t1: float, xi_x: float, xi_vx: float, xi_y: float,
              xi_vy: float) -> tuple[float, float]:
        """``(u_x, u_y)`` (m/s^2) over ``[t0, t1]`` (sensor s) from the rolling-centre state
        at ``t0`` (m, m/s); moves the servo model to ``t1``."""
        s = self.servo
        if s.t < t0:
            self.advance(t0)
        # friction acts on the velocity relative to the plate, x' = xi' - r theta'
        vx = xi_vx - self.oxd
        vy = xi_vy - self.oyd
        if vx == self._fvx and vy == self._fvy:
            fx, fy = self._ffx, self._ffy           # the predictor's, at this very velocity
        else:
            fx, fy = friction_phi_2d(vx, vy, self.model)
        cx = cy = 0.0
        plate = self.plate
        if plate is not None:
            cx, cy = plate.accel(t0, s.px, s.py, xi_x - self.ox, xi_y - self.oy)
        # mx, my = self.advance(t1), inlined (per tick): the mean angles over the step
        if t1 > s.t:
            mx, my = s.advance(t1)
            self.ox, self.oxd, self.oy, self.oyd = self.rolling.offsets(s.px, s.py, s.cx, s.cy)
        else:
            mx, my = s.px, s.py
        # u = forward_model(mean angle, x') + plate_rate_accel: the acceleration of xi the
        # model expects (m/s^2)
        ainv = self._ainv
        return (mx - fx) * ainv + cx, (my - fy) * ainv + cy
