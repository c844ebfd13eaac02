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
fast corrections (quantisation steps, an oscillation) turns the hold into a limit cycle.

Only the corrections of a *still* ball count: an axis learns once its speed has stayed
below :data:`STILL_SPEED_M_S` for :data:`STILL_FOR_S` (the corrections of a ball that
oscillates -- a dead time the config does not know -- are not a bias), and each correction
waits :data:`CONFIRM_S` before it counts, dropped if the ball starts moving meanwhile: the
first correction after a kick comes while the ball still looks still, and a kick is an
impulse, not a bias.  The estimator calls :meth:`AccelBias.learn` only once the ball is
acquired.  The bias is a property of the rig, not of the ball: it survives a ball loss.
"""

from __future__ import annotations

from collections import deque

__all__ = ["AccelBias", "STILL_SPEED_M_S", "STILL_FOR_S", "CONFIRM_S"]

#: An axis learns only while its ball has been slower than this (m/s) ...
STILL_SPEED_M_S = 0.02
#: ... for this long (s) ...
STILL_FOR_S = 0.25
#: ... and a correction counts only if the ball is still this long after it (s).
CONFIRM_S = 0.1


class _AxisLearner:
    """One axis: stillness count and the corrections waiting for confirmation (the settings
    of its :class:`AccelBias` copied in: :meth:`learn` is per update and axis)."""

    __slots__ = ("still", "wait", "n_confirm", "still_speed", "_neg_speed", "still_updates",
                 "gain", "limit")

    def __init__(self, n_confirm: int, still_speed: float = STILL_SPEED_M_S,
                 still_updates: int = 0, gain: float = 0.0, limit: float = 0.0):
        self.still_speed, self.still_updates = still_speed, still_updates
        self._neg_speed = -still_speed
        self.gain, self.limit = gain, limit
        self.still = 0
        self.n_confirm = n_confirm
        # the corrections waiting, oldest first (full: the next one in pushes out the one
        # made n_confirm updates ago)
        self.wait: deque = deque(maxlen=n_confirm)

    def forget_pending(self) -> None:
        self.still = 0
        self.wait.clear()

    def learn(self, dv: float, v: float, b: float) -> float:
        """One update: the velocity correction ``x'_post - x'_prior`` and the velocity after
        it (m/s), the bias so far (m/s^2); returns the bias after it."""
        if not (self._neg_speed < v < self.still_speed and dv - dv == 0.0):
            self.forget_pending()               # moving (or non-finite): start again
            return b
        still = self.still
        if still <= self.still_updates:         # not still long enough yet: count on
            self.still = still = still + 1      # (beyond, the count has done its job)
            if still <= self.still_updates:
                return b
        # queue dv; the correction that has now waited long enough (or 0) counts
        m = self.n_confirm
        if m == 0:
            old = dv
        else:
            w = self.wait
            old = w[0] if len(w) == m else 0.0
            w.append(dv)
        # b += dv / tau (the correction made confirm_updates ago), clipped to +-limit
        b = b + old * self.gain
        lim = self.limit
        return lim if b > lim else (-lim if b < -lim else b)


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
    still_speed_m_s, still_for_s, confirm_s : float
        An axis learns only while its speed has stayed below ``still_speed_m_s`` for
        ``still_for_s``; a correction counts ``confirm_s`` later if the ball stayed still.

    Attributes
    ----------
    x, y : float
        The bias per axis, m/s^2 (added to the model's acceleration of the ball).
    enabled : bool
        The observer learns at all (``tau > 0``); when not, ``x`` and ``y`` stay 0 and the
        per-tick readers skip them.
    still_updates, confirm_updates : int
        ``still_for_s`` and ``confirm_s`` in updates.
    """

    __slots__ = ("tau_s", "limit", "_gain", "enabled", "still_speed", "still_updates",
                 "confirm_updates", "_ax", "_ay", "x", "y")

    def __init__(self, time_constant_s: float, limit_m_s2: float, period_s: float = 0.005,
                 still_speed_m_s: float = STILL_SPEED_M_S, still_for_s: float = STILL_FOR_S,
                 confirm_s: float = CONFIRM_S):
        self.tau_s = float(time_constant_s)
        self.limit = float(limit_m_s2)
        self._gain = 1.0 / self.tau_s if self.tau_s > 0.0 else 0.0
        self.enabled = self._gain > 0.0
        self.still_speed = float(still_speed_m_s)
        per = float(period_s)
        self.still_updates = int(round(still_for_s / per)) if per > 0.0 else 0
        self.confirm_updates = int(round(confirm_s / per)) if per > 0.0 else 0
        self.reset()

    @classmethod
    def from_config(cls, cfg) -> "AccelBias":
        """From ``estimator.bias_time_constant_s``, ``estimator.bias_limit_m_s2`` and the
        scan rate."""
        est = cfg.estimator
        return cls(getattr(est, "bias_time_constant_s", 0.0), getattr(est, "bias_limit_m_s2", 0.0),
                   1.0 / cfg.sensor.scan_rate_hz)

    def reset(self) -> None:
        """Forget the bias (a new rig), how long the ball has been still, what is pending."""
        args = (self.confirm_updates, self.still_speed, self.still_updates, self._gain,
                self.limit)
        self._ax = _AxisLearner(*args)
        self._ay = _AxisLearner(*args)
        # plain attributes, not views of the learners: read several times per tick
        self.x = self.y = 0.0

    def learn(self, dvx: float, dvy: float, vx: float, vy: float) -> None:
        """One update: the velocity corrections ``x'_post - x'_prior`` and the velocities
        after it (m/s) per axis."""
        if self._gain == 0.0:
            return
        self.x = self._ax.learn(dvx, vx, self.x)
        self.y = self._ay.learn(dvy, vy, self.y)
