r"""A per-axis model of the loop the daemon runs, fast enough to search for delay margins.

Why a model of its own
----------------------
The linear model of :mod:`.design` (Pade delays, the observer's continuous equivalent)
gives a *stability* margin: the extra dead time at which the linearised loop diverges.
The lock-step simulation loses a moving ball for another reason: a planned move or a
released ball is lost when its first swing reaches the plate's edge, long before the loop
is unstable.  Dead time the estimator does not know about makes the feedforward late and
the prediction wrong; the feedback, already near the slew limit on a move planned at the
rig's limits, cannot catch up; the estimator's cell update and gate, the re-planner (which
re-plans a lagging move slower, from a ball that is already fast) and the plate-rate model
decide how far the first swing goes.  What decides the loss is the *amplitude*, so its
model must carry the move, the limits, the cells and the loop's own logic.  This module
integrates one axis of the loop on a fine time grid, with those parts and their real
timing, and nothing of the wire protocol:

* plant: the per-axis equations of motion (:func:`~.model.axis_acceleration`: gravity
  through the linkage, the plate's turning, friction) of the rolling centre
  ``xi = x + r_ball theta``; lost past ``|x| > L/2``;
* firmware and servo (:mod:`.sim.firmware`, :mod:`.sim.servo`): the SERVO frame reaches
  the firmware after the BALL and SERVO frames' wire time; the firmware's output slews
  toward it at ``servo.slew_max_rad_s``, updated at its scans and on each SERVO frame, and
  is written to the servo ``servo.dead_time_s`` later (the true one: the model's
  ``extra_dead_s`` on top of the configured); the servo takes it at its next PWM edge
  unless within the deadband, then follows with the first-order lag and the slew limit;
* sensor: every scan, the cell centre ``(floor(x / pitch) + 1/2) pitch`` of the ball one
  ``latency_scans`` earlier (``x`` itself on a beam);
* estimator: the daemon's own per-axis filter (:class:`~.estimator.kalman.AxisKalman`)
  with its measurement update (``estimator.measurement_model``, the cell update
  included), gate and re-acquisition (:class:`~.estimator.track.TrackPolicy`; a ball
  given up counts as lost), in the rolling-centre coordinate, driven by its servo-command
  model (commands take effect ``actuator_delay_s`` after issue, lag
  ``servo.time_constant_s``), friction and the plate's fling
  (``estimator.plate_rate_model``); the dead-time predictor runs the estimate across the
  *believed* horizon and returns the velocity relative to the plate;
* controller: the daemon's :class:`~.controller.AxisPID` (setpoint weight, integral zone
  and clamp, anti-windup) with the angle and slew clamps of :class:`~.controller.Controller`,
  the friction feedforward, the reference read as :class:`~.loop.ControlLoop` reads it
  (on the host's clock, previewed by the actuator delay, the feedforward one servo lag
  later through :func:`~.model.feedforward_accel`) and its :class:`~.recovery.Replanner`.

Left out (measured not to move the moved ball's margin, or absent on one axis): the kick
recovery, the bias observer, the deadband compensator and dither, the other axis.  The
estimator's dead time is the configured belief: an online dead-time observer, if the
daemon has one, is not modelled (off).

Plain floats.  Nothing here is on the daemon's path.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

from .controller import AxisPID
from .reference import move_end
from .recovery import Replanner
from .trajectories import planning_limits
from .estimator import EstimatorTiming, make_measurement_model, measurement_variance
from .estimator.kalman import AxisKalman
from .estimator.measurement import cell_half_width
from .estimator.plate_rate import PLATE_RATE_WINDOW_S
from .estimator.track import TrackPolicy
from .model import (InverseModel, RigParams, axis_acceleration, feedforward_accel, linkage_tilt,
                    forward_model, per_axis, plate_rate_accel)

__all__ = ["AxisLoop", "AxisRun", "Limits", "first_loss_s", "moved_delay_margins_s",
           "step_scenario_at", "step_phases_s", "STEP_PHASES", "held_delay_margin_s", "BALL_FRAME_BYTES", "SERVO_FRAME_BYTES",
           "FINE_STEPS_PER_SCAN"]

#: Encoded sizes of the frames on the wire (firmware_protocol/PROTOCOL.md), bytes.
BALL_FRAME_BYTES = 23
SERVO_FRAME_BYTES = 17
#: Integration steps per sensor scan.
FINE_STEPS_PER_SCAN = 5
#: Start phases of the planned step across one PWM frame (:func:`moved_delay_margins_s`).
STEP_PHASES = 5


@dataclass(frozen=True)
class Limits:
    """Which of the rig's nonlinearities the model keeps (all by default).

    Attributes
    ----------
    angle, slew, deadband, cells : bool
        The servo's angle clamp (and the controller's ``limits.phi_max``), its slew limit
        (and the controller's ``limits.phidot_max``), the servo deadband, and the sensor's
        cells (off: the sensor reads the true position).
    """

    angle: bool = True
    slew: bool = True
    deadband: bool = True
    cells: bool = True


@dataclass
class AxisRun:
    """One run of :meth:`AxisLoop.run`.

    Attributes
    ----------
    lost_at_s : float or None
        When the ball's centre passed the plate's edge, s (None: kept).
    peak_m : float
        Largest ``|x|`` before that, m.
    t, x, phi : list of float
        Tick times (s), the true ball position at them (m) and the command of the tick
        (rad).
    """

    lost_at_s: float | None
    peak_m: float
    t: list
    x: list
    phi: list


class AxisLoop:
    """One axis of the daemon's loop on the rig of its config (see the module doc).

    Parameters
    ----------
    cfg : Config
        The daemon's config: what it believes, and the rig (the same file, as
        ``balancer design`` assumes).
    kp, ki, kd : float, optional
        Gains (1/s^2, 1/s^3, 1/s); default the config's.
    limits : Limits, optional
        The nonlinearities kept.
    lag_ratio : float
        True servo lag over the configured one.
    """

    def __init__(self, cfg, kp: float | None = None, ki: float | None = None,
                 kd: float | None = None, limits: Limits | None = None,
                 lag_ratio: float = 1.0):
        c = cfg.controller
        self.cfg = cfg
        self.kp = c.kp if kp is None else float(kp)
        self.ki = c.ki if ki is None else float(ki)
        self.kd = c.kd if kd is None else float(kd)
        self.limits = limits or Limits()
        self.p = RigParams.from_config(cfg)
        self.inverse = InverseModel.from_params(self.p)
        self.alpha = self.inverse.alpha
        self.timing = EstimatorTiming.from_config(cfg)
        self.tau_true = lag_ratio * sum(per_axis(cfg.servo.time_constant_s)) / 2.0
        sv, ser = cfg.servo, cfg.serial
        byte_s = 10.0 / ser.baudrate if cfg.sim.emulate_wire else 0.0
        # host -> firmware: the BALL frame up, the SERVO frame down, the adapter both ways
        self.wire_s = (BALL_FRAME_BYTES + SERVO_FRAME_BYTES) * byte_s + 2.0 * cfg.sim.usb_latency_s
        # the host ticks when the BALL frame has arrived: its clock (the reference's) is this
        # far ahead of the sensor time its estimator runs on (sensor_clock.py)
        self.host_lag_s = BALL_FRAME_BYTES * byte_s + cfg.sim.usb_latency_s
        self.dead_s = sv.dead_time_s

    # ------------------------------------------------------------------ one run

    def run(self, extra_dead_s: float, x0: float = 0.0, v0: float = 0.0, trajectory=None,
            duration_s: float = 4.0, axis: int = 0) -> AxisRun:
        """Simulate ``duration_s`` with ``extra_dead_s`` of dead time the daemon does not know.

        Parameters
        ----------
        extra_dead_s : float
            Unmodelled dead time, s.
        x0, v0 : float
            Ball at rest relative to the plate at ``x0`` (m) moving at ``v0`` (m/s); the
            loop is balancing from the start, as a ball acquired there.
        trajectory : Trajectory, optional
            Followed on this axis (``axis`` 0: x, 1: y); default: hold the centre.
        """
        sim = _Run(self, extra_dead_s, x0, v0, trajectory, axis)
        return sim.go(duration_s)


class _Rig:
    """The rig of one run on the fine grid (step ``h`` s): the firmware's output, the servo,
    the plant and the sensor's history (see the module doc)."""

    def __init__(self, m: AxisLoop, extra_dead_s: float, x0: float, v0: float, h: float):
        cfg, lim = m.cfg, m.limits
        self.p, self.h = m.p, h
        big = 1e9
        self.angle_max = cfg.servo.angle_max_rad if lim.angle else big
        self.slew = cfg.servo.slew_max_rad_s if lim.slew else big
        self.deadband = cfg.servo.deadband_rad if lim.deadband else 0.0
        self.pwm_steps = max(1, int(round(1.0 / (cfg.servo.pwm_rate_hz * h))))
        self.lag = math.exp(-h / m.tau_true) if m.tau_true > 0 else 0.0
        self.dead_s = m.dead_s + extra_dead_s
        # the firmware's output (sim.firmware): slews toward the host's target at the servo's
        # rate, updated at its events (scans) and on a SERVO frame, written to the servo
        # register the rig's dead time later
        self.fw_target = self.fw_out = self.fw_last = 0.0
        # the servo: its register (writes queued by fine step), PWM target and angle
        self.register = self.target = self.phi = 0.0
        self.before: dict[int, float] = {}
        self.after: dict[int, float] = {}
        self.j = 0
        # the ball: rolling centre xi and its velocity; x = xi - r theta
        self.xi, self.vxi, self.theta = x0, v0, 0.0
        self.x_hist: list[float] = [x0]

    def firmware(self, t: float) -> None:
        """The firmware's output at time ``t`` (s): moved toward its target by at most
        ``slew (t - t_last)``, written to the servo register the dead time later."""
        if t <= self.fw_last:
            return
        step = self.slew * (t - self.fw_last)
        self.fw_last = t
        e = self.fw_target - self.fw_out
        if e == 0.0:
            return
        self.fw_out += max(-step, min(step, e))
        tw = (t + self.dead_s) / self.h
        jw = round(tw)
        if abs(tw - jw) < 1e-6:
            if jw <= self.j:
                # at a step already integrated (its edge came first): the register now
                self.register = self.fw_out
            else:
                self.after[int(jw)] = self.fw_out
        else:
            self.before[int(math.ceil(tw))] = self.fw_out

    def servo_frame(self, t: float, phi: float) -> None:
        """A SERVO frame with ``phi`` (rad) reaches the firmware at ``t`` (s): its output so
        far toward the old target, then the new target (clamped)."""
        self.firmware(t)
        self.fw_target = max(-self.angle_max, min(self.angle_max, phi))

    def _servo_step(self, j: int) -> float:
        """Fine step ``j`` (from ``(j - 1) h`` to ``j h``): the servo moves toward its target
        (lag + slew), then the register writes and the PWM edge at the step's end; returns
        the servo's rate over the step (rad/s)."""
        # lag: phi -> target + (phi - target) e^{-h/tau}, the move limited to slew * h
        dphi = (self.target - self.phi) * (1.0 - self.lag)
        lim = self.slew * self.h
        dphi = max(-lim, min(lim, dphi))
        self.phi += dphi
        # a write strictly before the edge is taken by it; one at the edge's instant waits
        # a frame (sim.servo: the edge is processed first)
        if j in self.before:
            self.register = self.before.pop(j)
        if j % self.pwm_steps == 0 and abs(self.register - self.target) >= self.deadband:
            self.target = self.register
        if j in self.after:
            self.register = self.after.pop(j)
        return dphi / self.h

    def _acc(self, xi: float, vxi: float, phi: float, phidot: float) -> tuple[float, float]:
        p = self.p
        th, thd = linkage_tilt(phi, phidot, p.r_p, p.d)
        # x = xi - r theta, x' = xi' - r theta'
        return axis_acceleration(xi - p.r_ball * th, vxi - p.r_ball * thd, th, thd, 0.0, p), th

    def step(self) -> float:
        """One fine step of servo and plant; returns the ball's position after it (m).

        Heun's method on the rolling centre ``P = x' + r theta'`` (analysis._run_axis):
        ``P' = axis_acceleration(x, x', theta, theta', 0)`` -- gravity, the plate's turning,
        friction -- at both ends of the step.
        """
        self.j += 1
        h, phi0 = self.h, self.phi
        phidot = self._servo_step(self.j)
        a0, _th = self._acc(self.xi, self.vxi, phi0, phidot)
        a1, self.theta = self._acc(self.xi + self.vxi * h, self.vxi + a0 * h, self.phi, phidot)
        # xi(h) = xi + xi' h + (2 a0 + a1) h^2 / 6 ; xi'(h) = xi' + (a0 + a1) h / 2
        self.xi += self.vxi * h + (2.0 * a0 + a1) * h * h / 6.0
        self.vxi += 0.5 * (a0 + a1) * h
        x = self.xi - self.p.r_ball * self.theta
        self.x_hist.append(x)
        return x

    def read(self, j: int, lat_steps: int, pitch: float) -> float:
        """The sensor's reading at fine step ``j``: the ball ``lat_steps`` earlier (m)."""
        x = self.x_hist[max(0, j - lat_steps)]
        if pitch <= 0.0:
            return x
        # the IR grid (sim.ir_grid, beams at k pitch, a ball of r_ball = n pitch) reports the
        # centre of the cell the ball's centre is in, or the beam it sits exactly on
        q = x / pitch
        k = math.floor(q)
        return x if q == k else (k + 0.5) * pitch


