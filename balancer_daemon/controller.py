r"""PID on ball acceleration with inverse-model feedforward, and the output limits.

Per axis, the controller asks for a ball *acceleration* (m/s^2):

    P  = kp (b r - x)                 kp in 1/s^2, b = setpoint weight
    I  = ki * integral(r - x) dt      ki in 1/s^3, kept as the term's value (m/s^2)
    D  = kd (r' - x')                 kd in 1/s, x' = the estimator's velocity (no
                                      differentiated noise); r' is analytic
    FF = r'' + friction_phi(x') / alpha          (when feedforward is on; friction along the
                                                 2-D velocity, see model.friction_phi_2d)

and the simplified inverse model turns it into a servo angle:

    phi = alpha (P + I + D + FF) = inverse_model(P + I + D + r'', x')

so the gains mean the same thing on any rig (``alpha`` is the rig's rad per m/s^2) and a
well-modelled rig tracks ``r`` through ``FF`` alone, feedback only correcting the rest.
``x, x'`` are the estimator's prediction for the moment the command takes effect.

Limits, always: ``|phi| <= limits.phi_max`` and ``|phi - phi_previous| <= limits.phidot_max *
dt`` (``dt`` capped at two control periods, so a stalled host cannot earn a big jump).  A
non-finite value anywhere (state, reference, gains) gives the slew-limited move toward the
level pose, never a NaN.

Anti-windup: the integral does not integrate while the output saturates (angle or slew) in
the direction the integration would push it (it may still unwind), and the term itself is
clamped to ``+-integral_limit_m_s2``.

Bumpless: changing ``kp``, ``kd`` or the setpoint weight moves the difference of the P and D
terms (at the last inputs) into the integral, so the output does not jump; switching the
feedforward off or on does the same with the FF term.  Entering closed loop (BALANCING) is
bumpless through the slew limit: the output starts from the last command, the integral
from zero (pre-loading it to cancel a large P term would hold the ball off target).

Plain floats throughout (per-tick path).
"""

from __future__ import annotations

import math

from .model import InverseModel, RigParams, friction_phi_2d

__all__ = ["AxisPID", "Controller", "INTEGRAL_ZONE_M", "weight_time_constant"]

#: The integral only integrates while ``|r - x|`` is within this distance, m (integral
#: separation): far from the target P and D do the work, and a kick or a step does not wind
#: up an integral that would later hold the ball off target.  Used when the config has no
#: ``controller.integral_zone_m``.
INTEGRAL_ZONE_M = 0.005


def _finite(v: float) -> bool:
    return v - v == 0.0


def _clip(phi: float, lo: float, hi: float) -> tuple[float, int]:
    """``(phi within [lo, hi], +1 / -1 / 0 as the upper / lower / no limit cut it)``."""
    if phi > hi:
        return hi, 1
    if phi < lo:
        return lo, -1
    return phi, 0


def weight_time_constant(kp: float, ki: float) -> float:
    """``T_w = kp / ki`` (s) of the setpoint-weight prefilter of :class:`AxisPID`
    (``1/sqrt(kp)`` if ``ki = 0``, 0 without gains)."""
    if ki > 0.0:
        return kp / ki
    return 1.0 / math.sqrt(kp) if kp > 0.0 else 0.0


