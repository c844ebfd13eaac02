r"""Ball state estimation: one Kalman filter per axis, driven by the commanded servo angle.

Model (per axis, state ``[xi, xi']``, the grid measures ``x = xi - r_ball theta``)
-------------------------------------------------------------------------------
The filter's coordinate is the *rolling centre* ``xi = x + r_ball theta(phi)``: tilting the
plate by ``theta`` rolls it under the ball, which moves the ball by ``-r_ball theta``
relative to the plate (the ``-r theta''`` term of :func:`~balancer_daemon.model.axis_acceleration`;
a zero pair at ``+-sqrt(5 g / 7 r_ball)``).  ``xi`` obeys the still-plate forward model
exactly, so between two instants

    xi_k+1 = F xi_k + B u_k + w_k,   F = [[1, dt], [0, 1]],  B = [[dt^2/2], [dt]]
    u_k    = forward_model(mean servo angle over the step, x'_k)            (m/s^2)
             + plate_rate_accel(x_k, servo angle, its rate)        (plate_rate_model)
             + b_k, a slow acceleration bias (:mod:`.bias`, the controller cancels it)
    w_k ~ N(0, Q),  Q = Q_discrete_white_noise(2, dt, process_accel_std^2)
    z_k + r_ball theta_k = H xi_k + v_k,   H = [1, 0],  R = pitch^2/12 + measurement_std^2

with friction (:func:`~balancer_daemon.model.friction_phi_2d`) acting along the 2-D velocity
relative to the plate, and (``estimator.plate_rate_model``) the turning plate flinging the
ball away from its hinge (:func:`~balancer_daemon.model.plate_rate_accel`, centrifugal,
with the servo model's rate over ``PLATE_RATE_WINDOW_S``; docs/MOTION.md §5).  The servo angle in effect comes from the
:class:`~.servo_model.ServoCommandModel` fed by :meth:`BallEstimator.command`, so the
estimate does not lag behind a moving plate: the filter only has to correct what the model
gets wrong (``Q``).

The parts, composed here
------------------------
* :class:`~.sensor_clock.SensorClock`: frame timestamps and the host/firmware offset;
* :class:`~.servo_model.ServoCommandModel`: the servo angle from the commands sent;
* :class:`~.process_model.ProcessModel`: ``u_k`` above, and the rolling offsets ``xi - x``;
* two :class:`~.kalman.AxisKalman` filters, run in step by a :class:`~.filters.FilterPair`;
* the measurement update, a strategy named by ``estimator.measurement_model``
  (:mod:`.measurement`);
* :class:`~.track.TrackPolicy`: gating, re-acquisition, ball loss;
* :class:`~.predictor.DeadTimePredictor`: the state when a command issued now takes effect.

Timing: a frame that is missing (a gap in the sensor timeline, ball-absent, NaN) is a
predict-only step; the next good frame is predicted across the gap one scan at a time.
Optional manoeuvre noise (:data:`MANEUVER_SIGMA`, off by default) widens the covariance as
for a velocity jump when an innovation is large but inside the gate.

Trace: when :attr:`BallEstimator.trace` is a list, every filter operation is appended to
it, with what it produced, so a test can replay it through filterpy (the entries:
:mod:`.filters`).

Units: SI (m, m/s, m/s^2, s, rad).  No numpy on this path.
"""

from __future__ import annotations

import math
from operator import attrgetter

from ..model import InverseModel, RigParams
from . import maneuver as _mv
from .filters import FilterPair
from .kalman import measurement_variance
from .learners import OnlineLearners
from .maneuver import MANEUVER_AGE_S, MANEUVER_SIGMA, maneuver_noise
from .measurement import measurement_from_config
from .plate_rate import PLATE_RATE_WINDOW_S
from .predictor import DeadTimePredictor
from .process_model import ProcessModel
from .sensor_clock import SensorClock
from .timing import EstimatorTiming
from .track import ACQUIRE_FRAMES, FrameStatus, TrackPolicy