class _Run:
    """One :meth:`AxisLoop.run`: the daemon's side (estimator, predictor, reference,
    controller) ticking once per scan on the :class:`_Rig`."""

    def __init__(self, m: AxisLoop, extra_dead_s: float, x0: float, v0: float, trajectory,
                 axis: int):
        cfg, lim, tm = m.cfg, m.limits, m.timing
        self.m = m
        self.scan = tm.scan_period_s
        self.h = self.scan / FINE_STEPS_PER_SCAN
        self.rig = _Rig(m, extra_dead_s, x0, v0, self.h)
        self.lat_steps = int(round(tm.latency_s / self.h))
        self.model_steps = int(round(tm.actuator_delay_s / self.h))
        self.traj, self.axis = trajectory, axis
        end = move_end(trajectory) if trajectory is not None else None
        # the move's end on this axis (the other axis at 0, where the model holds it)
        self.end = None if end is None else (end[axis], 0.0)
        self.replanner = Replanner(planning_limits(cfg))
        self.jerk = getattr(trajectory, "jerk", None)
        self.preview_s = tm.actuator_delay_s
        self.ff_lead_s = tm.servo_tau_s
        c = cfg.controller
        self.pid = AxisPID(m.kp, m.ki, m.kd, c.setpoint_weight, c.integral_limit_m_s2,
                           c.integral_zone_m, c.integral_settled_speed_m_s)
        self.ff_on = bool(c.feedforward)
        big = 1e9
        self.phi_max = cfg.limits.phi_max if lim.angle else big
        self.rate_step = cfg.limits.phidot_max * self.scan if lim.slew else big
        self.pitch = cfg.sensor.pitch_m if lim.cells else 0.0
        est = cfg.estimator
        R = measurement_variance(cfg.sensor.pitch_m, est.measurement_std_m)
        model = est.measurement_model if lim.cells else "gaussian"
        self.meas = make_measurement_model(model, R, cell_half_width(cfg.sensor.pitch_m,
                                                                     est.measurement_std_m))
        self.accel_var = est.process_accel_std_m_s2 ** 2
        self.fling_steps = (int(round(PLATE_RATE_WINDOW_S / self.h))
                            if getattr(est, "plate_rate_model", True) else 0)
        self.kf, self.kf_dummy = AxisKalman(R), AxisKalman(R)
        self.track = TrackPolicy(est.gate_sigma, 0.5 * cfg.rig.L + 2.0 * cfg.sensor.pitch_m,
                                 cfg.sensor.pitch_m, est.lost_after_missing,
                                 est.lost_after_rejected, self.scan)
        # kz: the rolling geometry's offset per rad of servo angle, x = xi - kz_phi phi
        p = m.p
        self.kz_phi = p.r_ball * p.r_p / p.d
        # the believed servo angle by fine step (the servo-command model), 0..model_steps
        self.phi_m: list[float] = [0.0] * (self.model_steps + 1)
        self.cmd = 0.0
        self.lag_m = math.exp(-self.h / tm.servo_tau_s) if tm.servo_tau_s > 0 else 0.0

    # ------------------------------------------------------------------ pieces

    def _extend_belief(self) -> None:
        """The servo-command model one scan further: the last command, lagged."""
        pm = self.phi_m
        a = self.lag_m
        for _ in range(FINE_STEPS_PER_SCAN):
            pm.append(self.cmd + (pm[-1] - self.cmd) * a)

    def _estimate(self, j: int, z: float, first: bool) -> tuple[float, float]:
        """Filter at the reading's time, then the prediction to ``j + model_steps``.

        ``phi_m[k]`` is the believed servo angle at fine step ``k``.
        """
        kf, pm, h, ainv = self.kf, self.phi_m, self.h, 1.0 / self.m.alpha
        s = max(0, j - self.lat_steps)       # fine index of the reading
        kz = self.kz_phi
        # the estimator's rolling-centre reading: xi = x + r theta(phi believed)
        zxi = z + kz * pm[s]
        if first:
            kf.initialize(zxi, 0.0, self.meas.R, 1.0)
            self.kf_dummy.initialize(0.0, 0.0, self.meas.R, 1.0)
        else:
            # the mean believed acceleration over the last scan
            lo = max(0, s - FINE_STEPS_PER_SCAN)
            # u = forward_model(mean angle, x'): the believed tilt less friction
            mean = sum(pm[lo:s]) / (s - lo) if s > lo else pm[s]
            u = forward_model(mean, self._rel_vel(kf.vel, lo), self.m.inverse)
            if self.fling_steps:
                # estimator.plate_rate_model: the plate's fling at the angle in effect, its
                # rate the secant over the estimator's window (plate_rate.PlateRateModel)
                w = self.fling_steps
                rate = (pm[lo] - pm[max(0, lo - w)]) / (w * h)
                u += plate_rate_accel(kf.pos - kz * pm[lo], 0.0, pm[lo], 0.0, rate, 0.0,
                                      self.m.p)[0]
            kf.predict(self.scan, u, self.accel_var)
            self.kf_dummy.predict(self.scan, 0.0, self.accel_var)
            self._update(kf, z, zxi, s * h)
        # predictor: xi(t1) = xi + xi' H + int (t1 - s) a_m ds over the believed horizon
        x, v = kf.pos, kf.vel
        end = j + self.model_steps
        # friction on the velocity at the reading, as a deceleration (predictor.py)
        f = self.m.inverse.friction_phi(self._rel_vel(v, s)) * ainv
        for k in range(s, end):
            a = pm[k] * ainv - f
            x += v * h + 0.5 * a * h * h
            v += a * h
        # back to the ball relative to the plate, x = xi - r theta, x' = xi' - r theta', the
        # believed servo rate phi' = (c - phi) / tau (rolling.offsets, small angle)
        tau = self.m.timing.servo_tau_s
        rate = (self.cmd - pm[end]) / tau if tau > 0.0 else 0.0
        return x - kz * pm[end], v - kz * rate

    def _rel_vel(self, v_xi: float, k: int) -> float:
        """The ball's velocity relative to the plate, ``x' = xi' - r theta'``, at fine step
        ``k`` of the believed servo angle (its rate a one-step difference, small angle)."""
        pm = self.phi_m
        return v_xi - self.kz_phi * (pm[k] - pm[k - 1]) / self.h if k > 0 else v_xi

    def _update(self, kf: AxisKalman, z: float, zxi: float, t: float) -> None:
        """The estimator's gate, re-acquisition and measurement update (ball.py, track.py)."""
        R = self.meas.R
        # the gate: y = z - H x, S = H P H' + R on the rolling centre
        y = zxi - kf.pos
        track = self.track
        if track.gated_out(t, y * y / (kf.P00 + R), z, 0.0):
            kf.skip_update()
            again = track.reject(t, z, 0.0)
            if again is not None:
                # consistent rejected readings: the filter restarts on them
                vx, _vy, span = again
                kf.initialize(zxi, vx, R, 2.0 * R / (span * span))
            return
        self.meas.update(kf, self.kf_dummy, zxi, 0.0)
        track.accept()

    def _reference(self, t: float, xp: float, vp: float) -> tuple[float, float, float]:
        """Position, velocity and feedforward acceleration to follow at tick time ``t``:
        as the loop reads them (previewed; the feedforward one servo lag later), through
        the loop's re-planner on a planned move."""
        if self.traj is None:
            return 0.0, 0.0, 0.0
        a = self.axis
        t_ref = t + self.m.host_lag_s + self.preview_s
        r = self.traj.sample(t_ref)
        ff = self.traj.sample(t_ref + self.ff_lead_s)
        acc = ff[4 + a]
        if self.jerk is not None:
            # the plate turns along the reference: the exact inverse asks for what the
            # rotation takes away (model.feedforward_accel), as the loop does
            acc = feedforward_accel(ff[a], 0.0, acc, 0.0, self.jerk(t_ref + self.ff_lead_s)[a],
                                    0.0, self.m.p, self.m.inverse)[0]
        ref = (r[a], 0.0, r[2 + a], 0.0, acc, 0.0)
        if self.end is not None:
            over = self.replanner.command(t_ref, self.ff_lead_s, (xp, vp, 0.0, 0.0), ref,
                                          self.end)
            if over is not None:
                ref = over
        return ref[0], ref[2], ref[4]

    # ------------------------------------------------------------------ the run

    def go(self, duration_s: float) -> AxisRun:
        n_scans = int(round(duration_s / self.scan))
        half = 0.5 * self.m.p.L
        rig = self.rig
        ts, xs, cmds = [], [], []
        peak = 0.0
        for k in range(n_scans):
            t = k * self.scan
            j = rig.j
            # the firmware's scan event, then the host's tick on its frame: read, estimate,
            # command
            rig.firmware(t)
            if k:
                # the last command takes effect model_steps after it was issued
                self._extend_belief()
            xp, vp = self._estimate(j, rig.read(j, self.lat_steps, self.pitch), k == 0)
            r, rd, ff = self._reference(t, xp, vp)
            last = self.cmd
            lo = max(-self.phi_max, last - self.rate_step)
            hi = min(self.phi_max, last + self.rate_step)
            # FF = r'' + friction_phi(x') / alpha (controller.Controller.update_values)
            ff += self.m.inverse.friction_phi(vp) / self.m.alpha
            self.cmd = self.pid.step(self.scan if k else 0.0, r, rd, ff if self.ff_on else 0.0,
                                     xp, vp, self.m.alpha, lo, hi)
            rig.servo_frame(t + self.m.wire_s, self.cmd)
            cmds.append(self.cmd)
            for _ in range(FINE_STEPS_PER_SCAN):
                x = rig.step()
            ts.append(t + self.scan)
            xs.append(x)
            if abs(x) > half or self.track.lost:
                # off the plate, or the estimator gave it up (the loop levels the plate)
                return AxisRun(t + self.scan, peak, ts, xs, cmds)
            peak = max(peak, abs(x))
        return AxisRun(None, peak, ts, xs, cmds)