class AxisPID:
    r"""One axis' PID terms and integral (all in m/s^2 of ball acceleration).

    The setpoint weight ``b`` is realised as its exact linear equivalent, the reference
    prefilter ``F(s) = (b kp s + ki) / (kp s + ki) = b + (1 - b) / (T_w s + 1)`` with
    ``T_w = kp / ki``: ``r_w = b r + (1 - b) lowpass(r)`` and both P and I act on
    ``r_w - x``.  For the linear loop this is the textbook ``P = kp (b r - x)``,
    ``I = ki int(r - x)``; unlike it, the ball still settles on target when the integral is
    clamped or outside its zone (the textbook form needs the integral to carry
    ``kp (1 - b) r``, which can be beyond the integral's clamp).

    Parameters
    ----------
    kp : float
        Proportional gain, 1/s^2 (m/s^2 per m).
    ki : float
        Integral gain, 1/s^3.
    kd : float
        Derivative gain, 1/s (m/s^2 per m/s).
    setpoint_weight : float
        ``b`` in [0, 1].
    integral_limit : float
        Clamp on the integral term, m/s^2.
    integral_zone : float
        The integral integrates while ``|r_w - x|`` is within this, m.
    settled_speed : float
        ... and, beyond the zone, while the reference is at rest (``r' = 0``) and the ball
        slower than this (m/s): a ball held off target by something the model misses (a
        plate off level) is still, far from a kick or a move.  0: only in the zone.

    Attributes
    ----------
    p, i, d, ff : float
        The terms of the last :meth:`step`, m/s^2 (``i`` is the integral).
    r_w : float
        The weighted reference of the last step, m.
    saturated : int
        +1 / -1 when the last output was cut by the upper / lower limit, else 0.
    """

    __slots__ = ("kp", "ki", "kd", "b", "integral_limit", "integral_zone", "settled_speed",
                 "p", "i", "d", "ff",
                 "saturated", "r_w", "_r_lp", "_fresh", "_r", "_rd", "_x", "_v")

    def __init__(self, kp: float, ki: float, kd: float, setpoint_weight: float = 1.0,
                 integral_limit: float = math.inf, integral_zone: float = math.inf,
                 settled_speed: float = 0.0):
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.b = float(setpoint_weight)
        self.integral_limit = float(integral_limit)
        self.integral_zone = float(integral_zone)
        self.settled_speed = float(settled_speed)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and the terms; the prefilter restarts at the next reference."""
        self.p = self.i = self.d = self.ff = 0.0
        self.saturated = 0
        self.r_w = 0.0
        self._r_lp = 0.0
        self._fresh = True
        self._r = self._rd = self._x = self._v = 0.0

    @property
    def weight_time_constant_s(self) -> float:
        """``T_w`` of the setpoint-weight prefilter (see :func:`weight_time_constant`)."""
        return weight_time_constant(self.kp, self.ki)

    def step(self, dt: float, r: float, rd: float, ff: float, x: float, v: float,
             alpha: float, lo: float, hi: float) -> float:
        """One update; returns the servo angle (rad) within ``[lo, hi]``.

        Parameters
        ----------
        dt : float
            Integration step, s (>= 0).
        r, rd : float
            Reference position (m) and velocity (m/s).
        ff : float
            Feedforward acceleration, m/s^2 (``r'' + friction_phi(x')/alpha``, or 0).
        x, v : float
            Estimated position (m) and velocity (m/s).
        alpha : float
            Inverse-model gain, rad per m/s^2.
        lo, hi : float
            Output bounds for this tick (angle and slew limits combined), rad.
        """
        b = self.b
        if self._fresh:
            self._r_lp = r
            self._fresh = False
        if b < 1.0:
            tw = self.weight_time_constant_s
            if tw > 0.0 and dt > 0.0:
                # r_lp' = (r - r_lp) / T_w, exact for a reference held over dt
                self._r_lp += (r - self._r_lp) * -math.expm1(-dt / tw)
            elif tw <= 0.0:
                self._r_lp = r
            rw = b * r + (1.0 - b) * self._r_lp
        else:
            self._r_lp = r
            rw = r
        e = rw - x
        # P = kp (r_w - x) ; D = kd (r' - x')
        p = self.kp * e
        d = self.kd * (rd - v)
        i_old = self.i
        # integrate near the target, or when the ball sits still off it with the reference
        # at rest: a kick or a move must not wind it up
        z = self.integral_zone
        if -z <= e <= z:
            i_new = i_old + self.ki * e * dt
        else:
            vs = self.settled_speed
            i_new = i_old + self.ki * e * dt if rd == 0.0 and -vs < v < vs else i_old
        lim = self.integral_limit
        # clamp; an integral already beyond the clamp (bumpless transfer) may only shrink
        if i_new > lim:
            i_new = lim if i_old <= lim else (i_new if i_new < i_old else i_old)
        elif i_new < -lim:
            i_new = -lim if i_old >= -lim else (i_new if i_new > i_old else i_old)
        phi = alpha * (p + i_new + d + ff)
        # conditional integration: no integration that pushes deeper into saturation.
        # (Nested so that the unsaturated tick, nearly every one, compares twice.)
        if phi > hi:
            if i_new > i_old:
                i_new = i_old
                phi = alpha * (p + i_new + d + ff)
                phi, sat = _clip(phi, lo, hi)
            else:
                phi, sat = hi, 1
        elif phi < lo:
            if i_new < i_old:
                i_new = i_old
                phi = alpha * (p + i_new + d + ff)
                phi, sat = _clip(phi, lo, hi)
            else:
                phi, sat = lo, -1
        else:
            sat = 0
        # (one store each, no tuple packed: per tick)
        self.saturated = sat
        self.p = p
        self.i = i_new
        self.d = d
        self.ff = ff
        self.r_w = rw
        self._r = r
        self._rd = rd
        self._x = x
        self._v = v
        return phi

    def _pd(self) -> float:
        rw = self.b * self._r + (1.0 - self.b) * self._r_lp
        return self.kp * (rw - self._x) + self.kd * (self._rd - self._v)

    def set_gains(self, kp: float | None = None, ki: float | None = None, kd: float | None = None,
                  setpoint_weight: float | None = None) -> None:
        """Change gains bumplessly: the P and D change at the last inputs goes into ``i``."""
        old = self._pd()
        if kp is not None:
            self.kp = float(kp)
        if ki is not None:
            self.ki = float(ki)
        if kd is not None:
            self.kd = float(kd)
        if setpoint_weight is not None:
            self.b = float(setpoint_weight)
        new = self._pd()
        if not self._fresh:
            self.i += old - new
        self.r_w = self.b * self._r + (1.0 - self.b) * self._r_lp
        self.p = self.kp * (self.r_w - self._x)
        self.d = self.kd * (self._rd - self._v)


def _check_gain(name: str, value) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not (v >= 0.0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


class Controller:
    """Both axes: PID + feedforward through the inverse model, angle and slew limits.

    Parameters
    ----------
    cfg : balancer_daemon.config.Config
        ``controller`` (gains in physical units, setpoint weight, integral limit,
        feedforward, rate) and ``limits`` (phi_max, phidot_max); ``rig``/``friction`` for
        the model unless ``model`` is given.
    model : InverseModel, optional

    Attributes
    ----------
    pid_x, pid_y : AxisPID
    model : InverseModel
    phi_max, phidot_max : float
        Output limits, rad and rad/s.
    max_dt : float
        Largest step (s) the slew limit and the integral accept: two control periods.
    feedforward : bool
    phi_x, phi_y : float
        The last output, rad (the slew limit's reference).
    nonfinite : int
        How many updates met a non-finite value (and went toward level instead).
    """

    def __init__(self, cfg, model: InverseModel | None = None):
        c, lim = cfg.controller, cfg.limits
        self.model = model if model is not None else InverseModel.from_params(RigParams.from_config(cfg))
        self.phi_max = float(lim.phi_max)
        self.phidot_max = float(lim.phidot_max)
        self._phi_max_cfg, self._phi_max_fw = self.phi_max, math.inf  # phi_max = the smaller
        self.max_dt = 2.0 / c.rate_hz
        self.feedforward = bool(c.feedforward)
        zone = float(getattr(c, "integral_zone_m", INTEGRAL_ZONE_M))
        vs = float(getattr(c, "integral_settled_speed_m_s", 0.0))
        self.pid_x = AxisPID(c.kp, c.ki, c.kd, c.setpoint_weight, c.integral_limit_m_s2, zone, vs)
        self.pid_y = AxisPID(c.kp, c.ki, c.kd, c.setpoint_weight, c.integral_limit_m_s2, zone, vs)
        self.nonfinite = 0
        self.phi_x = self.phi_y = 0.0
        self._ffx_pot = self._ffy_pot = 0.0  # the FF of the last inputs (even while it is off)

    # ------------------------------------------------------------------ state
    def reset(self, phi_x: float | None = None, phi_y: float | None = None) -> None:
        """Zero both integrals; optionally set where the slew limit starts (rad)."""
        self.pid_x.reset()
        self.pid_y.reset()
        if phi_x is not None:
            self.phi_x = phi_x if _finite(phi_x) else 0.0
        if phi_y is not None:
            self.phi_y = phi_y if _finite(phi_y) else 0.0

    @property
    def gains(self) -> tuple[float, float, float, float]:
        """``(kp, ki, kd, setpoint_weight)`` (both axes share them)."""
        p = self.pid_x
        return (p.kp, p.ki, p.kd, p.b)

    def set_gains(self, kp=None, ki=None, kd=None, setpoint_weight=None) -> None:
        """Change gains on both axes, bumplessly.  Raises ValueError on negative/non-finite."""
        kp, ki, kd = _check_gain("kp", kp), _check_gain("ki", ki), _check_gain("kd", kd)
        if setpoint_weight is not None:
            b = float(setpoint_weight)
            if not 0.0 <= b <= 1.0:
                raise ValueError(f"setpoint_weight must be in [0, 1], got {setpoint_weight!r}")
        self.pid_x.set_gains(kp, ki, kd, setpoint_weight)
        self.pid_y.set_gains(kp, ki, kd, setpoint_weight)

    def set_feedforward(self, on: bool) -> None:
        """Switch the feedforward, bumplessly (the FF term's last value moves into ``i``)."""
        on = bool(on)
        if on == self.feedforward:
            return
        for pid, pot in ((self.pid_x, self._ffx_pot), (self.pid_y, self._ffy_pot)):
            if on:
                pid.i -= pot      # the FF the last inputs would have given reappears next update
            else:
                pid.i += pid.ff
            pid.ff = 0.0
        self.feedforward = on

    def set_angle_limit(self, firmware_max_rad: float | None) -> float:
        """Never command beyond the firmware's ``servo_angle_max_rad`` (IDENTIFY); None
        forgets it.  Returns the limit in use: ``min(limits.phi_max, firmware_max_rad)``."""
        fw = math.inf if firmware_max_rad is None else float(firmware_max_rad)
        self._phi_max_fw = fw if fw >= 0.0 else 0.0  # negative or NaN: level only
        self.phi_max = min(self._phi_max_cfg, self._phi_max_fw)
        return self.phi_max

    def set_limits(self, phi_max: float | None = None, phidot_max: float | None = None) -> None:
        """New ``limits.phi_max`` / ``phidot_max`` (a config reload): they bound the very
        next command; the angle stays within the firmware's limit."""
        if phi_max is not None:
            self._phi_max_cfg = float(phi_max)
            self.phi_max = min(self._phi_max_cfg, self._phi_max_fw)
        if phidot_max is not None:
            self.phidot_max = float(phidot_max)

    # ------------------------------------------------------------------ outputs
    def _bounds(self, dt: float) -> float:
        if not dt > 0.0:        # also NaN
            return 0.0
        return self.phidot_max * (dt if dt < self.max_dt else self.max_dt)

    def update(self, dt: float, ref, state, ref_ff=None) -> tuple[float, float]:
        """One closed-loop update; returns the servo angles ``(phi_x, phi_y)`` (rad).

        Parameters
        ----------
        dt : float
            Time since the last command, s.
        ref : Reference
            Position and velocity to track (``x, y, vx, vy``), at the moment the command
            takes effect.
        state : tuple of 4 floats
            ``(x, vx, y, vy)`` predicted for that moment (m, m/s).
        ref_ff : Reference, optional
            Where the feedforward acceleration ``(ax, ay)`` is read; defaults to ``ref``
            (the loop passes the reference one servo lag later, so the lagged servo
            delivers it on time).
        """
        if ref_ff is None:
            ref_ff = ref
        return self.update_values(dt, ref.x, ref.y, ref.vx, ref.vy, ref_ff.ax, ref_ff.ay, state)

    def update_values(self, dt: float, rx: float, ry: float, rvx: float, rvy: float,
                      ax: float, ay: float, state) -> tuple[float, float]:
        """:meth:`update` with the reference as plain floats (position, velocity, and the
        feedforward acceleration): the loop's per-tick path, no :class:`Reference` built."""
        x, vx, y, vy = state
        # all ten finite (v - v == 0.0: False for NaN and +-inf)?  A NaN or an inf among them
        # makes their sum NaN or inf; finite values give a finite sum unless it overflows,
        # which the value-by-value test below tells apart (per tick: one test, not ten)
        s = x + vx + y + vy + rx + ry + rvx + rvy + ax + ay
        if not s - s == 0.0 and not (
                x - x == 0.0 and vx - vx == 0.0 and y - y == 0.0 and vy - vy == 0.0
                and rx - rx == 0.0 and ry - ry == 0.0 and rvx - rvx == 0.0 and rvy - rvy == 0.0
                and ax - ax == 0.0 and ay - ay == 0.0):
            self.nonfinite += 1
            return self.level(dt)
        # the integration step and the slew step (_bounds, inlined: per tick)
        if dt > 0.0:
            max_dt = self.max_dt
            dt_i = dt if dt < max_dt else max_dt
            step = self.phidot_max * dt_i
        else:                   # also NaN
            dt_i = step = 0.0
        m = self.model
        alpha = m.alpha
        fx, fy = friction_phi_2d(vx, vy, m)
        ffx = ax + fx / alpha
        ffy = ay + fy / alpha
        self._ffx_pot = ffx
        self._ffy_pot = ffy
        if not self.feedforward:
            ffx = ffy = 0.0
        pm = self.phi_max
        npm = -pm
        last = self.phi_x
        lo, hi = last - step, last + step
        phx = self.pid_x.step(dt_i, rx, rvx, ffx, x, vx, alpha,
                              lo if lo > npm else npm, hi if hi < pm else pm)
        last = self.phi_y
        lo, hi = last - step, last + step
        phy = self.pid_y.step(dt_i, ry, rvy, ffy, y, vy, alpha,
                              lo if lo > npm else npm, hi if hi < pm else pm)
        if not (phx - phx == 0.0 and phy - phy == 0.0):      # not finite
            # e.g. a gain set to inf through the attributes: never let it reach the wire
            self.nonfinite += 1
            return self.level(dt)
        self.phi_x, self.phi_y = phx, phy
        return phx, phy

    def level(self, dt: float) -> tuple[float, float]:
        """Move toward the level pose within the slew limit; integrals reset. Returns rad."""
        self.pid_x.reset()
        self.pid_y.reset()
        step = self._bounds(dt)
        out = []
        pm = self.phi_max
        for last in (self.phi_x, self.phi_y):
            if not _finite(last):
                last = 0.0
            # toward 0 by at most `step`, and inside the angle limit whatever happened
            v = last - step if last > step else (last + step if last < -step else 0.0)
            out.append(pm if v > pm else (-pm if v < -pm else v))
        self.phi_x, self.phi_y = out
        return self.phi_x, self.phi_y

    def hold(self) -> tuple[float, float]:
        """The last output, unchanged (rad)."""
        return self.phi_x, self.phi_y
