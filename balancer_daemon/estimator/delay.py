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
only to keep it out of ``d``; :mod:`.bias` is what cancels it).  A rolling resistance the
model misses is an acceleration against the motion: during a planned move (accelerate,
brake) it is a step where the delay's signature is a pulse at each change of the angle, but
left out it is read as a delay (tens of ms).  So both axes also share a regressor ``rho``
(the same sensitivity with ``g = -sgn(v)``, saturating at the speed gate) and its
coefficient ``c``.  (For a steady sine the two are nearly collinear: there neither is
identifiable, and the priors decide.)  With ``theta = [d, b_x, b_y, c]``, per axis the
regressor ``h = [psi, phi, rho]`` (in that axis' columns):

    k = P h / (lambda S + h' P h),   theta += k (e - h' theta),   P = (P - k h' P) / lambda

``P`` is capped (an unexcited ball -- at rest on target -- would otherwise let it grow
without bound and the first move would be learnt at once), each update's step is bounded,
an innovation beyond :data:`CLIP_SIGMA` counts only up to it (a kick is not a delay), and
``d`` stays within ``[-actuator delay, max_s]``.  The estimate is applied only once it is
beyond :data:`APPLY_ON_S` and :data:`ENGAGE_SIGMA` of its standard deviations: the first
innovations of a catch or of a move correlate with everything (a level offset the nuisance
has not learnt yet moves ``d`` by tens of ms, with a variance that says so).  The model runs on the delay believed so
far (the estimate is the belief's correction), so the step is always about the residual.
A ball at rest carries no information (``psi ~ 0``): the belief stays where it is.  The
dead time is a property of the rig, not of the ball: it survives a ball loss.
"""

from __future__ import annotations

import math

__all__ = ["DeadTimeObserver", "FORGET_S", "P_MAX_S2", "STEP_MAX_S", "CLIP_SIGMA",
           "MOVING_M_S", "APPLY_ON_S", "APPLY_OFF_S", "BIAS_STD_M_S2", "WARMUP_S",
           "ENGAGE_SIGMA", "FRICTION_STD_M_S2",
           "ENGAGE_DWELL_S"]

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
#: ... and beyond this many of its standard deviations (a catch that is mostly a level
#: offset moves ``d`` too, but leaves it uncertain: it must not be applied on that).
ENGAGE_SIGMA = 1.0
#: ... for this long (s) of learning in a row: the first ~0.1 s of a planned move teaches a
#: transient (the servo's PWM frame phase is a delay of 0-20 ms the model does not know).
ENGAGE_DWELL_S = 0.1
#: ... and no longer once it is back within this (s): a rig that matches its config keeps
#: the config's delay exactly, the estimate's noise is not in the loop.
APPLY_OFF_S = 0.01
#: Prior (and largest) standard deviation of the nuisance acceleration per axis, m/s^2.
BIAS_STD_M_S2 = 0.03
#: Prior (and largest) standard deviation of a rolling resistance beyond the model's, m/s^2
#: (an acceleration against the motion, one for both axes: during a move it looks like a
#: delay).
FRICTION_STD_M_S2 = 0.05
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
    bias_std_m_s2, warmup_s, engage_sigma, friction_std_m_s2, engage_dwell_s : float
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
    c : float
        The rolling resistance beyond the model's, both axes, m/s^2.
    updates : int
        Innovations learnt from.
    """

    __slots__ = ("max_s", "min_s", "lam", "p_max", "b_max", "step_max", "clip", "moving", "on_s",
                 "off_s", "applied", "engaged", "_ainv", "var", "d", "bx", "by", "c", "_P", "updates",
                 "_phx", "_phy", "_sx", "_sy", "warmup_updates", "_wait", "engage_z2", "c_max", "dwell", "_beyond")

    def __init__(self, max_s: float, min_s: float, period_s: float, alpha: float,
                 noise_var_m2: float, forget_s: float = FORGET_S, p_max_s2: float = P_MAX_S2,
                 step_max_s: float = STEP_MAX_S, clip_sigma: float = CLIP_SIGMA,
                 moving_m_s: float = MOVING_M_S, apply_on_s: float = APPLY_ON_S,
                 apply_off_s: float = APPLY_OFF_S, bias_std_m_s2: float = BIAS_STD_M_S2,
                 warmup_s: float = WARMUP_S, engage_sigma: float = ENGAGE_SIGMA,
                 friction_std_m_s2: float = FRICTION_STD_M_S2,
                 engage_dwell_s: float = ENGAGE_DWELL_S):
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
        self.engage_z2 = float(engage_sigma) ** 2
        self.dwell = int(round(float(engage_dwell_s) / float(period_s))) if period_s > 0 else 0
        self._beyond = 0
        self.applied = 0.0
        self.engaged = False
        self._ainv = 1.0 / float(alpha)
        self.var = float(noise_var_m2)
        self.c_max = float(friction_std_m_s2) ** 2
        self.d = self.bx = self.by = self.c = 0.0
        # P over theta = [d, b_x, b_y, c] (4 x 4, diagonal at the start)
        self._P = [[self.p_max, 0.0, 0.0, 0.0], [0.0, self.b_max, 0.0, 0.0],
                   [0.0, 0.0, self.b_max, 0.0], [0.0, 0.0, 0.0, self.c_max]]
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
        return self._P[0][0]

    def restart(self) -> None:
        """The filter started afresh (its state is no longer a response to past angles)."""
        # per axis [s_p, s_v] for the delay, [f_p, f_v] for a constant acceleration,
        # [r_p, r_v] for a rolling resistance
        self._sx = [0.0] * 6
        self._sy = [0.0] * 6
        self._wait = self.warmup_updates

    def predicted(self, dt: float, phi_x: float, phi_y: float, vx: float = 0.0,
                  vy: float = 0.0) -> None:
        """The filter predicted across ``dt`` (s); ``phi_x, phi_y``: the modelled servo angle
        at its end (rad); ``vx, vy`` the predicted velocities (m/s)."""
        px, py = self._phx, self._phy
        self._phx, self._phy = phi_x, phi_y
        if px is None:
            return
        ainv = self._ainv
        hh = 0.5 * dt * dt
        # g dt = -u' dt = -(phi_k - phi_k-1) / alpha  (m/s^2 per s of delay, times dt)
        m = self.moving
        for s, g, v in ((self._sx, (px - phi_x) * ainv, vx), (self._sy, (py - phi_y) * ainv, vy)):
            # s_p += s_v dt + g dt^2 / 2,  s_v += g dt;  the same with g = 1 for f and
            # g = -sgn(v) (saturating at the speed gate) for r
            s[0] += (s[1] + 0.5 * g) * dt
            s[1] += g
            s[2] += s[3] * dt + hh
            s[3] += dt
            gr = -v / m if -m < v < m else (-1.0 if v > 0.0 else 1.0)
            s[4] += s[5] * dt + gr * hh
            s[5] += gr * dt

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
                sp, fp, rp = s[0], s[2], s[4]
                s[0] = sp - k0 * sp
                s[1] -= k1 * sp
                s[2] = fp - k0 * fp
                s[3] -= k1 * fp
                s[4] = rp - k0 * rp
                s[5] -= k1 * rp

    def _learn(self, sens: list, e: float, j: int) -> None:
        """One innovation ``e`` (m) of the axis whose bias is ``theta[j]``."""
        psi, phi, rho = sens[0], sens[2], sens[4]
        if not (psi - psi == 0.0 and phi - phi == 0.0 and rho - rho == 0.0 and e - e == 0.0):
            return
        S = self.var
        # a large innovation counts up to clip sigma (a kick, an outlier)
        lim = self.clip * math.sqrt(S)
        e = lim if e > lim else (-lim if e < -lim else e)
        P = self._P
        # g = P h with h = psi e_0 + phi e_j + rho e_3
        g = [row[0] * psi + row[j] * phi + row[3] * rho for row in P]
        s = self.lam * S + psi * g[0] + phi * g[j] + rho * g[3]
        # the model runs on the applied belief A: e ~ psi (d - A) + phi b + rho c
        r = e - psi * (self.d - self.applied) - phi * (self.bx if j == 1 else self.by) \
            - rho * self.c
        si = 1.0 / s
        k = [gi * si for gi in g]
        step = k[0] * r
        sm = self.step_max
        step = sm if step > sm else (-sm if step < -sm else step)
        d = self.d + step
        self.d = self.max_s if d > self.max_s else (self.min_s if d < self.min_s else d)
        self.bx += k[1] * r
        self.by += k[2] * r
        self.c += k[3] * r
        # P = (P - k g') / lambda
        il = 1.0 / self.lam
        for a in range(4):
            row, ka = P[a], k[a]
            for b in range(4):
                row[b] = (row[b] - ka * g[b]) * il
        # capped: an unexcited parameter's variance does not grow without bound
        for a, cap in ((0, self.p_max), (1, self.b_max), (2, self.b_max), (3, self.c_max)):
            if P[a][a] > cap:
                f = math.sqrt(cap / P[a][a])
                for b in range(4):
                    P[a][b] *= f
                    P[b][a] *= f
        self.updates += 1
        self._apply()

    def _apply(self) -> None:
        """Move the applied belief: on once the estimate is beyond ``apply_on_s``, back to 0
        below ``apply_off_s``, by at most ``step_max_s`` an update."""
        d, a = self.d, self.applied
        # on: |d| > on_s and d^2 > z^2 P_dd, for dwell updates in a row
        if a == 0.0 and not self.engaged:
            if not -self.on_s < d < self.on_s and d * d > self.engage_z2 * self._P[0][0]:
                self._beyond += 1
                self.engaged = self._beyond > self.dwell
            else:
                self._beyond = 0
        elif -self.off_s < d < self.off_s:
            self.engaged = False
            self._beyond = 0
        target = d if self.engaged else 0.0
        sm = self.step_max
        step = target - a
        step = sm if step > sm else (-sm if step < -sm else step)
        self.applied = a + step
