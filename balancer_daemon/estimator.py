r"""Ball state estimation: one Kalman filter per axis, driven by the commanded servo angle.

Model (per axis, state ``[xi, xi']``, the grid measures ``x = xi - r_ball theta``)
-------------------------------------------------------------------------------
The filter's coordinate is the *rolling centre* ``xi = x + r_ball theta(phi)``: tilting the
plate by ``theta`` rolls it under the ball, which moves the ball by ``-r_ball theta``
relative to the plate (the ``-r theta''`` term of :func:`~.model.axis_acceleration`; a zero
pair at ``+-sqrt(5 g / 7 r_ball)``, 26 rad/s on the reference rig).  ``xi`` obeys the
still-plate forward model exactly, so between two instants

    xi_k+1 = F xi_k + B u_k + w_k,   F = [[1, dt], [0, 1]],  B = [[dt^2/2], [dt]]
    u_k    = forward_model(mean servo angle over the step, x'_k)            (m/s^2)
    w_k ~ N(0, Q),  Q = Q_discrete_white_noise(2, dt, process_accel_std^2)
    z_k + r_ball theta_k = H xi_k + v_k,   H = [1, 0],  R = pitch^2/12 + measurement_std^2

with friction (:func:`friction_phi_2d`) acting along the 2-D velocity relative to the plate.
The servo angle in effect is modelled from the commands this estimator was told about
(:meth:`BallEstimator.command`): each command takes effect ``actuator_delay_s`` after it was
issued (the PWM frame it waits for) and the servo follows it with a first-order lag of
``servo.time_constant_s``.  The integrals of that lag over a step are exact, so the
estimate does not lag behind a moving plate: the filter only has to correct what the model
gets wrong (``Q``).

Measurement update: the IR grid reports which ``pitch``-wide cell the ball is in, so by
default (:data:`MEASUREMENT_MODEL` ``"cell"``) a reading truncates the prior to that cell
(moment-matched, expressed as an ordinary update with a pseudo-measurement): a beam
crossing pins the position, an unchanged reading does not drag the estimate to the cell
centre.  On the simulated rig this halves the position error (0.19 vs 0.34 mm RMS) and the
steady-state limit cycle.  ``"gaussian"`` is the textbook update with ``R``.  ``R`` gates
and starts the filter in both.

This is the textbook linear Kalman filter of :class:`filterpy.kalman.KalmanFilter`, written
out for the 2x2 case in plain floats: filterpy's numpy path costs ~38 us per axis per
predict+update on these tiny matrices, which the lock-step simulator (>= 100x real time)
cannot afford.  The equations are filterpy's, line by line (the Joseph-form covariance
update included); ``tests/test_estimator.py`` replays every predict/update of this filter
through ``filterpy.kalman.KalmanFilter`` and filterpy's procedural ``predict``/``update``
and requires agreement to 1e-12.

Timing
------
* ``dt`` comes from the sensor's own timestamps (``Ball.sensor_time_us``, a wrapping u32 of
  microseconds), never from when the host happened to read the frame.
* A frame that is missing (a gap in the sensor timeline, ball-absent, NaN) is a
  predict-only step; the next good frame is predicted across the gap one scan at a time.
* Frames older than the last one (out of order, duplicates) are late: dropped and counted.
* The host and the firmware clocks are related by an offset tracked from arrival times
  (a frame cannot arrive earlier than ``sensor latency`` after its scan, so the largest
  ``sensor_time + latency - now`` seen is the best offset; it decays by 200 ppm to follow
  crystal drift).
* Dead time: :meth:`BallEstimator.predict_ahead` runs the model from the last measurement
  to the moment a command issued *now* takes effect (``dead_time_s`` after the measured
  scan), through the commands already sent.  The controller acts on that predicted state
  (a Smith predictor in state form), so neither the sensor latency nor the PWM wait is
  inside the feedback loop; the servo lag itself is part of the modelled plant.

Outliers and ball loss
----------------------
A frame whose joint Mahalanobis distance ``sqrt(y_x^2/S_x + y_y^2/S_y)`` exceeds
``gate_sigma`` is rejected (both axes, counted in :attr:`BallEstimator.outliers`).  If
``REACQUIRE_FRAMES`` consecutive rejected frames agree with each other (a ball really moving
there, e.g. after a kick or a hand moving it), the filter re-initialises on them instead of
ignoring the ball.  Optional manoeuvre noise (:data:`MANEUVER_SIGMA`, off by default) widens
the covariance as for a velocity jump when an innovation is large but inside the gate.  The ball is lost when a frame says ``ball_present = False`` or carries a
NaN, or frames stop, for ``lost_after_missing`` frames in a row, or after
``lost_after_rejected`` rejected frames in a row.

Units: SI (m, m/s, m/s^2, s, rad).  No numpy on this path.
"""

from __future__ import annotations

import math
from collections import deque

from .model import InverseModel, RigParams, estimator_dead_time_s, per_axis

__all__ = ["AxisKalman", "BallEstimator", "FrameStatus", "ACQUIRE_FRAMES", "REACQUIRE_FRAMES",
           "MEASUREMENT_MODEL", "truncated_normal_moments", "friction_phi_2d", "ROLLING_GEOMETRY",
           "MAX_GAP_S", "INITIAL_VELOCITY_STD_M_S", "CLOCK_DRIFT_PPM", "CLOCK_RESYNC_S",
           "measurement_variance"]

