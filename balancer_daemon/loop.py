"""One control tick, as a pure function of time and the newest frame.

``ControlLoop.step(now, frame) -> (command, telemetry_record)`` does no I/O and reads no
clock: :class:`balancer_daemon.runner.Runner` calls it once per tick with the newest BALL
frame received since the last tick (or None), and sends what it returns.  The same loop thus
runs on the rig, against the simulator behind a pty, and in virtual time.

Per tick, by supervisor state (see :mod:`.supervisor`):

* DISCONNECTED, HANDSHAKE: no command (None), frames ignored.
* LEVEL (waiting for a ball), BALL_LOST: ``Servo`` commands slewed toward level within
  ``limits.phidot_max`` (they also feed the firmware watchdog); the estimator tracks any
  ball it sees, and LEVEL -> BALANCING once it has :data:`~.estimator.ACQUIRE_FRAMES`
  consistent frames; BALL_LOST -> LEVEL as soon as a ball is seen again.
* BALANCING: estimator predicts the state for the moment this command takes effect, the
  reference is read for that same moment (and one servo lag later for the feedforward
  acceleration, corrected for the plate's rotation along the reference and the large angle:
  :func:`~.model.feedforward_accel`), the controller computes the angles; ball lost ->
  BALL_LOST.
* FAULT: ``Level()`` (the firmware's own safe pose), latched.

Bad input never raises: NaN/inf/absent frames are missing frames, a non-finite or
non-increasing ``now`` gives a zero-length tick (the command holds), and as a last resort an
unexpected exception latches FAULT and commands ``Level()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_protocol import Ball, Level

from .actuator import ServoOutput
from .controller import Controller
from .estimator import ACQUIRE_FRAMES, BallEstimator, FrameStatus
from .model import (InverseModel, RigParams, feedforward_accel, parse_axes, per_axis,
                    sensor_to_plate)
from .deadband import DeadbandCompensator
from .recovery import KickRecovery, Replanner
from .reference import LoopReference
from .supervisor import State, Supervisor
from .trajectories import Hold, planning_limits

__all__ = ["ControlLoop", "TelemetryRecord"]

_NAN = math.nan


@dataclass(slots=True)
class TelemetryRecord:
    """One tick of telemetry.  SI units; NaN where a value does not apply (telemetry may
    carry NaN, commands never do).

    Attributes
    ----------
    t : float
        Loop time of the tick, s.
    state : str
        Supervisor state name (``"BALANCING"`` ...).
    present : bool
        This tick's frame showed a ball.
    x_meas, y_meas : float
        Measured position, m (NaN without a usable frame).
    x_est, y_est, vx_est, vy_est : float
        Filtered state at the last measurement's scan time, m and m/s.
    x_ref, y_ref : float
        Reference at ``t`` (not previewed), m: comparable with the ball at ``t``.
    phi_x, phi_y : float
        Commanded servo angles from the believed level pose, rad (the command sent adds
        ``servo.zero_offset_rad``; 0 for Level(), NaN when nothing is sent).
    p_x, i_x, d_x, ff_x, p_y, i_y, d_y, ff_y : float
        Controller terms, m/s^2 of ball acceleration (``phi = alpha * (p + i + d + ff)``
        before the limits); NaN outside BALANCING.
    outliers, missing : int
        Estimator totals: gated-out frames, missing/unusable frames.
    x_pred, y_pred : float
        Position predicted for the moment the command takes effect (what the controller
        acted on), m.
    """

    t: float
    state: str
    present: bool
    x_meas: float
    y_meas: float
    x_est: float
    y_est: float
    vx_est: float
    vy_est: float
    x_ref: float
    y_ref: float
    phi_x: float
    phi_y: float
    p_x: float
    i_x: float
    d_x: float
    ff_x: float
    p_y: float
    i_y: float
    d_y: float
    ff_y: float
    outliers: int
    missing: int
    x_pred: float = _NAN
    y_pred: float = _NAN


_new = object.__new__
_init_record = TelemetryRecord.__init__
_set_t, _set_x, _set_y, _set_present, _set_beams, _set_seq = (
    getattr(Ball, f).__set__ for f in ("sensor_time_us", "x_m", "y_m", "ball_present",
                                       "beam_count", "seq"))

#: Tell the estimator the command less the integral term (the integral as the level-offset
#: estimate), so an undeclared level offset does not bias the estimator's tilt model.  Off:
#: it only pays with a fast integral (ki 15-30, zone 10-15 mm: a 0.03 rad offset trimmed in
#: 2-4 s instead of never), which on the reference rig costs the hold's settling (0.9 ->
#: 2-3 s) and the kicks' (benchmarks/bench_robustness.py).  Candidate config key
#: ``estimator.integral_as_level``.
INTEGRAL_AS_LEVEL = False
#: While the reference moves, choose the commands so that the servo's target is centred on the
#: wanted angle instead of trailing it by half its deadband (deadband.py, docs/MOTION.md §7).
DEADBAND_COMPENSATION = True
#: Feedforward lead beyond the servo lag, s: a longer one takes the overshoot away from moves
#: away from the hinge but slows the registry's steps (docs/MOTION.md §7).
FF_EXTRA_LEAD_S = 0.0
_LEVEL_CMD = Level()
_S_DISC, _S_HAND, _S_LEVEL = State.DISCONNECTED, State.HANDSHAKE, State.LEVEL
_S_BAL, _S_LOST, _S_FAULT = State.BALANCING, State.BALL_LOST, State.FAULT
#: Frame outcomes in which the sensor saw a ball (telemetry's ``present``).  A tuple, not a
#: set: membership by identity, without calling the Enum's Python-level ``__hash__``.
_ACCEPTED = FrameStatus.ACCEPTED
_BALL_SEEN = (FrameStatus.ACCEPTED, FrameStatus.INITIALIZED, FrameStatus.REJECTED,
              FrameStatus.REACQUIRED)


def _in_plate_axes(axes, frame):
    """A BALL frame in the plate's axes (``sensor.axes``, parsed, undone)."""
    try:
        x, y = sensor_to_plate(axes, float(frame.x_m), float(frame.y_m))
    except (TypeError, ValueError, AttributeError):
        return frame             # unreadable: the estimator counts it as missing
    # Ball(frame.sensor_time_us, x, y, ...), its slots set directly: the frozen dataclass's
    # __init__ goes through object.__setattr__ per field, twice the time (every frame)
    b = _new(Ball)
    _set_t(b, frame.sensor_time_us)
    _set_x(b, x)
    _set_y(b, y)
    _set_present(b, frame.ball_present)
    _set_beams(b, frame.beam_count)
    _set_seq(b, frame.seq)
    return b


