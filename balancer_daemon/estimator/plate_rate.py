r"""The plate's rotation in the process model: the turning plate flings the ball from its hinge.

:func:`balancer_daemon.model.plate_rate_accel` gives the ball's acceleration from the plate's
rotation *rate* (the centrifugal terms the still-plate forward model leaves out).  The
estimator knows the servo angle in effect (:class:`~.servo_model.ServoCommandModel`), not its
rate: the rate is the secant of the recent angles over :data:`PLATE_RATE_WINDOW_S`, so the
200 Hz command jitter, which the 50 Hz PWM never passes on to the plate, adds no spurious
``theta'^2`` (docs/MOTION.md).

Units: m, m/s^2, rad, s.
"""

from __future__ import annotations

from collections import deque

from ..model import RigParams, plate_rate_accel

__all__ = ["PlateRateModel", "PLATE_RATE_WINDOW_S"]

#: The servo-angle model's rate is its secant over this window, s.
PLATE_RATE_WINDOW_S = 0.010


class PlateRateModel:
    """``model.plate_rate_accel`` at the servo model's recent angles.

    Parameters
    ----------
    params : RigParams
        The rig (hinge geometry, linkage).
    window_s : float
        Secant window of the angle's rate, s.
    """

    __slots__ = ("params", "window_s", "_hist")

    def __init__(self, params: RigParams, window_s: float = PLATE_RATE_WINDOW_S):
        if not window_s >= 0.0:
            raise ValueError(f"plate-rate window {window_s!r} s: must be >= 0")
        self.params = params
        self.window_s = float(window_s)
        self._hist: deque = deque()          # (t_sensor_s, phi_x, phi_y)

    def reset(self) -> None:
        """Forget the angle history (link down, firmware reset)."""
        self._hist.clear()

    def accel(self, t: float, px: float, py: float, x: float, y: float) -> tuple[float, float]:
        """The fling ``(a_x, a_y)`` (m/s^2) on the ball at ``(x, y)`` (m) with the servo angles
        ``px, py`` (rad) in effect at sensor time ``t`` (s), which joins the history."""
        hist = self._hist
        hist.append((t, px, py))
        edge = t - self.window_s - 1e-9
        # (the newest entry, just appended, is never older than the edge, window_s >= 0:
        # the loop stops at it at the latest, no len() check needed)
        t0, qx, qy = hist[0]
        while t0 < edge:
            hist.popleft()
            t0, qx, qy = hist[0]
        span = t - t0
        if not span > 0.0:
            return 0.0, 0.0
        return plate_rate_accel(x, y, px, py, (px - qx) / span, (py - qy) / span, self.params)