#: How a reading updates the filter.  ``"cell"``: the grid reports which ``pitch``-wide cell
#: the ball is in, so the update is the exact truncation of the prior to that cell
#: (moment-matched, see :meth:`AxisKalman.cell_measurement`): a boundary crossing pins the
#: position, a reading that does not change tells the model is right and does not drag the
#: estimate to the cell centre.  ``"gaussian"``: the textbook update with white noise of
#: variance ``R = pitch^2/12 + measurement_std^2``.  ``R`` is used for gating and start-up in
#: both.  Candidate config key ``estimator.measurement_model``.
MEASUREMENT_MODEL = "cell"
#: Model the rolling geometry: tilting the plate by ``theta`` moves the ball centre by
#: ``-r_ball theta`` relative to the plate (the ``-r theta''`` term of the full model,
#: :func:`~balancer_daemon.model.axis_acceleration`); the filter then runs on the rolling
#: centre ``xi = x + r theta``, whose acceleration is the still-plate forward model exactly.
#: Without it the model misses a zero pair at ``+-sqrt(5 g / (7 r))`` (26 rad/s here).
ROLLING_GEOMETRY = True
#: Per-axis normalised innovation beyond which a manoeuvre (a velocity jump the model did
#: not see) is assumed and the covariance widened, so the filter follows a kick at the first
#: beam crossing.  OFF (inf) by default: on the simulated rig it cut the 0.1 m/s kick's
#: excursion by ~1 mm (13.3 -> 12.3 mm), but with 5 % frame dropouts false alarms on the
#: quantised readings cascaded into a +-6 mm limit cycle.  Candidate config key
#: ``estimator.maneuver_sigma`` (e.g. 3.0 for a sensor with few dropouts).
MANEUVER_SIGMA = math.inf
#: Assumed age of a manoeuvre when it is first noticed, s: on a 2.5 mm grid a kicked ball
#: shows up at the next beam boundary, on average about three scans after the kick.
MANEUVER_AGE_S = 0.015
#: Accepted frames in a row (since the filter started) before the ball counts as acquired
#: (the supervisor then enters BALANCING).  Candidate config key ``estimator.acquire_frames``.
ACQUIRE_FRAMES = 5
#: Rejected frames in a row that, if they agree with one another, re-initialise the filter.
REACQUIRE_FRAMES = 3
#: Gap in the sensor timeline beyond which the filter restarts from the new frame.
MAX_GAP_S = 0.25
#: Standard deviation of the velocity when the filter starts on a first frame, m/s.
INITIAL_VELOCITY_STD_M_S = 0.1
#: Fastest plausible ball, m/s: re-acquisition candidates moving faster are noise.
MAX_BALL_SPEED_M_S = 2.0
#: The offset estimate decays at this rate (ppm) so it can follow a clock drifting slower.
CLOCK_DRIFT_PPM = 200.0
#: An arrival this much earlier than the offset allows means a clock step: re-synchronise.
CLOCK_RESYNC_S = 0.05


class FrameStatus:
    """What :meth:`BallEstimator.process` did with a frame (strings, for telemetry/logs)."""

    NONE = "none"                  # no frame this tick
    MISSING = "missing"            # ball absent or NaN position
    LATE = "late"                  # older than (or as old as) the last frame
    INITIALIZED = "initialized"    # filter (re)started on this frame
    ACCEPTED = "accepted"          # predict + update
    REJECTED = "rejected"          # predict only, gated out
    REACQUIRED = "reacquired"      # gated out repeatedly but consistently: restarted on it


def measurement_variance(pitch_m: float, measurement_std_m: float = 0.0) -> float:
    """Measurement noise variance of one coordinate, m^2: quantisation ``pitch^2/12`` plus
    any extra white noise ``measurement_std^2``."""
    return pitch_m * pitch_m / 12.0 + measurement_std_m * measurement_std_m


