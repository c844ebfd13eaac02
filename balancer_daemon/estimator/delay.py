r"""The dead time the config does not know, learnt online from the filter's innovations.

The estimator schedules each command ``actuator_delay_s`` after it is issued and predicts
the ball across that horizon (:mod:`.predictor`); the loop reads the reference that far
ahead.  On a rig whose servo really starts moving ``d`` later, the model's acceleration is
early:

    u_true(t) = u(t - d) ~ u(t) - d u'(t)

so every innovation carries ``-d`` times the filter's response to ``u'``.  This observer is
a recursive prediction-error estimate of ``d`` (one scalar shared by both axes; the
parameter a Gauss-Newton step on the innovations' squares moves).  Per axis it propagates
the sensitivity of the filter's state to ``d``, ``s = d x_hat / d d = [s_p, s_v]``, through
the same filter:

    predict:  s_v += dt g,   s_p += s_v dt + g dt^2 / 2,   g = d u / d d = -u'
              u' dt ~ (phi_k - phi_k-1) / alpha      (the modelled servo angle, rad)
    update:   s = (I - K H) s                         (the gain the update used)

and, with the innovation ``e = z - x_prior`` (variance ``S``) and the regressor ``psi =
s_p`` (the predicted position's sensitivity), a recursive least squares with forgetting:

    k = P psi / (lambda S + psi^2 P),   d += k e,   P = (P - k psi P) / lambda

``P`` is capped (an unexcited ball -- at rest on target -- would otherwise let it grow
without bound and the first move would be learnt at once), each update's step is bounded,
an innovation beyond :data:`CLIP_SIGMA` counts only up to it (a kick is not a delay), and
``d`` stays within ``[-actuator delay, max_s]``.  The model runs on the delay believed so
far (the estimate is the belief's correction), so the step is always about the residual.
A ball at rest carries no information (``psi ~ 0``): the belief stays where it is.  The
dead time is a property of the rig, not of the ball: it survives a ball loss.
"""

from __future__ import annotations

import math

__all__ = ["DeadTimeObserver", "FORGET_S", "P_MAX_S2", "STEP_MAX_S", "CLIP_SIGMA",
           "MOVING_M_S", "APPLY_ON_S", "APPLY_OFF_S"]

#: Memory of the least squares: information older than this (s) is forgotten.
FORGET_S = 2.0
#: Cap on the variance of the estimate, s^2: how fast a fresh excitation may move it.
P_MAX_S2 = 0.08 ** 2
#: Largest change of the belief in one update, s.
STEP_MAX_S = 0.002
#: An innovation counts up to this many standard deviations.
CLIP_SIGMA = 3.0
#: The estimate is applied (the model runs on it) once it is beyond this (s) ...
APPLY_ON_S = 0.02
#: ... and no longer once it is back within this (s): a rig that matches its config keeps
#: the config's delay exactly, the estimate's noise is not in the loop.
APPLY_OFF_S = 0.01
#: An axis learns only while its ball moves faster than this (m/s): the reading of a ball
#: at rest is off its cell's centre by the same amount frame after frame, not noise.
MOVING_M_S = 0.02


