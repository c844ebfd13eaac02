r"""A slow acceleration bias: what the model keeps getting wrong in the same direction.

A plate that is not level where the config says (``servo.zero_offset_rad`` off), rolling
resistance larger than configured, a ball that is not quite round: each adds a nearly
constant acceleration ``a`` the forward model does not predict.  The Kalman filter then
corrects the velocity by ``a dt`` per update on average, and both its estimate and the
controller's equilibrium sit off target until the integral (slowly) makes up for it.

This observer integrates those corrections into a per-axis bias ``b`` (m/s^2):

    b_k+1 = clip(b_k + dv_k / tau, +-limit)        dv_k = x'_post - x'_prior of update k

With ``dv = (a - b) dt`` on average, ``b`` follows ``a`` with the time constant ``tau``
(``b' = (a - b) / tau``).  The estimator adds ``b`` to its process model (``u``) and to the
dead-time prediction; the controller cancels it in its feedforward, so the ball goes back on
target without stiffer gains.  ``tau`` must stay slow against the loop: a bias that follows
fast corrections (a kick, quantisation steps) turns the hold into a limit cycle.

An axis learns only while its ball has been still for a while (:data:`STILL_SPEED_M_S`,
:data:`STILL_FOR_S`), and the estimator calls :meth:`learn` only once the ball is acquired
(the first velocity corrections are the ball's unknown speed, not a bias).  The bias is a property of the rig, not of the ball: it survives a ball loss.
"""

from __future__ import annotations

__all__ = ["AccelBias", "STILL_SPEED_M_S", "STILL_FOR_S"]

#: An axis learns only while its ball has been slower than this (m/s) ...
STILL_SPEED_M_S = 0.02
#: ... for this long (s): the corrections of a ball that oscillates (a dead time the config
#: does not know, a kick) are not a bias, and integrating them feeds the oscillation.
STILL_FOR_S = 0.25


class AccelBias:
    """Per-axis slow acceleration bias (m/s^2) from the filter's velocity corrections.

    Parameters
    ----------
    time_constant_s : float
        ``tau``, s; 0 switches the observer off (the bias stays 0).
    limit_m_s2 : float
        Clamp on each axis' bias, m/s^2.
    period_s : float
        Time between two updates (the scan period), s.
    still_speed_m_s, still_for_s : float
        An axis learns only while its speed has stayed below ``still_speed_m_s`` for
        ``still_for_s``.

    Attributes
    ----------
    x, y : float
        The bias per axis, m/s^2 (added to the model's acceleration of the ball).
    """

    __slots__ = ("tau_s", "limit", "_gain", "still_speed", "still_updates", "x", "y", "_nx",
                 "_ny")

    def __init__(self, time_constant_s: float, limit_m_s2: float, period_s: float = 0.005,
                 still_speed_m_s: float = STILL_SPEED_M_S, still_for_s: float = STILL_FOR_S):
        self.tau_s = float(time_constant_s)
        self.limit = float(limit_m_s2)
        self._gain = 1.0 / self.tau_s if self.tau_s > 0.0 else 0.0
        self.still_speed = float(still_speed_m_s)
        self.still_updates = int(round(still_for_s / period_s)) if period_s > 0.0 else 0
        self.x = self.y = 0.0
        self._nx = self._ny = 0

    @classmethod
    def from_config(cls, cfg) -> "AccelBias":
        """From ``estimator.bias_time_constant_s``, ``estimator.bias_limit_m_s2`` and the
        scan rate."""
        est = cfg.estimator
        return cls(getattr(est, "bias_time_constant_s", 0.0), getattr(est, "bias_limit_m_s2", 0.0),
                   1.0 / cfg.sensor.scan_rate_hz)

    @property
    def enabled(self) -> bool:
        """The observer learns at all (``tau > 0``)."""
        return self._gain > 0.0

    def reset(self) -> None:
        """Forget the bias (a new rig) and how long the ball has been still."""
        self.x = self.y = 0.0
        self._nx = self._ny = 0

    def learn(self, dvx: float, dvy: float, vx: float, vy: float) -> None:
        """One update: the velocity corrections ``x'_post - x'_prior`` and the velocities
        after it (m/s) per axis."""
        g, lim = self._gain, self.limit
        if g == 0.0:
            return
        sp = self.still_speed
        # count the updates each axis has been still; learn only after still_updates
        self._nx = self._nx + 1 if -sp < vx < sp else 0
        self._ny = self._ny + 1 if -sp < vy < sp else 0
        n = self.still_updates
        if self._nx < n:
            dvx = 0.0
        if self._ny < n:
            dvy = 0.0
        # b += dv / tau, clipped to +-limit
        bx = self.x + dvx * g
        by = self.y + dvy * g
        if not (bx - bx == 0.0 and by - by == 0.0):      # a non-finite correction: ignored
            return
        self.x = lim if bx > lim else (-lim if bx < -lim else bx)
        self.y = lim if by > lim else (-lim if by < -lim else by)