class AxisKalman:
    r"""Kalman filter of one axis, state ``[x, x']`` (m, m/s), position measured.

    The same algebra as :class:`filterpy.kalman.KalmanFilter` with ``dim_x=2, dim_z=1``,
    ``H = [[1, 0]]``, hand-unrolled.  Attributes mirror filterpy's so a test can compare
    them one to one (the 2x2 views are built on access; the hot path stores flat floats).

    Attributes
    ----------
    pos, vel : float
        Current state estimate, m and m/s (filterpy's ``x``, see :attr:`x`).
    P00, P01, P11 : float
        Covariance (symmetric), m^2, m^2/s, m^2/s^2 (filterpy's ``P``, see :attr:`P`).
    R : float
        Measurement variance, m^2.
    x_prior, P_prior : tuple
        State ``(pos, vel)`` and covariance ``((P00, P01), (P01, P11))`` after the last
        predict.
    x_post, P_post : tuple
        The same after the last update (or the prior when the frame was missing/gated).
    y : float
        Innovation (residual) of the last update, m.
    S : float
        Innovation variance ``H P H' + R`` of the last update, m^2.
    K : tuple
        Kalman gain ``(K0, K1)`` of the last update (1, 1/s).
    dt, u, accel_var : float
        Step, control input (m/s^2) and process-noise variance ((m/s^2)^2) of the last
        predict: ``F``, ``B`` and ``Q`` follow from them.
    """

    __slots__ = ("pos", "vel", "P00", "P01", "P11", "R", "_pri", "_post", "y", "S", "K0", "K1",
                 "dt", "u", "accel_var")

    def __init__(self, R: float):
        self.R = float(R)
        self.initialize(0.0, 0.0, self.R, 1.0)

    def initialize(self, pos: float, vel: float, P00: float, P11: float, P01: float = 0.0) -> None:
        """Start from a state and a covariance (m, m/s; m^2, m^2/s^2, m^2/s)."""
        self.pos, self.vel = float(pos), float(vel)
        self.P00, self.P01, self.P11 = float(P00), float(P01), float(P11)
        self._pri = self._post = (self.pos, self.vel, self.P00, self.P01, self.P11)
        self.y = 0.0
        self.S = 0.0
        self.K0 = self.K1 = 0.0
        self.dt = 0.0
        self.u = 0.0
        self.accel_var = 0.0

    # filterpy-shaped views (not on the hot path)
    @property
    def x(self) -> tuple[float, float]:
        """State ``(pos, vel)``."""
        return (self.pos, self.vel)

    @property
    def P(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Covariance as nested tuples."""
        return ((self.P00, self.P01), (self.P01, self.P11))

    @property
    def x_prior(self) -> tuple[float, float]:
        return self._pri[0], self._pri[1]

    @property
    def P_prior(self) -> tuple[tuple[float, float], tuple[float, float]]:
        p = self._pri
        return ((p[2], p[3]), (p[3], p[4]))

    @property
    def x_post(self) -> tuple[float, float]:
        return self._post[0], self._post[1]

    @property
    def P_post(self) -> tuple[tuple[float, float], tuple[float, float]]:
        p = self._post
        return ((p[2], p[3]), (p[3], p[4]))

    @property
    def K(self) -> tuple[float, float]:
        return (self.K0, self.K1)

    @property
    def F(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """State transition of the last predict."""
        return ((1.0, self.dt), (0.0, 1.0))

    @property
    def B(self) -> tuple[tuple[float], tuple[float]]:
        """Control matrix of the last predict (input: acceleration)."""
        return ((0.5 * self.dt * self.dt,), (self.dt,))

    @property
    def Q(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Process noise of the last predict: filterpy's ``Q_discrete_white_noise(2, dt, var)``."""
        dt, q = self.dt, self.accel_var
        return ((0.25 * dt ** 4 * q, 0.5 * dt ** 3 * q), (0.5 * dt ** 3 * q, dt ** 2 * q))

    @property
    def mahalanobis(self) -> float:
        """Mahalanobis distance of the last innovation, ``|y| / sqrt(S)`` (0 before any)."""
        return abs(self.y) / math.sqrt(self.S) if self.S > 0.0 else 0.0

    def predict(self, dt: float, u: float, accel_var: float) -> None:
        """Propagate by ``dt`` seconds under the mean acceleration ``u`` (m/s^2).

        ``accel_var`` is the variance of the white, piecewise-constant acceleration noise
        ((m/s^2)^2), as in filterpy's ``Q_discrete_white_noise(dim=2, dt, var)``.
        """
        self.dt, self.u, self.accel_var = dt, u, accel_var
        dt2 = dt * dt
        P01, P11 = self.P01, self.P11
        # x = F x + B u
        pos = self.pos + dt * self.vel + 0.5 * dt2 * u
        vel = self.vel + dt * u
        # P = F P F' + Q
        p11dt = dt * P11
        P00 = self.P00 + dt * P01 + dt * (P01 + p11dt) + 0.25 * dt2 * dt2 * accel_var
        P01 = P01 + p11dt + 0.5 * dt2 * dt * accel_var
        P11 = P11 + dt2 * accel_var
        self.pos, self.vel, self.P00, self.P01, self.P11 = pos, vel, P00, P01, P11
        self._pri = self._post = (pos, vel, P00, P01, P11)

    def innovation(self, z: float) -> tuple[float, float]:
        """``(y, S)`` that an update with ``z`` would use, without updating (for gating)."""
        # y = z - H x ;  S = H P H' + R
        return z - self.pos, self.P00 + self.R

    def update(self, z: float, R: float | None = None) -> None:
        """Measurement update with the position ``z`` (m); ``R`` overrides :attr:`R` for
        this call (filterpy's ``update(z, R=...)``)."""
        P00, P01, P11 = self.P00, self.P01, self.P11
        if R is None:
            R = self.R
        # y = z - H x
        y = z - self.pos
        # S = H P H' + R
        S = P00 + R
        # K = P H' inv(S)
        SI = 1.0 / S
        K0 = P00 * SI
        K1 = P01 * SI
        # x = x + K y
        pos = self.pos + K0 * y
        vel = self.vel + K1 * y
        # P = (I - K H) P (I - K H)' + K R K'      (Joseph form, as filterpy)
        a = 1.0 - K0
        n00 = a * a * P00 + K0 * K0 * R
        n01 = a * (P01 - K1 * P00) + K0 * K1 * R
        n11 = P11 - K1 * P01 - K1 * (P01 - K1 * P00) + K1 * K1 * R
        self.pos, self.vel, self.P00, self.P01, self.P11 = pos, vel, n00, n01, n11
        self.y, self.S, self.K0, self.K1 = y, S, K0, K1
        self._post = (pos, vel, n00, n01, n11)

    def cell_measurement(self, z: float, half_width: float) -> tuple[float, float] | None:
        r"""The Gaussian pseudo-measurement ``(z_eff, R_eff)`` equivalent to "the ball is in
        the cell ``[z - half_width, z + half_width]``", or None if that tells nothing.

        The exact posterior of the position is the prior ``N(pos, P00)`` truncated to the
        cell; its mean ``m`` and variance ``v`` (closed form) are matched by a linear update
        with ``K0 = 1 - v/P00``:  ``R_eff = P00 v / (P00 - v)``,
        ``z_eff = pos + (m - pos) / K0``.  The velocity then moves by ``P01/P00 (m - pos)``,
        which is the exact conditional of the joint Gaussian prior.
        """
        P00 = self.P00
        mu = self.pos
        # deep inside the cell (both edges beyond 5 sigma, 6e-7 of the mass outside): the
        # truncation changes nothing worth the arithmetic
        e = 5.0 * math.sqrt(P00)
        if z - half_width < mu - e and mu + e < z + half_width:
            return None
        m, v = truncated_normal_moments(mu, P00, z - half_width, z + half_width)
        k0 = 1.0 - v / P00
        if not k0 > 1e-9:
            return None
        return mu + (m - mu) / k0, P00 * v / (P00 - v)

    def add_noise(self, q00: float, q01: float, q11: float) -> None:
        """``P = P + Q``: a predict with ``F = I`` and this ``Q`` (no time passes).  Used for
        manoeuvres: a velocity jump the model did not see."""
        # P = F P F' + Q  with F = I
        self.P00 = self.P00 + q00
        self.P01 = self.P01 + q01
        self.P11 = self.P11 + q11
        self._pri = self._post = (self.pos, self.vel, self.P00, self.P01, self.P11)

    def skip_update(self) -> None:
        """No measurement (missing or gated out): the posterior is the prior (filterpy's
        ``update(None)``)."""
        self._post = (self.pos, self.vel, self.P00, self.P01, self.P11)

    def is_finite(self) -> bool:
        """State and covariance are finite and the covariance is positive."""
        s = self.pos + self.vel + self.P00 + self.P01 + self.P11
        return s - s == 0.0 and self.P00 > 0.0 and self.P11 > 0.0


_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _mills(a: float) -> float:
    """Mills ratio ``Q(a) / phi(a)`` for ``a >= 4`` (continued fraction, 12 terms)."""
    f = a
    for k in range(12, 0, -1):
        f = a + k / f
    return 1.0 / f


def truncated_normal_moments(mu: float, var: float, a: float, b: float) -> tuple[float, float]:
    """Mean and variance of ``N(mu, var)`` restricted to ``[a, b]`` (``a < b``).

    Accurate in the tails (a cell many standard deviations away from the prior): there the
    one-sided limit with the Mills ratio is used.
    """
    s = math.sqrt(var)
    al, be = (a - mu) / s, (b - mu) / s
    if al >= 4.0 and be - al > 6.0:
        lam = 1.0 / _mills(al)                 # phi(al) / Q(al)
        return mu + s * lam, var * max(1.0 + al * lam - lam * lam, 1e-12)
    if be <= -4.0 and be - al > 6.0:
        lam = 1.0 / _mills(-be)
        return mu - s * lam, var * max(1.0 - be * lam - lam * lam, 1e-12)
    pa = math.exp(-0.5 * al * al) * _INV_SQRT_2PI
    pb = math.exp(-0.5 * be * be) * _INV_SQRT_2PI
    if al >= 0.0:
        Z = 0.5 * (math.erfc(al / _SQRT2) - math.erfc(be / _SQRT2))
    elif be <= 0.0:
        Z = 0.5 * (math.erfc(-be / _SQRT2) - math.erfc(-al / _SQRT2))
    else:
        Z = 1.0 - 0.5 * math.erfc(-al / _SQRT2) - 0.5 * math.erfc(be / _SQRT2)
    if not Z > 1e-300:                          # both far in one tail: a point at the edge
        edge = a if al > 0.0 else b
        return edge, var * 1e-12
    r = (pa - pb) / Z
    v = var * (1.0 + (al * pa - be * pb) / Z - r * r)
    return mu + s * r, max(v, var * 1e-12)


def friction_phi_2d(vx: float, vy: float, m: InverseModel) -> tuple[float, float]:
    r"""Per-axis servo angles (rad) that cancel friction on a ball moving at ``(vx, vy)``.

    The 2-D form of :meth:`InverseModel.friction_phi`: rolling resistance and drag act along
    the velocity, so each axis gets ``gamma v_i + eta |v| v_i + beta tanh(|v|/eps) v_i/|v|``.
    Applying the 1-D ``beta tanh(v_i/eps)`` to each axis separately would put almost full
    rolling resistance on an axis the ball barely moves along (a 2-D limit cycle, turning
    points of a circle) and 41 % too much on a diagonal.
    """
    speed = math.sqrt(vx * vx + vy * vy)
    if speed == 0.0:
        return 0.0, 0.0
    k = m.gamma + m.eta * speed + m.beta * math.tanh(speed / m.epsilon) / speed
    return k * vx, k * vy


def _snapshot(kf: AxisKalman, updated: bool):
    """What a test compares with filterpy after an update (None: the axis was skipped)."""
    if not updated:
        return None
    return (kf.x_post, kf.P_post, kf.K, kf.S, kf.y)


def _is_finite(*values: float) -> bool:
    for v in values:
        if not (v - v == 0.0):   # False for NaN and +-inf, cheaper than math.isfinite x n
            return False
    return True


class BallEstimator:
    r"""Both axes' Kalman filters, the servo-angle model feeding them, timing and ball loss.

    Parameters
    ----------
    cfg : balancer_daemon.config.Config
        Uses ``rig``/``friction`` (the model), ``estimator``, ``sensor`` (pitch, scan rate,
        latency) and ``servo.time_constant_s`` (the lag of the servo-angle model).
    model : InverseModel, optional
        Per-axis model coefficients; built from ``cfg`` when omitted.

    Attributes
    ----------
    kx, ky : AxisKalman
        The per-axis filters (state at the last measurement's sensor time).
    model : InverseModel
    R : float
        Measurement variance, m^2 (``pitch^2/12 + measurement_std^2``).
    accel_var : float
        Process noise variance, (m/s^2)^2.
    gate_sigma : float
        Outlier gate on the joint Mahalanobis distance.
    scan_period_s, latency_s, dead_time_s, actuator_delay_s, servo_tau_s : float
        Timing, s: ``actuator_delay_s = max(0, dead_time_s - latency_s)`` is when a command
        takes effect after it is issued.
    outliers, missing, late, reacquisitions, accepted, maneuvers : int
        Totals since construction (gated-out frames; frames missing from the sensor
        timeline or unusable; out-of-order frames; restarts on consistent outliers; updates;
        covariance inflations on a large innovation).
    consecutive_missing, consecutive_rejected, consistent_frames : int
        Current runs (``consistent_frames``: accepted in a row since the last start, reject
        or missing frame).
    lost : bool
        Ball lost (see module doc); stays set until :meth:`reset`.
    lost_reason : str
    status : str
        A :class:`FrameStatus` value for the last processed frame.
    z_x, z_y : float
        Last measurement (m), NaN when the last frame had none.
    trace : list or None
        When a list, every filter operation is appended to it, with what it produced, so a
        test can replay it through filterpy: ``("predict", dt, ux, uy, accel_var, prior_x,
        prior_y)``, ``("update", (zx, Rx) | None, (zy, Ry) | None, post_x, post_y)`` (the
        measurement and variance actually used per axis, None when the cell told nothing),
        ``("skip",)`` (gated out / missing: posterior = prior),
        ``("noise", Qx, Qy, prior_x, prior_y)`` (a manoeuvre: predict with ``F = I`` and
        ``Q = [[q00, q01], [q01, q11]]``) and
        ``("init", xi_x, xi_y, xi_vx, xi_vy, R, v_var)`` (the state the filter started from).
    """

    def __init__(self, cfg, model: InverseModel | None = None):
        est, sen = cfg.estimator, cfg.sensor
        self.params = RigParams.from_config(cfg)
        self.model = model if model is not None else InverseModel.from_params(self.params)
        self.R = measurement_variance(sen.pitch_m, est.measurement_std_m)
        self.accel_var = est.process_accel_std_m_s2 ** 2
        self.gate_sigma = float(est.gate_sigma)
        self.pitch_m = float(sen.pitch_m)
        self.scan_period_s = 1.0 / sen.scan_rate_hz
        self.latency_s = sen.latency_scans * self.scan_period_s
        self.dead_time_s = estimator_dead_time_s(cfg)
        self.actuator_delay_s = max(0.0, self.dead_time_s - self.latency_s)
        self.servo_tau_s = sum(per_axis(cfg.servo.time_constant_s)) / 2.0
        # rolling geometry: the ball centre relative to the plate is x = xi - r_ball theta(phi)
        p = self.params
        self.rolling = bool(ROLLING_GEOMETRY)
        self._rb = p.r_ball if self.rolling else 0.0
        self._rp, self._d = p.r_p, p.d
        # hot-path constants: theta' = krate (c - p) / (d^2 + r_p^2 p^2) (times r_ball)
        self._dd, self._rp2 = p.d * p.d, p.r_p * p.r_p
        tau = self.servo_tau_s
        self._krate = self._rb * p.r_p * p.d / tau if tau > 0.0 else 0.0
        self._ainv = 1.0 / self.model.alpha
        self.lost_after_missing = int(est.lost_after_missing)
        self.lost_after_rejected = int(est.lost_after_rejected)
        model = str(getattr(est, "measurement_model", MEASUREMENT_MODEL))
        if model not in ("cell", "gaussian"):
            raise ValueError(f"estimator.measurement_model must be 'cell' or 'gaussian', got {model!r}")
        self.measurement_model = model
        self.cell_model = model == "cell"
        # the cell of a reading, widened by any extra sensor noise (2 sigma)
        self.cell_half_width_m = 0.5 * sen.pitch_m + 2.0 * est.measurement_std_m
        # a reading this far outside the plate cannot be the ball: an outlier whatever P says
        self.position_limit_m = 0.5 * cfg.rig.L + 2.0 * sen.pitch_m
        self.kx = AxisKalman(self.R)
        self.ky = AxisKalman(self.R)
        self.trace: list | None = None
        self.outliers = 0
        self.missing = 0
        self.late = 0
        self.reacquisitions = 0
        self.accepted = 0
        self.maneuvers = 0
        self.reset_all()

    # ------------------------------------------------------------------ lifecycle
    def reset_all(self) -> None:
        """Forget everything but the totals: ball, sensor clock, servo model, command history
        (link down, firmware reset)."""
        self._offset: float | None = None     # sensor time - host time, s
        self._offset_host_t = 0.0
        self._raw_us: int | None = None       # last frame's raw u32 timestamp
        self._t_us = 0                        # unwrapped sensor time of that frame, us
        self._t_seen = 0.0                    # ... in s
        # servo-angle model: angle in effect at self._t_act, command in effect, schedule
        self._act_x = self._act_y = 0.0
        self._cmd_x = self._cmd_y = 0.0
        self._t_act = 0.0
        self._sched: deque = deque()          # (t_effect_sensor_s, phi_x, phi_y)
        self._roll_now()
        self.reset()

    def reset(self, reason: str = "") -> None:
        """Forget the ball (ball lost, or a new ball): keep clock sync and the servo model."""
        self.initialized = False
        self.lost = False
        self.lost_reason = reason
        self.t_filter = 0.0
        self.consecutive_missing = 0
        self.consecutive_rejected = 0
        self.consistent_frames = 0
        self._rejected: list = []
        self._host_valid: float | None = None
        self.status = FrameStatus.NONE
        self.z_x = self.z_y = math.nan
        self.predicted_xi = (math.nan, math.nan, math.nan, math.nan)

    @property
    def acquired(self) -> bool:
        """Tracking a ball with enough consistent frames to control it."""
        return self.initialized and not self.lost and self.consistent_frames >= ACQUIRE_FRAMES

    def _roll_now(self) -> None:
        """Cache the rolling offsets of the servo-angle model's present state."""
        px, py, cx, cy = self._act_x, self._act_y, self._cmd_x, self._cmd_y
        rb, rp, d, dd, rp2, kr = self._rb, self._rp, self._d, self._dd, self._rp2, self._krate
        self._ox = rb * math.atan(rp * px / d)
        self._oy = rb * math.atan(rp * py / d)
        self._oxd = kr * (cx - px) / (dd + rp2 * px * px)
        self._oyd = kr * (cy - py) / (dd + rp2 * py * py)

    @property
    def state(self) -> tuple[float, float, float, float]:
        """Filtered ``(x, vx, y, vy)`` of the ball relative to the plate at the last
        measurement (NaN before any): ``x = xi - r theta``, ``x' = xi' - r theta'``."""
        if not self.initialized:
            return (math.nan, math.nan, math.nan, math.nan)
        kx, ky = self.kx, self.ky
        return (kx.pos - self._ox, kx.vel - self._oxd, ky.pos - self._oy, ky.vel - self._oyd)

    @property
    def offset_s(self) -> float | None:
        """Estimated ``sensor_time - host_time`` (s), None before the first frame."""
        return self._offset

    # ------------------------------------------------------------------ commands
    def command(self, now: float, phi_x: float, phi_y: float) -> None:
        """The command sent at host time ``now`` (rad): it takes effect ``actuator_delay_s``
        later; the servo-angle model follows it from then on."""
        if not (now - now == 0.0 and phi_x - phi_x == 0.0 and phi_y - phi_y == 0.0):   # finite
            return
        if self._offset is None:
            # no sensor time yet: nothing to schedule against; assume the servo got there
            self._cmd_x = self._act_x = phi_x
            self._cmd_y = self._act_y = phi_y
            self._roll_now()
            return
        t_eff = now + self._offset + self.actuator_delay_s
        sched = self._sched
        if sched and t_eff < sched[-1][0]:
            # time went backwards (clock step / resync): drop the future we had planned
            sched.clear()
        if t_eff <= self._t_act:
            self._cmd_x, self._cmd_y = phi_x, phi_y
            sched.clear()
            self._roll_now()
            return
        sched.append((t_eff, phi_x, phi_y))
        if len(sched) > 64:      # frames stopped and the model is not advancing: bound it
            t0, cx, cy = sched.popleft()
            self._cmd_x, self._cmd_y = cx, cy

    def _advance_actuator(self, t1: float) -> tuple[float, float]:
        """Move the servo-angle model from ``_t_act`` to ``t1``; return the mean angles over
        that interval (rad).  Commits: the model is at ``t1`` afterwards."""
        t0 = self._t_act
        h_total = t1 - t0
        if not h_total > 0.0:
            return self._act_x, self._act_y
        sched = self._sched
        tau = self.servo_tau_s
        px, py, cx, cy = self._act_x, self._act_y, self._cmd_x, self._cmd_y
        ix = iy = 0.0          # integrals of the angle, rad s
        t = t0
        while True:
            if sched and sched[0][0] < t1:
                tb = sched[0][0]
                if tb < t:
                    tb = t
            else:
                tb = t1
            h = tb - t
            if h > 0.0:
                # phi(s) = c + (p - c) exp(-s/tau):  int_0^h phi = c h + (p - c) tau (1 - e)
                if tau > 0.0:
                    one_e = -math.expm1(-h / tau)
                    dx, dy = px - cx, py - cy
                    ix += cx * h + dx * tau * one_e
                    iy += cy * h + dy * tau * one_e
                    px, py = cx + dx * (1.0 - one_e), cy + dy * (1.0 - one_e)
                else:
                    ix += cx * h
                    iy += cy * h
                    px, py = cx, cy
            t = tb
            if tb >= t1:
                break
            _, cx, cy = sched.popleft()
            if tau <= 0.0:
                px, py = cx, cy
        self._act_x, self._act_y, self._cmd_x, self._cmd_y = px, py, cx, cy
        self._t_act = t1
        self._roll_now()
        return ix / h_total, iy / h_total

    # ------------------------------------------------------------------ frames
    def process(self, now: float, frame) -> str:
        """Take this tick's newest frame (or None) at host time ``now``.

        Never raises on bad input: a frame that cannot be used is counted and skipped.

        Returns
        -------
        str
            A :class:`FrameStatus` value (also kept in :attr:`status`).
        """
        if frame is None:
            return self._no_frame(now)
        try:
            raw = frame.sensor_time_us
            if raw.__class__ is not int:
                raw = int(raw)
            raw &= 0xFFFF_FFFF
            zx, zy = frame.x_m, frame.y_m
            if zx.__class__ is not float:
                zx = float(zx)
            if zy.__class__ is not float:
                zy = float(zy)
            present = frame.ball_present is True or bool(frame.ball_present)
        except (TypeError, ValueError, AttributeError, OverflowError):
            return self._explicit_missing(now, "unreadable frame")
        # ---- sensor timeline
        if self._raw_us is None:
            self._raw_us = raw
            self._t_us = 0
            gap_frames = 0
            t_new = 0.0
        else:
            delta = (raw - self._raw_us) & 0xFFFF_FFFF
            if delta >= 0x8000_0000:
                delta -= 0x1_0000_0000          # an older timestamp (wrap-aware)
            if delta <= 0:
                self.late += 1
                self.missing += 1
                self.status = FrameStatus.LATE
                self.z_x = self.z_y = math.nan
                return self.status
            t_prev = self._t_seen
            self._raw_us = raw
            self._t_us += delta
            t_new = self._t_us * 1e-6
            gap_frames = int((t_new - t_prev) / self.scan_period_s + 0.5) - 1
        self._t_seen = t_new
        self._sync_clock(now, t_new)
        if gap_frames > 0:
            self.missing += gap_frames
            self.consecutive_missing += gap_frames
        usable = present and zx - zx == 0.0 and zy - zy == 0.0
        if self.initialized and t_new - self.t_filter > MAX_GAP_S:
            # too long without a frame to trust the prediction: start afresh (or wait)
            self.initialized = False
            self.consistent_frames = 0
        if not self.initialized:
            if self._t_act < t_new:
                self._advance_actuator(t_new)   # keep the servo-angle model in step
            if not usable:
                return self._explicit_missing(now, "ball absent" if not present else "NaN position")
            self.z_x, self.z_y = zx, zy
            self._start(now, t_new, zx, zy, 0.0, 0.0, INITIAL_VELOCITY_STD_M_S ** 2)
            self.status = FrameStatus.INITIALIZED
            return self.status
        # ---- predict across missing scans one at a time, then to this frame
        period = self.scan_period_s
        while t_new - self.t_filter > 1.5 * period:
            self._predict(self.t_filter + period)
            self._skip()
        self._predict(t_new)
        if not usable:
            # a frame without a ball: predict-only
            self._skip()
            return self._explicit_missing(now, "ball absent" if not present else "NaN position")
        self.z_x, self.z_y = zx, zy
        self._host_valid = now
        self.consecutive_missing = 0
        # the filter's coordinate is the rolling centre xi = x + r theta
        ox, oy = self._ox, self._oy
        # ---- gate:  y = z - H x,  S = H P H' + R
        kx, ky = self.kx, self.ky
        R = self.R
        yx, sx = zx + ox - kx.pos, kx.P00 + R
        yy, sy = zy + oy - ky.pos, ky.P00 + R
        dx2, dy2 = yx * yx / sx, yy * yy / sy
        d2 = dx2 + dy2
        lim = self.position_limit_m
        if (d2 > self.gate_sigma * self.gate_sigma or not (-lim <= zx <= lim and -lim <= zy <= lim)
                or not d2 >= 0.0):
            return self._reject(now, t_new, zx, zy)
        # manoeuvre: an innovation beyond MANEUVER_SIGMA (inside the gate) means the model
        # missed something, typically a kick: a velocity jump dv some time T ago, seen now as
        # y ~ dv T.  Its covariance sigma^2 [[T^2, T], [T, 1]] with sigma ~ |y| / T couples
        # the position innovation into the velocity (dv ~ y / T) in this very update.
        # Only the excess over the threshold is blamed on a kick: noise that barely crosses
        # it adds almost nothing, a real kick (|y| >> threshold) nearly all of y / T.
        k2 = MANEUVER_SIGMA * MANEUVER_SIGMA
        if dx2 > k2 or dy2 > k2:
            T = MANEUVER_AGE_S
            ex = abs(yx) - MANEUVER_SIGMA * math.sqrt(sx)
            ey = abs(yy) - MANEUVER_SIGMA * math.sqrt(sy)
            qx = ex * ex / (T * T) if dx2 > k2 else 0.0
            qy = ey * ey / (T * T) if dy2 > k2 else 0.0
            kx.add_noise(qx * T * T, qx * T, qx)
            ky.add_noise(qy * T * T, qy * T, qy)
            self.maneuvers += 1
            if self.trace is not None:
                self.trace.append(("noise", (qx * T * T, qx * T, qx), (qy * T * T, qy * T, qy),
                                   (kx.x_prior, kx.P_prior), (ky.x_prior, ky.P_prior)))
        if self.cell_model:
            # the grid says "in this cell": moment-matched truncated-Gaussian update
            w = self.cell_half_width_m
            mx = kx.cell_measurement(zx + ox, w)
            my = ky.cell_measurement(zy + oy, w)
            if mx is None:
                kx.skip_update()
            else:
                kx.update(mx[0], mx[1])
            if my is None:
                ky.skip_update()
            else:
                ky.update(my[0], my[1])
        else:
            mx, my = (zx + ox, self.R), (zy + oy, self.R)
            kx.update(zx + ox)
            ky.update(zy + oy)
        if self.trace is not None:
            self.trace.append(("update", mx, my, _snapshot(kx, mx is not None),
                               _snapshot(ky, my is not None)))
        if not (kx.is_finite() and ky.is_finite()):
            # numerically broken (cannot happen with sane config, but never propagate NaN)
            self._start(now, t_new, zx, zy, 0.0, 0.0, INITIAL_VELOCITY_STD_M_S ** 2)
            self.status = FrameStatus.INITIALIZED
            return self.status
        self.accepted += 1
        self.consecutive_rejected = 0
        self.consistent_frames += 1
        if self._rejected:
            self._rejected.clear()
        self.status = FrameStatus.ACCEPTED
        return self.status

    def _sync_clock(self, now: float, t_sensor: float) -> None:
        if not now - now == 0.0:      # not finite
            return
        # a frame arrives no earlier than `latency` after its scan: this is a lower bound
        sample = t_sensor + self.latency_s - now
        off = self._offset
        if off is None or sample < off - CLOCK_RESYNC_S:
            # first frame, or the host clock stepped: commands planned on the old mapping
            # are void (the servo-angle model itself lives on sensor time and stays)
            self._offset = sample
            self._sched.clear()
            if off is None:
                self._t_act = t_sensor
        else:
            decayed = off - CLOCK_DRIFT_PPM * 1e-6 * max(0.0, now - self._offset_host_t)
            self._offset = sample if sample > decayed else decayed
        self._offset_host_t = now

    def _predict(self, t1: float) -> None:
        """Predict both filters from ``t_filter`` to ``t1`` through the servo-angle model."""
        dt = t1 - self.t_filter
        if self._t_act < self.t_filter:
            self._advance_actuator(self.t_filter)
        kx, ky = self.kx, self.ky
        # friction acts on the velocity relative to the plate, x' = xi' - r theta'
        fx, fy = friction_phi_2d(kx.vel - self._oxd, ky.vel - self._oyd, self.model)
        mx, my = self._advance_actuator(t1)
        # u = forward_model(mean angle, x'): the acceleration of xi the model expects (m/s^2)
        ainv = self._ainv
        ux = (mx - fx) * ainv
        uy = (my - fy) * ainv
        kx.predict(dt, ux, self.accel_var)
        ky.predict(dt, uy, self.accel_var)
        self.t_filter = t1
        if self.trace is not None:
            self.trace.append(("predict", dt, ux, uy, self.accel_var,
                               (kx.x_prior, kx.P_prior), (ky.x_prior, ky.P_prior)))

    def _skip(self) -> None:
        self.kx.skip_update()
        self.ky.skip_update()
        if self.trace is not None:
            self.trace.append(("skip",))

    def _start(self, now: float, t: float, zx: float, zy: float, vx: float, vy: float,
               v_var: float) -> None:
        if self._t_act < t:
            self._advance_actuator(t)
        self.kx.initialize(zx + self._ox, vx + self._oxd, self.R, v_var)
        self.ky.initialize(zy + self._oy, vy + self._oyd, self.R, v_var)
        self.t_filter = t
        self.initialized = True
        self.lost = False
        self.lost_reason = ""
        self.consecutive_missing = 0
        self.consecutive_rejected = 0
        self.consistent_frames = 1
        self._rejected = []
        self._host_valid = now
        if self.trace is not None:
            self.trace.append(("init", self.kx.pos, self.ky.pos, self.kx.vel, self.ky.vel,
                               self.R, v_var))

    def _reject(self, now: float, t: float, zx: float, zy: float) -> str:
        self._skip()
        self.outliers += 1
        self.consecutive_rejected += 1
        self.consistent_frames = 0
        lim = self.position_limit_m
        if -lim <= zx <= lim and -lim <= zy <= lim:
            rej = self._rejected
            rej.append((t, zx, zy))
            if len(rej) > REACQUIRE_FRAMES:
                del rej[0]
            if len(rej) == REACQUIRE_FRAMES and self._consistent(rej):
                (t0, x0, y0), (t2, x2, y2) = rej[0], rej[-1]
                span = t2 - t0
                vx, vy = (x2 - x0) / span, (y2 - y0) / span
                self._start(now, t, zx, zy, vx, vy, 2.0 * self.R / (span * span))
                self.reacquisitions += 1
                self.status = FrameStatus.REACQUIRED
                return self.status
        if self.consecutive_rejected >= self.lost_after_rejected:
            self._lose(f"{self.consecutive_rejected} outlier frames in a row")
        self.status = FrameStatus.REJECTED
        return self.status

    def _consistent(self, rej: list) -> bool:
        """Do the rejected frames lie on one plausible constant-velocity line?"""
        (t0, x0, y0), (t2, x2, y2) = rej[0], rej[-1]
        span = t2 - t0
        if not span > 0.0:
            return False
        vx, vy = (x2 - x0) / span, (y2 - y0) / span
        if vx * vx + vy * vy > MAX_BALL_SPEED_M_S ** 2:
            return False
        tol = 2.0 * self.pitch_m
        for t, x, y in rej[1:-1]:
            if abs(x - (x0 + vx * (t - t0))) > tol or abs(y - (y0 + vy * (t - t0))) > tol:
                return False
        return True

    def _explicit_missing(self, now: float, why: str) -> str:
        self.missing += 1
        self.consecutive_missing += 1
        self.consistent_frames = 0
        self.z_x = self.z_y = math.nan
        if self.initialized and self.consecutive_missing >= self.lost_after_missing:
            self._lose(f"{why}: {self.consecutive_missing} frames in a row")
        self.status = FrameStatus.MISSING
        return self.status

    def _no_frame(self, now: float) -> str:
        self.z_x = self.z_y = math.nan
        self.status = FrameStatus.NONE
        if self.initialized and not self.lost and self._host_valid is not None:
            silent = now - self._host_valid
            if silent > (self.lost_after_missing + 0.5) * self.scan_period_s:
                self._lose(f"no ball frame for {silent * 1e3:.0f} ms")
        return self.status

    def _lose(self, reason: str) -> None:
        if not self.lost:
            self.lost = True
            self.lost_reason = reason

    # ------------------------------------------------------------------ prediction
    def predict_ahead(self, now: float) -> tuple[float, float, float, float]:
        """``(x, vx, y, vy)`` predicted for the moment a command issued at host time ``now``
        takes effect (m, m/s, relative to the plate): the last estimate run forward through
        the model and the commands already sent.  Does not change the filter.  NaN when not
        tracking.  The rolling-centre prediction is kept in :attr:`predicted_xi`.

        Friction is evaluated once, at the start of the horizon (15 ms on the reference rig:
        the velocity cannot change enough to matter)."""
        off = self._offset
        if not self.initialized or off is None or not now - now == 0.0:
            return (math.nan, math.nan, math.nan, math.nan)
        t = self.t_filter
        t_target = now + off + self.actuator_delay_s
        if t_target - t > MAX_GAP_S:
            t_target = t + MAX_GAP_S
        if self._t_act < t:
            self._advance_actuator(t)
        kx, ky = self.kx, self.ky
        x, vx, y, vy = kx.pos, kx.vel, ky.pos, ky.vel          # xi, xi'
        px, py, cx, cy = self._act_x, self._act_y, self._cmd_x, self._cmd_y
        ainv = self._ainv
        tau = self.servo_tau_s
        # friction on the velocity relative to the plate, as an acceleration (m/s^2)
        fx, fy = friction_phi_2d(vx - self._oxd, vy - self._oyd, self.model)
        fx *= ainv
        fy *= ainv
        sched = self._sched
        n = len(sched)
        i = 0
        while t_target > t:
            if i < n:
                tb, ncx, ncy = sched[i]
                if tb >= t_target:
                    tb = t_target
                    i = n
            else:
                tb = t_target
            h = tb - t
            if h > 0.0:
                hh = 0.5 * h * h
                if tau > 0.0:
                    # exact lag: phi(s) = c + (p - c) e^{-s/tau};
                    # int_0^h phi = c h + (p - c) k1, int_0^h (h - s) phi = c h^2/2 + (p - c) k2
                    e = -math.expm1(-h / tau)
                    k1 = tau * e
                    k2 = tau * (h - k1)
                    dx, dy = px - cx, py - cy
                    # xi'' = (phi - friction_phi(x')) / alpha
                    x += vx * h + (cx * hh + dx * k2) * ainv - fx * hh
                    y += vy * h + (cy * hh + dy * k2) * ainv - fy * hh
                    vx += (cx * h + dx * k1) * ainv - fx * h
                    vy += (cy * h + dy * k1) * ainv - fy * h
                    px -= dx * e
                    py -= dy * e
                else:
                    x += vx * h + (cx * ainv - fx) * hh
                    y += vy * h + (cy * ainv - fy) * hh
                    vx += (cx * ainv - fx) * h
                    vy += (cy * ainv - fy) * h
                    px, py = cx, cy
            t = tb
            if i < n:
                cx, cy = ncx, ncy
                if tau <= 0.0:
                    px, py = cx, cy
                i += 1
        self.predicted_xi = (x, vx, y, vy)
        rb = self._rb
        if rb == 0.0:
            return (x, vx, y, vy)
        # back to the ball relative to the plate: x = xi - r theta, x' = xi' - r theta'
        rp, d, dd, rp2, kr = self._rp, self._d, self._dd, self._rp2, self._krate
        return (x - rb * math.atan(rp * px / d), vx - kr * (cx - px) / (dd + rp2 * px * px),
                y - rb * math.atan(rp * py / d), vy - kr * (cy - py) / (dd + rp2 * py * py))