__all__ = ["BallEstimator", "ROLLING_GEOMETRY", "MAX_GAP_S", "INITIAL_VELOCITY_STD_M_S",
           "MANEUVER_SIGMA", "MANEUVER_AGE_S", "maneuver_noise", "PLATE_RATE_WINDOW_S"]

#: Model the rolling geometry: the filter runs on the rolling centre ``xi = x + r theta``,
#: whose acceleration is the still-plate forward model exactly.  Without it the model misses
#: the zero pair at ``+-sqrt(5 g / (7 r))``.
ROLLING_GEOMETRY = True
#: Gap in the sensor timeline beyond which the filter restarts from the new frame.
MAX_GAP_S = 0.25
#: Standard deviation of the velocity when the filter starts on a first frame, m/s.
INITIAL_VELOCITY_STD_M_S = 0.1

# Enum members as module constants: reading a member off the Enum class is several times
# slower than a global on this per-tick path.
_NONE, _MISSING, _LATE = FrameStatus.NONE, FrameStatus.MISSING, FrameStatus.LATE
_INITIALIZED, _ACCEPTED = FrameStatus.INITIALIZED, FrameStatus.ACCEPTED
_REJECTED, _REACQUIRED = FrameStatus.REJECTED, FrameStatus.REACQUIRED


