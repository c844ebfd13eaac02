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

and, with the innovation ``e = z - x_prior`` (the reading less the prediction, variance
``S`` of a reading) and the regressor ``psi = s_p`` (the predicted position's sensitivity), a
recursive least squares with forgetting.  An acceleration the model misses (a plate off
level) would otherwise be taken for a delay: each axis also has a constant-acceleration
regressor ``phi`` (the same sensitivity with ``g = 1``) and its own bias ``b`` (estimated
only to keep it out of ``d``; :mod:`.bias` is what cancels it).  With ``theta = [d, b_x,
b_y]``, per axis the regressor ``h = [psi, phi]`` (in that axis' columns):

    k = P h / (lambda S + h' P h),   theta += k (e - h' theta),   P = (P - k h' P) / lambda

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
           "MOVING_M_S", "APPLY_ON_S", "APPLY_OFF_S", "BIAS_STD_M_S2", "WARMUP_S"]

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
#: Prior (and largest) standard deviation of the nuisance acceleration per axis, m/s^2.
BIAS_STD_M_S2 = 0.03
#: Nothing is learnt for this long (s) after the filter (re)starts: its first velocity is a
#: guess, and the innovations while it converges correlate with everything.
WARMUP_S = 0.25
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
    forget_s, p_max_s2, step_max_s, clip_sigma, moving_m_s, apply_on_s, apply_off_s, \
    bias_std_m_s2, warmup_s : float
        See the module constants.

    Attributes
    ----------
    d : float
        The estimate, s (0 at the start: the config is believed).
    applied : float
        The part of it the model runs on, s.
    P : float
        The variance of ``d``, s^2.
    bx, by : float
        The nuisance acceleration per axis, m/s^2.
    updates : int
        Innovations learnt from.
    """

    __slots__ = ("max_s", "min_s", "lam", "p_max", "b_max", "step_max", "clip", "moving", "on_s",
                 "off_s", "applied", "engaged", "_ainv", "var", "d", "bx", "by", "_P", "updates",
                 "_phx", "_phy", "_sx", "_sy", "warmup_updates", "_wait")

    def __init__(self, max_s: float, min_s: float, period_s: float, alpha: float,
                 noise_var_m2: float, forget_s: float = FORGET_S, p_max_s2: float = P_MAX_S2,
                 step_max_s: float = STEP_MAX_S, clip_sigma: float = CLIP_SIGMA,
                 moving_m_s: float = MOVING_M_S, apply_on_s: float = APPLY_ON_S,
                 apply_off_s: float = APPLY_OFF_S, bias_std_m_s2: float = BIAS_STD_M_S2,
                 warmup_s: float = WARMUP_S):
        self.max_s = float(max_s)
        self.min_s = min(0.0, float(min_s))
        # lambda = 1 - period / memory
        self.lam = 1.0 - float(period_s) / float(forget_s) if forget_s > 0.0 else 1.0
        self.p_max = float(p_max_s2)
        self.b_max = float(bias_std_m_s2) ** 2
        self.step_max = float(step_max_s)
        self.clip = float(clip_sigma)
        self.moving = float(moving_m_s)
        self.on_s = float(apply_on_s)
        self.off_s = float(apply_off_s)
        self.applied = 0.0
        self.engaged = False
        self._ainv = 1.0 / float(alpha)
        self.var = float(noise_var_m2)
        self.d = self.bx = self.by = 0.0
        # P = [[p00, p01, p02], [., p11, p12], [., ., p22]] over theta = [d, b_x, b_y]
        self._P = [self.p_max, 0.0, 0.0, self.b_max, 0.0, self.b_max]
        self.updates = 0
        self._phx = self._phy = None
        self.warmup_updates = int(round(float(warmup_s) / float(period_s))) if period_s > 0 else 0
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

    @property
    def P(self) -> float:
        """The variance of ``d``, s^2."""
        return self._P[0]

    def restart(self) -> None:
        """The filter started afresh (its state is no longer a response to past angles)."""
        # per axis [s_p, s_v] for the delay, [f_p, f_v] for a constant acceleration
        self._sx = [0.0, 0.0, 0.0, 0.0]
        self._sy = [0.0, 0.0, 0.0, 0.0]
        self._wait = self.warmup_updates

    def predicted(self, dt: float, phi_x: float, phi_y: float) -> None:
        """The filter predicted across ``dt`` (s); ``phi_x, phi_y``: the modelled servo angle
        at its end (rad)."""
        px, py = self._phx, self._phy
        self._phx, self._phy = phi_x, phi_y
        if px is None:
            return
        ainv = self._ainv
        hh = 0.5 * dt * dt
        # g dt = -u' dt = -(phi_k - phi_k-1) / alpha  (m/s^2 per s of delay, times dt)
        for s, g in ((self._sx, (px - phi_x) * ainv), (self._sy, (py - phi_y) * ainv)):
            # s_p += s_v dt + g dt^2 / 2,  s_v += g dt;  the same with g = 1 for f
            s[0] += (s[1] + 0.5 * g) * dt
            s[1] += g
            s[2] += s[3] * dt + hh
            s[3] += dt

    def updated(self, kx, ky, ex: float, ey: float, x_updated: bool, y_updated: bool,
                learn: bool) -> None:
        """A frame's measurement update: ``ex, ey`` the readings less the predicted positions
        (m); an axis that was updated moves its sensitivities with the gain it used
        (``kx.K0``, ``kx.K1``).  With ``learn``, ``d`` learns from ``ex, ey`` first."""
        if self._wait > 0:
            self._wait -= 1
            learn = False
        if learn:
            mv = self.moving
            if not -mv < kx.vel < mv:
                self._learn(self._sx, ex, 1)
            if not -mv < ky.vel < mv:
                self._learn(self._sy, ey, 2)
        for s, kf, up in ((self._sx, kx, x_updated), (self._sy, ky, y_updated)):
            if up:
                # s = (I - K H) s
                k0, k1 = kf.K0, kf.K1
                sp, fp = s[0], s[2]
                s[0] = sp - k0 * sp
                s[1] -= k1 * sp
                s[2] = fp - k0 * fp
                s[3] -= k1 * fp

    def _learn(self, sens: list, e: float, j: int) -> None:
        """One innovation ``e`` (m) of the axis whose bias is ``theta[j]``."""
        psi, phi = sens[0], sens[2]
        if not (psi - psi == 0.0 and phi - phi == 0.0 and e - e == 0.0):
            return
        S = self.var
        # a large innovation counts up to clip sigma (a kick, an outlier)
        lim = self.clip * math.sqrt(S)
        e = lim if e > lim else (-lim if e < -lim else e)
        P = self._P
        p00, p01, p02, p11, p12, p22 = P
        b = self.bx if j == 1 else self.by
        # Ph = P h with h = psi e_0 + phi e_j
        if j == 1:
            g0, g1, g2 = p00 * psi + p01 * phi, p01 * psi + p11 * phi, p02 * psi + p12 * phi
            s = self.lam * S + psi * g0 + phi * g1
        else:
            g0, g1, g2 = p00 * psi + p02 * phi, p01 * psi + p12 * phi, p02 * psi + p22 * phi
            s = self.lam * S + psi * g0 + phi * g2
        # the model runs on the applied belief A: e ~ psi (d - A) + phi b
        r = e - psi * (self.d - self.applied) - phi * b
        si = 1.0 / s
        k0, k1, k2 = g0 * si, g1 * si, g2 * si
        step = k0 * r
        sm = self.step_max
        step = sm if step > sm else (-sm if step < -sm else step)
        d = self.d + step
        self.d = self.max_s if d > self.max_s else (self.min_s if d < self.min_s else d)
        self.bx += k1 * r
        self.by += k2 * r
        # P = (P - k (P h)') / lambda
        il = 1.0 / self.lam
        p00 = (p00 - k0 * g0) * il
        p01 = (p01 - k0 * g1) * il
        p02 = (p02 - k0 * g2) * il
        p11 = (p11 - k1 * g1) * il
        p12 = (p12 - k1 * g2) * il
        p22 = (p22 - k2 * g2) * il
        # capped: an unexcited parameter's variance does not grow without bound
        if p00 > self.p_max:
            c = math.sqrt(self.p_max / p00)
            p00, p01, p02 = self.p_max, p01 * c, p02 * c
        bm = self.b_max
        if p11 > bm:
            c = math.sqrt(bm / p11)
            p11, p01, p12 = bm, p01 * c, p12 * c
        if p22 > bm:
            c = math.sqrt(bm / p22)
            p22, p02, p12 = bm, p02 * c, p12 * c
        P[:] = (p00, p01, p02, p11, p12, p22)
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