# --------------------------------------------------------------------------- delay margins

def first_loss_s(lost, hi_s: float = 0.30, resolution_s: float = 0.0025) -> float:
    """The least dead time (s) at which ``lost(d)`` (0 if at 0; ``hi_s`` if never up to
    there): a scan upward in 10 ms steps finds the first loss (a loss is not monotonic in
    the dead time), then bisection between the last dead time kept and it, to
    ``resolution_s``.  :mod:`~.robustness` runs the same search on the lock-step
    simulation, so the two figures are comparable."""
    if lost(0.0):
        return 0.0
    lo, hi, d = 0.0, None, 0.01
    while d <= hi_s + 1e-12:
        if lost(d):
            hi = d
            break
        lo = d
        d += 0.01
    if hi is None:
        return hi_s
    while hi - lo > resolution_s:
        mid = 0.5 * (lo + hi)
        if lost(mid):
            hi = mid
        else:
            lo = mid
    return hi


def step_scenario_at(phase_s: float):
    """The registry's ``step`` scenario with its move starting ``phase_s`` later (s): the
    same move at another phase of the PWM frame and the scan."""
    import dataclasses

    from .sim.scenarios import get_scenario     # plain data: the registry's moves

    step = get_scenario("step")
    args = dict(step.trajectory.args)
    args["t_step_s"] = args["t_step_s"] + phase_s
    return dataclasses.replace(step, trajectory=dataclasses.replace(step.trajectory, args=args))