class DeadTimeObserver:
    """A scalar estimate ``d`` (s) of the dead time beyond the believed one.

    Parameters
    ----------
    max_s : float
        Upper bound on ``d``, s.
    min_s : float
        Lower bound on ``d`` (at most the believed actuator delay, negated), s.
    period_s : float
        Time between two updates (the scan period), s; sets the forgetting factor.
    alpha : float
        The rig's ``alpha`` (rad per m/s^2): servo angle per ball acceleration.
    noise_var_m2 : float
        The variance of a reading about the ball's position (m^2): quantisation and noise.
    forget_s, p_max_s2, step_max_s, clip_sigma, moving_m_s, apply_on_s, apply_off_s : float
        See the module constants.

    Attributes
    ----------
    d : float
        The estimate, s (0 at the start: the config is believed).
    applied : float
        The part of it the model runs on, s.
    P : float
        Its variance, s^2.
    updates : int
        Measurement updates learnt from.
    """

    __slots__ = ("max_s", "min_s", "lam", "p_max", "step_max", "clip", "_ainv", "d", "P",
                 "updates", "var", "moving", "on_s", "off_s", "applied", "engaged", "_spx", "_svx", "_spy", "_svy", "_phx", "_phy")

    def __init__(self, max_s: float, min_s: float, period_s: float, alpha: float,
                 noise_var_m2: float, forget_s: float = FORGET_S, p_max_s2: float = P_MAX_S2,
                 step_max_s: float = STEP_MAX_S, clip_sigma: float = CLIP_SIGMA,
                 moving_m_s: float = MOVING_M_S, apply_on_s: float = APPLY_ON_S,
                 apply_off_s: float = APPLY_OFF_S):
        self.max_s = float(max_s)
        self.min_s = min(0.0, float(min_s))
        # lambda = 1 - period / memory
        self.lam = 1.0 - float(period_s) / float(forget_s) if forget_s > 0.0 else 1.0
        self.p_max = float(p_max_s2)
        self.step_max = float(step_max_s)
        self.clip = float(clip_sigma)
        self.moving = float(moving_m_s)
        self.on_s = float(apply_on_s)
        self.off_s = float(apply_off_s)
        self.applied = 0.0
        self.engaged = False
        self._ainv = 1.0 / float(alpha)
        self.var = float(noise_var_m2)
        self.d = 0.0
        self.P = self.p_max
        self.updates = 0
        self._phx = self._phy = None
        self.restart()

    @classmethod
    def from_config(cls, cfg, alpha: float, actuator_delay_s: float, noise_var_m2: float
                    ) -> "DeadTimeObserver | None":
        """From ``estimator.dead_time_adapt`` (None when off), ``estimator.dead_time_adapt_max_s``
        and the scan rate; the belief may shrink to no delay at all (``actuator_delay_s``, s)."""
        est = cfg.estimator
        if not getattr(est, "dead_time_adapt", False):
            return None
        return cls(est.dead_time_adapt_max_s, -actuator_delay_s, 1.0 / cfg.sensor.scan_rate_hz,
                   alpha, noise_var_m2)

    def restart(self) -> None:
        """The filter started afresh (its state is no longer a response to past angles)."""
        self._spx = self._svx = self._spy = self._svy = 0.0

    def predicted(self, dt: float, phi_x: float, phi_y: float) -> None:
        """The filter predicted across ``dt`` (s); ``phi_x, phi_y``: the modelled servo angle
        at its end (rad)."""
        px, py = self._phx, self._phy
        self._phx, self._phy = phi_x, phi_y
        if px is None:
            return
        ainv = self._ainv
        # g dt = -u' dt = -(phi_k - phi_k-1) / alpha  (m/s^2 per s of delay, times dt)
        gx = (px - phi_x) * ainv
        gy = (py - phi_y) * ainv
        # s_p += s_v dt + g dt^2 / 2,  s_v += g dt
        self._spx += (self._svx + 0.5 * gx) * dt
        self._svx += gx
        self._spy += (self._svy + 0.5 * gy) * dt
        self._svy += gy

    def updated(self, kx, ky, ex: float, ey: float, x_updated: bool, y_updated: bool,
                learn: bool) -> None:
        """A frame's measurement update: ``ex, ey`` the readings less the predicted positions
        (m); an axis that was updated moves its sensitivity with the gain it used (``kx.K0``,
        ``kx.K1``).  With ``learn``, ``d`` learns from ``ex, ey`` first."""
        spx, spy = self._spx, self._spy
        if learn:
            mv = self.moving
            if not -mv < kx.vel < mv:
                self._learn(spx, ex)
            if not -mv < ky.vel < mv:
                self._learn(spy, ey)
        if x_updated:
            # s = (I - K H) s
            self._spx = spx - kx.K0 * spx
            self._svx -= kx.K1 * spx
        if y_updated:
            self._spy = spy - ky.K0 * spy
            self._svy -= ky.K1 * spy

    def _learn(self, psi: float, e: float) -> None:
        if not (psi - psi == 0.0 and e - e == 0.0):
            return
        S = self.var
        # a large innovation counts up to clip sigma (a kick, an outlier)
        lim = self.clip * math.sqrt(S)
        e = lim if e > lim else (-lim if e < -lim else e)
        P, lam = self.P, self.lam
        # k = P psi / (lambda S + psi^2 P)
        k = P * psi / (lam * S + psi * psi * P)
        # the model runs on the applied belief A: e ~ psi (d - A), so the innovation the
        # estimate expects is psi (d_hat - A)
        step = k * (e - psi * (self.d - self.applied))
        sm = self.step_max
        step = sm if step > sm else (-sm if step < -sm else step)
        d = self.d + step
        self.d = self.max_s if d > self.max_s else (self.min_s if d < self.min_s else d)
        # P = (P - k psi P) / lambda, capped
        P = (P - k * psi * P) / lam
        self.P = self.p_max if P > self.p_max else P
        self.updates += 1
        self._apply()

    def _apply(self) -> None:
        """Move the applied belief: on once the estimate is beyond ``apply_on_s``, back to 0
        below ``apply_off_s``, by at most ``step_max_s`` an update."""
        d, a = self.d, self.applied
        if a == 0.0 and not -self.on_s < d < self.on_s:
            self.engaged = True
        elif -self.off_s < d < self.off_s:
            self.engaged = False
        target = d if self.engaged else 0.0
        sm = self.step_max
        step = target - a
        step = sm if step > sm else (-sm if step < -sm else step)
        self.applied = a + step