#: Attributes of :class:`~.track.TrackPolicy` that :class:`BallEstimator` exposes read-only.
_TRACK_FIGURES = ("gate_sigma", "lost_after_missing", "lost_after_rejected", "outliers",
                  "missing", "late", "reacquisitions", "accepted", "consecutive_missing",
                  "consecutive_rejected", "consistent_frames", "lost", "lost_reason")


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
    clock, servo, process_model, measurement, track, predictor, learners
        The parts (see the module doc); ``measurement_model`` is the strategy's name.
    R, accel_var : float
        Measurement variance (m^2) and process noise variance ((m/s^2)^2).
    timing : EstimatorTiming
        Also as ``scan_period_s``, ``latency_s``, ``dead_time_s``, ``actuator_delay_s``
        (when a command takes effect after it is issued) and ``servo_tau_s``.
    outliers, missing, late, reacquisitions, accepted, lost, lost_reason, ...
        The track's counters and runs, read-only (:class:`~.track.TrackPolicy`).
    status : FrameStatus
        What the last processed frame did.
    z_x, z_y : float
        Last measurement (m), NaN when the last frame had none.
    filters : FilterPair
        Runs ``kx`` and ``ky`` in step; its ``trace`` (a list: every filter operation is
        appended, see the module doc) and ``maneuvers`` (covariance inflations on a large
        innovation) also as attributes of the estimator.
    """

    def __init__(self, cfg, model: InverseModel | None = None):
        est, sen = cfg.estimator, cfg.sensor
        self.params = p = RigParams.from_config(cfg)
        self.model = model if model is not None else InverseModel.from_params(p)
        self.R = measurement_variance(sen.pitch_m, est.measurement_std_m)
        self.accel_var = est.process_accel_std_m_s2 ** 2
        # (no more than 30 instance attributes: beyond that CPython's key-sharing dict, and
        # with it the fast attribute access on the per-tick path, is lost)
        self.timing = tm = EstimatorTiming.from_config(cfg)
        self.scan_period_s = tm.scan_period_s
        self.actuator_delay_s = tm.actuator_delay_s
        # rolling geometry: the ball centre relative to the plate is x = xi - r_ball theta(phi);
        # the turning plate flings the ball from its hinge (model.plate_rate_accel) if modelled
        self.process_model = pm = ProcessModel.for_rig(
            p, self.model, tm.servo_tau_s, rolling=ROLLING_GEOMETRY,
            plate_rate=bool(getattr(est, "plate_rate_model", True)))
        self.servo, self.rolling = pm.servo, pm.rolling
        self.measurement = measurement_from_config(cfg, self.R)   # (the strategy, its cell)
        self.track = TrackPolicy.from_config(cfg)
        self.clock = SensorClock(tm.latency_s)
        self.predictor = DeadTimePredictor(self.servo, self.model, self.rolling, MAX_GAP_S)
        # what is learnt online (learners.py): undeclared sensor noise, a slow acceleration
        # the model misses, the dead time beyond the believed one (it moves actuator_delay_s)
        self.learners = lr = OnlineLearners.from_config(cfg, self.model.alpha,
                                                        tm.actuator_delay_s, self.R)
        self.noise, self.bias, self.delay = lr.noise, lr.bias, lr.delay
        # their per-tick entries (None: off)
        self._observe_noise, self._bias_on = lr.observe, lr.bias_on
        self.filters = fl = FilterPair(self.R)
        self.kx, self.ky = fl.kx, fl.ky
        self.reset_all()

    latency_s = property(attrgetter("timing.latency_s"))
    dead_time_s = property(attrgetter("timing.dead_time_s"))
    servo_tau_s = property(attrgetter("timing.servo_tau_s"))
    measurement_model = property(attrgetter("measurement.name"))
    maneuvers = property(attrgetter("filters.maneuvers"))
    trace = property(attrgetter("filters.trace"),
                     lambda self, log: setattr(self.filters, "trace", log))
    offset_s = property(attrgetter("clock.offset_s"), doc="``sensor - host`` time (s) or None")

    # ------------------------------------------------------------------ lifecycle
    def reset_all(self) -> None:
        """Forget everything but the totals: ball, sensor clock, servo model, command history
        (link down, firmware reset)."""
        self.clock.reset()
        self.process_model.reset()
        self.reset()

    def reset(self, reason: str = "") -> None:
        """Forget the ball (ball lost, or a new ball): keep clock sync and the servo model."""
        self.initialized = False
        self.t_filter = 0.0
        self.track.reset(reason)
        self.status = _NONE
        self.z_x = self.z_y = math.nan
        self.predicted_xi = (math.nan, math.nan, math.nan, math.nan)

    @property
    def acquired(self) -> bool:
        """Tracking a ball with enough consistent frames to control it."""
        tr = self.track
        return self.initialized and not tr.lost and tr.consistent_frames >= ACQUIRE_FRAMES

    @property
    def state(self) -> tuple[float, float, float, float]:
        """Filtered ``(x, vx, y, vy)`` of the ball relative to the plate at the last
        measurement (NaN before any): ``x = xi - r theta``, ``x' = xi' - r theta'``."""
        if not self.initialized:
            return (math.nan, math.nan, math.nan, math.nan)
        kx, ky, pm = self.kx, self.ky, self.process_model
        return (kx.pos - pm.ox, kx.vel - pm.oxd, ky.pos - pm.oy, ky.vel - pm.oyd)

    # ------------------------------------------------------------------ commands
    def command(self, now: float, phi_x: float, phi_y: float) -> None:
        """The command sent at host time ``now`` (rad): it takes effect ``actuator_delay_s``
        later; the servo-angle model follows it from then on."""
        if not (now - now == 0.0 and phi_x - phi_x == 0.0 and phi_y - phi_y == 0.0):   # finite
            return
        off = self.clock.offset_s
        if off is None:
            # no sensor time yet: nothing to schedule against; assume the servo got there
            self.process_model.command(None, phi_x, phi_y)
        elif self.servo.plan(now + off + self.actuator_delay_s, phi_x, phi_y):
            # process_model.command, inlined (per tick): in effect at once, new offsets
            self.process_model.refresh()

    # ------------------------------------------------------------------ frames
    def process(self, now: float, frame) -> FrameStatus:
        """Take this tick's newest frame (or None) at host time ``now``.

        Never raises on bad input: a frame that cannot be used is counted and skipped.

        Returns
        -------
        FrameStatus
            Also kept in :attr:`status`.
        """
        if frame is None:
            self.z_x = self.z_y = math.nan
            self.track.silence(now, self.initialized)
            self.status = _NONE
            return _NONE
        # ---- sensor timeline
        clock = self.clock
        got = clock.receive(now, frame)
        if got is None:
            return self._missing("unreadable frame")
        t_new, zx, zy, present = got
        track = self.track
        if t_new is None:
            track.late_frame()
            self.status = _LATE
            self.z_x = self.z_y = math.nan
            return _LATE
        if clock.restarted:             # first frame, or the host clock stepped
            self.process_model.clock_restarted(t_new, clock.first)
        # scans missing from the timeline: int(g) - 1 of them, int() only when there are some
        period = self.scan_period_s
        g = (t_new - clock.prev_t_s) / period + 0.5
        if g >= 2.0:
            track.gap(int(g) - 1)
        usable = present and zx - zx == 0.0 and zy - zy == 0.0
        observe = self._observe_noise           # None: the noise observer is off
        if usable and observe is not None and observe(zx, zy):
            # a new noise figure: R and the cell follow it
            self.R = self.learners.retune(self.kx, self.ky, self.measurement)
        since_s = t_new - self.t_filter          # since the filter's last frame
        if self.initialized and since_s > MAX_GAP_S:
            # too long without a frame to trust the prediction: start afresh (or wait)
            self.initialized = False
            track.consistent_frames = 0
        if not self.initialized:
            self.process_model.advance(t_new)   # keep the servo-angle model in step
            if not usable:
                return self._missing("ball absent" if not present else "NaN position")
            self.z_x, self.z_y = zx, zy
            self._start(now, t_new, zx, zy, 0.0, 0.0, INITIAL_VELOCITY_STD_M_S ** 2)
            self.status = _INITIALIZED
            return _INITIALIZED
        # ---- predict across missing scans one at a time, then to this frame
        while t_new - self.t_filter > 1.5 * period:
            self._predict(self.t_filter + period)
            self.filters.skip()
        self._predict(t_new)
        if not usable:
            # a frame without a ball: predict-only
            self.filters.skip()
            if not present:
                # the grid sees no ball at all while tracking (lifted off, fallen off): lost
                # at once, not after a run of such frames
                return self._missing("ball absent (the grid sees no ball)", absent=True)
            return self._missing("NaN position")
        self.z_x, self.z_y = zx, zy
        # ---- gate:  y = z - H x,  S = H P H' + R  (on the rolling centre xi = x + r theta)
        pm = self.process_model
        kx, ky = self.kx, self.ky
        R = self.R
        zox, zoy = zx + pm.ox, zy + pm.oy          # the reading on the rolling centre
        yx, sx = zox - kx.pos, kx.P00 + R
        yy, sy = zoy - ky.pos, ky.P00 + R
        dx2, dy2 = yx * yx / sx, yy * yy / sy
        # (admitted: counted as accepted, so the run before this frame is one shorter)
        if not track.admit(now, dx2 + dy2, zx, zy):
            return self._reject(now, t_new, zx, zy)
        fl = self.filters
        k2 = _mv.MANEUVER_SIGMA * _mv.MANEUVER_SIGMA      # (read through the module: patchable)
        if dx2 > k2 or dy2 > k2:
            fl.widen(yx, sx, yy, sy, dx2 > k2, dy2 > k2)
        vx0, vy0 = kx.vel, ky.vel
        used = fl.update(self.measurement, zox, zoy)
        if used is None:
            # numerically broken (cannot happen with sane config, but never propagate NaN)
            track.retract()
            self._start(now, t_new, zx, zy, 0.0, 0.0, INITIAL_VELOCITY_STD_M_S ** 2)
            self.status = _INITIALIZED
            return _INITIALIZED
        if self.delay is not None:
            # learn from a tracked ball's innovations, not from a manoeuvre's
            calm = track.consistent_frames > ACQUIRE_FRAMES and dx2 <= k2 and dy2 <= k2
            self.actuator_delay_s = (self.timing.actuator_delay_s
                                     + self.learners.delay_updated(kx, ky, yx, yy, used, calm))
        b = self._bias_on                       # None: the bias observer is off
        if b is not None and track.consistent_frames > ACQUIRE_FRAMES:
            vx, vy = kx.vel, ky.vel
            b.learn(vx - vx0, vy - vy0, vx, vy)
        self.status = _ACCEPTED
        return _ACCEPTED

    def _predict(self, t1: float) -> None:
        """Predict both filters from ``t_filter`` to ``t1`` through the process model."""
        t0 = self.t_filter
        dt = t1 - t0
        kx, ky = self.kx, self.ky
        ux, uy = self.process_model.accel(t0, t1, kx.pos, kx.vel, ky.pos, ky.vel)
        # plus the slow acceleration the model misses (bias.py)
        b = self._bias_on
        if b is not None:       # (off: the bias is 0, nothing to add)
            ux += b.x
            uy += b.y
        self.filters.predict(dt, ux, uy, self.accel_var)
        self.t_filter = t1
        if self.delay is not None:
            s = self.servo
            self.delay.predicted(dt, s.px, s.py, kx.vel, ky.vel)

    @property
    def plate_rate_model(self) -> bool:
        """The process model includes the plate's rotation (``estimator.plate_rate_model``)."""
        return self.process_model.plate is not None

    def _start(self, now: float, t: float, zx: float, zy: float, vx: float, vy: float,
               v_var: float) -> None:
        pm = self.process_model
        pm.catch_up(t)
        self.filters.start(zx + pm.ox, vx + pm.oxd, zy + pm.oy, vy + pm.oyd, self.R, v_var)
        self.t_filter = t
        self.initialized = True
        self.track.started(now)
        if self.delay is not None:
            self.delay.restart()

    def _reject(self, now: float, t: float, zx: float, zy: float) -> FrameStatus:
        self.filters.skip()
        again = self.track.reject(t, zx, zy)
        if again is not None:
            vx, vy, span = again
            self._start(now, t, zx, zy, vx, vy, 2.0 * self.R / (span * span))
            self.status = _REACQUIRED
            return self.status
        self.status = _REJECTED
        return self.status

    def _missing(self, why: str, absent: bool = False) -> FrameStatus:
        self.track.missing_frame(why, self.initialized, absent)
        self.z_x = self.z_y = math.nan
        self.status = _MISSING
        return self.status

    # ------------------------------------------------------------------ prediction
    def predict_ahead(self, now: float) -> tuple[float, float, float, float]:
        """``(x, vx, y, vy)`` predicted for the moment a command issued at host time ``now``
        takes effect (m, m/s, relative to the plate): the last estimate run forward by the
        :attr:`predictor` through the commands already sent.  Does not change the filter.
        NaN when not tracking.  The rolling-centre prediction is kept in
        :attr:`predicted_xi`."""
        off = self.clock.offset_s
        if not self.initialized or off is None or not now - now == 0.0:
            return (math.nan, math.nan, math.nan, math.nan)
        t = self.t_filter
        pm = self.process_model
        if pm.servo.t < t:          # pm.catch_up(t), without the call when it is not behind
            pm.advance(t)
        kx, ky = self.kx, self.ky
        pr = self.predictor
        # friction at the filter's state, through the process model, which keeps it for the
        # next predict step (it starts from this state)
        fx, fy = pm.friction(kx.vel, ky.vel)
        b = self._bias_on                       # None: the bias observer is off
        if b is not None:
            ball = pr.across(t, now + off + self.actuator_delay_s, kx, ky, fx, fy, b.x, b.y)
        else:
            ball = pr.across(t, now + off + self.actuator_delay_s, kx, ky, fx, fy)
        self.predicted_xi = pr.xi
        return ball


# The track's figures, readable on the estimator too (C-level getters: telemetry reads some
# every tick).
for _name in _TRACK_FIGURES:
    setattr(BallEstimator, _name, property(attrgetter("track." + _name)))
del _name