def step_phases_s(cfg, n: int = STEP_PHASES) -> tuple[float, ...]:
    """``n`` start offsets spread over one PWM frame (s)."""
    frame = 1.0 / cfg.servo.pwm_rate_hz
    return tuple(k * frame / n for k in range(n))


def moved_delay_margins_s(cfg, kp: float | None = None, ki: float | None = None,
                          kd: float | None = None, lag_ratio: float = 1.0,
                          limits: Limits | None = None, hi_s: float = 0.30,
                          resolution_s: float = 0.0025, phases: int = STEP_PHASES) -> dict:
    """Unmodelled dead time (s) at which the model loses the ball of the registry's
    ``step`` (the planned move, its long axis) and ``hold`` (the released ball, its farther
    axis) scenarios: the delay margin at the move's amplitude.

    The step's figure is the median over ``phases`` start times spread across one PWM
    frame: whether the first swing reaches the edge turns on where the move starts within
    the frame once the peak runs close to the edge, so one start time is a sample, not a
    margin; the spread is reported too.

    Returns
    -------
    dict
        ``step_s`` (median), ``step_first_s`` / ``step_last_s`` (least / largest over the
        phases), ``released_s``, ``moved_s = min(step_s, released_s)`` (s).
    """
    from .sim.scenarios import get_scenario     # plain data: the registry's moves
    from .trajectories import build

    m = AxisLoop(cfg, kp, ki, kd, limits=limits, lag_ratio=lag_ratio)
    hold = get_scenario("hold").world
    steps = []
    for ph in step_phases_s(cfg, phases):
        sc = step_scenario_at(ph)

        def step_lost(d: float, sc=sc) -> bool:
            traj = build(sc.trajectory.kind, sc.trajectory.args, cfg)
            return m.run(d, trajectory=traj, duration_s=sc.duration_s).lost_at_s is not None

        steps.append(first_loss_s(step_lost, hi_s, resolution_s))
    x0, y0, vx0, vy0 = hold.initial
    # the farther of the two axes (the other swings less)
    x0, v0 = (x0, vx0) if abs(x0) >= abs(y0) else (y0, vy0)

    def released_lost(d: float) -> bool:
        return m.run(d, x0, v0, duration_s=hold.duration_s).lost_at_s is not None

    s = statistics.median(steps)
    r = first_loss_s(released_lost, hi_s, resolution_s)
    return {"step_s": s, "step_first_s": min(steps), "step_last_s": max(steps),
            "released_s": r, "moved_s": min(s, r)}


#: The held ball of :func:`held_delay_margin_s` starts this far from the centre, at rest
#: (m; robustness.NUDGE_M) ...
NUDGE_M = 0.002
#: ... and is held this long (s; robustness.NUDGE_RUN_S).
NUDGE_RUN_S = 8.0


def held_delay_margin_s(cfg, kp: float | None = None, ki: float | None = None,
                        kd: float | None = None, lag_ratio: float = 1.0,
                        limits: Limits | None = None, hi_s: float = 0.30,
                        resolution_s: float = 0.0025) -> float:
    """Unmodelled dead time (s) at which the model loses a ball held near the centre
    (nudged :data:`NUDGE_M`, held :data:`NUDGE_RUN_S`): the small-signal margin of the loop
    as it runs, cells, deadband and limits included (``hi_s`` if never)."""
    m = AxisLoop(cfg, kp, ki, kd, limits=limits, lag_ratio=lag_ratio)
    return first_loss_s(lambda d: m.run(d, NUDGE_M, 0.0, duration_s=NUDGE_RUN_S).lost_at_s
                        is not None, hi_s, resolution_s)