def _record_without_control(est, now: float, state_name: str, present: bool, ref_xy,
                            phx: float, phy: float) -> TelemetryRecord:
    """The record of a tick without controller terms or prediction: ``ref_xy`` is the
    reference position (m), ``phx, phy`` the command (rad)."""
    tr = est.track
    xe, vxe, ye, vye = est.state
    n = _NAN
    return TelemetryRecord(now, state_name, present, est.z_x, est.z_y, xe, ye, vxe, vye,
                           ref_xy[0], ref_xy[1], phx, phy, n, n, n, n, n, n, n, n,
                           tr.outliers, tr.missing, n, n)


class ControlLoop:
    """The daemon's control loop: estimator + controller + supervisor, time injected.

    Parameters
    ----------
    cfg : balancer_daemon.config.Config
    trajectory : Trajectory, optional
        What to follow; ``Hold(0, 0)`` by default.  The reference at loop time ``now`` is
        ``trajectory.at(now - t0)``.
    t0 : float
        Loop time at which the trajectory starts, s.

    Attributes
    ----------
    supervisor : Supervisor
    estimator : BallEstimator
    controller : Controller
    trajectory : Trajectory
    t0 : float
    preview_s : float
        How far ahead of ``now`` a command takes effect (the estimator's actuator delay):
        the reference is read that far ahead.
    ff_lead_s : float
        Extra lead of the feedforward acceleration: the servo's lag (servo.time_constant_s).
    ticks : int
    last_error : str
        The exception text if the last-resort handler ever fired, else "".
    """

    def __init__(self, cfg, trajectory=None, t0: float = 0.0):
        self.cfg = cfg
        self.params = RigParams.from_config(cfg)
        self.model = InverseModel.from_params(self.params)
        self.estimator = BallEstimator(cfg, self.model)
        self.controller = Controller(cfg, self.model)
        self.supervisor = Supervisor(State.DISCONNECTED)
        self.ff_lead_s = sum(per_axis(cfg.servo.time_constant_s)) / 2.0 + FF_EXTRA_LEAD_S
        self.ticks = 0
        self.last_error = ""
        self._last_now: float | None = None
        # beliefs about the rig: the sensor's axes are undone on every frame, the level pose
        # is added to every command (the controller and the estimator work from level)
        self.sensor_axes = parse_axes(cfg.sensor.axes)
        self._remap = self.sensor_axes != ((0, 1.0), (1, 1.0))
        # ... and the believed gear play is taken out of every command reversal (actuator.py)
        self.output = ServoOutput.from_config(cfg, self.model.alpha,
                                              per_axis(cfg.servo.zero_offset_rad))
        # a kicked ball: met by its crossing times, brought back by a planned move
        self.recovery = KickRecovery.from_config(cfg) if cfg.controller.kick_recovery else None
        # a move the rig does not follow is re-planned, not chased
        self.replanner = Replanner(planning_limits(cfg))
        self.deadband = DeadbandCompensator(cfg.servo.deadband_rad)
        # (no servo deadband: nothing to compensate, the call is skipped)
        self._deadband_on = DEADBAND_COMPENSATION and self.deadband.db > 0.0
        self.set_trajectory(trajectory, t0)

    @property
    def preview_s(self) -> float:
        """How far ahead of ``now`` a command takes effect, s (the estimator's belief)."""
        return self.estimator.actuator_delay_s

    # ------------------------------------------------------------------ link events
    def link_handshaking(self, now: float) -> None:
        """The link (re)opened and the handshake is in progress."""
        sup = self.supervisor
        if sup.state is _S_FAULT or sup.state is _S_HAND:
            return
        self._forget_rig()
        sup.to(now, _S_HAND, "link open, handshake in progress")

    def link_up(self, now: float) -> None:
        """Handshake done (IDENTIFY matched): wait for a ball at level."""
        sup = self.supervisor
        if sup.state in (_S_DISC, _S_HAND):
            self.estimator.reset("link up")
            sup.to(now, _S_LEVEL, "handshake complete")

    def link_down(self, now: float, reason: str) -> None:
        """The link is gone: stop commanding, forget the ball and the servo model."""
        self._forget_rig()
        sup = self.supervisor
        if sup.state is _S_FAULT:
            return          # latched: a fault outlives the link
        sup.to(now, _S_DISC, f"link down: {reason}")

    def firmware_reset(self, now: float) -> None:
        """Unexpected BOOT: the firmware restarted (level pose, new clock): handshake again."""
        self._forget_rig()
        sup = self.supervisor
        if sup.state is not _S_HAND:
            sup.to(now, _S_HAND, "firmware reset (BOOT)")

    def fault(self, now: float, reason: str) -> None:
        """Latch FAULT (commands Level()) for ``reason``."""
        self.controller.reset(0.0, 0.0)
        self.estimator.reset(reason)
        self.supervisor.to(now, _S_FAULT, reason)

    def clear_fault(self, now: float, reason: str = "fault cleared") -> None:
        """Leave FAULT for LEVEL (an operator decision)."""
        if self.supervisor.state is _S_FAULT:
            self.controller.reset(0.0, 0.0)
            self.estimator.reset(reason)
            self.supervisor.to(now, _S_LEVEL, reason)

    def _forget_rig(self) -> None:
        # the firmware levels by itself (watchdog / boot): restart our slew from level
        self.controller.reset(0.0, 0.0)
        self.estimator.reset_all()

    # ------------------------------------------------------------------ settings
    def set_trajectory(self, trajectory, t0: float) -> None:
        """Follow ``trajectory`` from loop time ``t0`` on (the slew limit smooths any jump)."""
        self.trajectory = trajectory if trajectory is not None else Hold(0.0, 0.0)
        self.t0 = float(t0)
        self.reference = LoopReference(self.trajectory, self.ff_lead_s, self.params,
                                       self.model, self.replanner)
        self._sample = self.reference.sample
        self._hold_ref = self.reference.fixed
        # the kick recovery hears the reference of every tick, a Hold's only once: it is the
        # same at every time, so telling it again changes nothing
        self._tell_reference = True
        if self.recovery is not None:
            self.recovery.reset()
        self.replanner.reset()

    def set_gains(self, kp=None, ki=None, kd=None, setpoint_weight=None) -> None:
        """Change PID gains (physical units), bumplessly."""
        self.controller.set_gains(kp, ki, kd, setpoint_weight)

    # ------------------------------------------------------------------ the tick
    def step(self, now: float, frame):
        """One tick: ``(command, TelemetryRecord)``.

        Parameters
        ----------
        now : float
            Loop time, s (the runner's clock).
        frame : firmware_protocol.Ball or None
            The newest BALL frame received since the last tick.

        Returns
        -------
        command : Servo, Level or None
            What to send (None: nothing, the link is not up).
        record : TelemetryRecord
        """
        # the whole tick in this one try (no further call layer on a balancing tick: the
        # supervisor's decisions run in a call only when there is one to make)
        try:
            self.ticks += 1
            last = self._last_now
            if now - now == 0.0:                       # finite
                dt = now - last if last is not None else 0.0
                if not dt > 0.0:
                    dt = 0.0
                self._last_now = now
            else:
                dt = 0.0
                now = last if last is not None else 0.0   # a NaN clock reading: hold still
            sup = self.supervisor
            state = sup.state
            if state is _S_DISC or state is _S_HAND:
                return None, self._record(now, False, _NAN, _NAN)
            if state is _S_FAULT:
                self.controller.reset(0.0, 0.0)
                return _LEVEL_CMD, self._record(now, False, 0.0, 0.0)

            est = self.estimator
            if self._remap and frame is not None:
                frame = _in_plate_axes(self.sensor_axes, frame)
            status = est.process(now, frame)
            ctl = self.controller
            if state is not _S_BAL or est.track.lost:    # (balancing on: nothing to decide)
                state = self._supervise(state, now)

            rec = self.recovery
            if state is _S_BAL:
                if status is _ACCEPTED and rec is not None:
                    # a kick corrects the estimator's velocity before the prediction
                    rec.observe(est, est.t_filter, est.z_x, est.z_y)
                pred = est.predict_ahead(now)
                # (the estimator's actuator delay: it moves if the dead time is learnt online)
                t_ref = now - self.t0 + est.actuator_delay_s
                fixed = self._hold_ref
                if fixed is not None:
                    rx, ry, rvx, rvy, ax, ay = fixed      # a Hold: the same, at rest, always
                    moving = False
                else:
                    rx, ry, rvx, rvy, ax, ay = self.reference.at(
                        t_ref, pred, (ctl.pid_x.p + ctl.pid_x.d, ctl.pid_y.p + ctl.pid_y.d))
                    moving = not (rvx == 0.0 and rvy == 0.0 and ax == 0.0 and ay == 0.0)
                if rec is not None:
                    if self._tell_reference:
                        # (a kick is braced for only on a reference that has rested a while)
                        rec.reference(t_ref, rx, ry, moving)
                        self._tell_reference = fixed is None
                    if rec.busy:
                        # a kicked ball's brace or return move (recovery.py); a return starts
                        # from the acceleration last commanded, phi / alpha
                        a = self.model.alpha
                        over = rec.command(t_ref, self.ff_lead_s, pred,
                                           (rx, ry, rvx, rvy, ax, ay),
                                           (ctl.phi_x / a, ctl.phi_y / a))
                        if over is not None:
                            rx, ry, rvx, rvy, ax, ay, jx, jy = over
                            if jx != 0.0 or jy != 0.0:
                                ax, ay = feedforward_accel(rx, ry, ax, ay, jx, jy, self.params,
                                                           self.model)
                # the controller cancels the acceleration the model misses (estimator.bias)
                b = est.bias
                if b.enabled:
                    ax, ay = ax - b.x, ay - b.y
                phx, phy = ctl.update_values(dt, rx, ry, rvx, rvy, ax, ay, pred)
                if self._deadband_on:
                    # what the servo takes: while the reference moves, its target centred on
                    # the wanted angle; at rest the commands pass, followed (deadband.py)
                    if moving:
                        phx, phy = self.deadband.command(phx, phy, ctl.phi_max)
                    else:
                        self.deadband.follow(phx, phy)
                at_rest = not moving
            else:
                pred = None
                at_rest = False
                self.deadband.reset()
                phx, phy = ctl.level(dt)
                if rec is not None:
                    rec.reset()
            if INTEGRAL_AS_LEVEL and state is _S_BAL:
                # the integral trims what the believed level pose misses: the plate's true
                # level is (about) where the integral has put it, so the estimator's servo
                # model is told the command less the integral's share -- its model of the
                # tilt stays right
                a = self.model.alpha
                est.command(now, phx - a * ctl.pid_x.i, phy - a * ctl.pid_y.i)
            else:
                est.command(now, phx, phy)
            # the servo train's play and, balanced at rest, its deadband (actuator.py; while the
            # reference moves the deadband compensator has it); the estimator has the angle
            servo = self.output.command(now, phx, phy, ctl.phi_max, at_rest)
            if pred is None:                # LEVEL, BALL_LOST
                return servo, _record_without_control(est, now, sup.state_name,
                                                      status in _BALL_SEEN,
                                                      self.reference.position(now - self.t0),
                                                      phx, phy)
            # the balancing tick's record (_record_without_control with the controller's
            # terms, inlined: per tick)
            xe, vxe, ye, vye = est.state
            r = self._hold_ref
            if r is not None:
                xr = r[0]
                yr = r[1]
            else:
                xr, yr = self.reference.position(now - self.t0)
            tr = est.track
            px, py = ctl.pid_x, ctl.pid_y
            record = _new(TelemetryRecord)
            _init_record(record, now, sup.state_name, status in _BALL_SEEN, est.z_x, est.z_y,
                         xe, ye, vxe, vye, xr, yr, phx, phy,
                         px.p, px.i, px.d, px.ff, py.p, py.i, py.d, py.ff,
                         tr.outliers, tr.missing, pred[0], pred[2])
            return servo, record
        except Exception as exc:  # pragma: no cover - last resort, tests assert it never fires
            return self._internal_error(now, exc)

    def _supervise(self, state: State, now: float) -> State:
        """The supervisor's move on what the estimator made of this tick's frame: a ball lost
        while balancing, acquired while levelling, seen again after a loss; returns the state
        the rest of the tick runs in."""
        est, ctl, sup = self.estimator, self.controller, self.supervisor
        track = est.track
        if state is _S_BAL:
            if track.lost:
                reason = f"ball lost: {track.lost_reason}"
                est.reset(reason)
                ctl.reset()
                sup.to(now, _S_LOST, reason)
                state = _S_LOST
        elif state is _S_LEVEL:
            if track.lost:
                est.reset(track.lost_reason)
            elif est.acquired:
                ctl.reset()     # integral from 0; output continues from the last angle
                sup.to(now, _S_BAL, f"ball acquired ({ACQUIRE_FRAMES} consistent frames)")
                state = _S_BAL
        else:  # BALL_LOST
            if track.lost:
                est.reset(track.lost_reason)
            elif est.initialized:
                sup.to(now, _S_LEVEL, "ball seen again")
                state = _S_LEVEL
        return state

    def _internal_error(self, now: float, exc: Exception):
        """The last resort: latch FAULT, command ``Level()``."""
        self.last_error = f"{type(exc).__name__}: {exc}"
        try:
            t = now if now - now == 0.0 else (self._last_now or 0.0)
            self.fault(t, f"internal error: {self.last_error}")
        except Exception:
            sup = self.supervisor
            sup.state, sup.state_name, sup.reason = _S_FAULT, _S_FAULT.name, "internal error"
        n = _NAN
        return _LEVEL_CMD, TelemetryRecord(n, self.supervisor.state_name, False, n, n, n, n,
                                           n, n, n, n, 0.0, 0.0, n, n, n, n, n, n, n, n,
                                           -1, -1)

    def _record(self, now: float, present: bool, phx: float, phy: float) -> TelemetryRecord:
        # a tick the estimator did not run (no link, FAULT); the balancing tick builds its own
        return _record_without_control(self.estimator, now, self.supervisor.state_name, present,
                                       self.reference.position(now - self.t0), phx, phy)
