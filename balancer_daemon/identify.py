r"""``balancer identify``: a short experiment on the rig that measures what the config assumes.

The experiment is a loop like the daemon's own (:class:`IdentifyLoop`, driven by the same
:class:`~balancer_daemon.runner.Runner` over the same :class:`~balancer_daemon.link.Link`),
so it runs against the real rig, the simulated rig behind a pty, and in lock-step alike.

Phases
------
1. **wait**: the plate is held at the level the config believes; the experiment waits for a
   ball (put it near the centre).
2. **tilt** (open loop, about a second): a short tilt doublet on servo x, then one on servo
   y.  Where the ball goes says how the sensor's axes map onto the plate's
   (:func:`~.identify_fit.fit_axes`); a mapping other than ``sensor.axes`` is reported with
   the key to set.  The ball's drift while level-commanded gives a first zero offset.  Should
   the ball come near an edge, the test stops early and decides on what it has.
3. **balance** (closed loop): the daemon's controller with gentle gains (robust to dead
   times and lags far beyond the config's) holds the ball at the centre; the still ball
   shows the sensor noise.
4. **excite** (closed loop): the ball follows random rest-to-rest moves
   (:class:`RandomMoves`), so the feedforward tilts the plate in sharp, known steps while
   feedback keeps the ball on the plate.  From commands and readings
   :func:`~.identify_fit.fit_axis` fits per axis the total dead time, servo lag, backlash,
   zero offset, tilt gain and rolling resistance, each with an uncertainty.

Should the ball be lost or leave the safe radius, the experiment levels the plate and stops
with a one-line reason (:attr:`IdentifyLoop.failure`).

How the results enter the config (:func:`config_changes`): the dead time the fit sees runs
from sending a command to the frame that shows it, so it is the sensor latency + the mean PWM
wait + the servo's own dead time; only the last is the rig's unknown, and it is written to
``servo.dead_time_s`` (the estimator derives its horizon from the three, see
:func:`~.model.estimator_dead_time_s`).
"""

from __future__ import annotations

import json
import math
import random
import sys
from dataclasses import asdict, dataclass, field

import numpy as np

from firmware_protocol import Ball, Level, Servo

from .identify_fit import AxesFit, AxisFit, Recording, fit_axes, fit_axis, sensor_noise
from .loop import ControlLoop
from .model import (InverseModel, RigParams, format_axes, parse_axes, per_axis,
                    sensor_to_plate)
from .supervisor import State, Supervisor
from .trajectories import Trajectory

__all__ = ["IdentifySettings", "IdentifyLoop", "IdentifyResult", "RandomMoves",
           "analyse", "config_changes", "format_result", "write_config", "run_identify_command",
           "IDENTIFY_GAINS"]

#: Gains of the closed-loop phases (kp 1/s^2, ki 1/s^3, kd 1/s): a slow loop that keeps the
#: ball with far more dead time and lag than the config believes; a wide integral zone so the
#: level pose the tilt test only roughly found is corrected within the balance phase; the
#: estimator's exact cell model (the experiment's accuracy was measured with it); commands
#: as the fit assumes them (no learnt bias cancelled in them, no dither, no backlash inverse).
DRIFT_TRUST = 1.0
IDENTIFY_GAINS = {"controller.kp": 12.0, "controller.ki": 4.0, "controller.kd": 5.0,
                  "controller.setpoint_weight": 1.0, "controller.integral_zone_m": 0.03,
                  "estimator.measurement_std_m": 0.0, "estimator.bias_time_constant_s": 0.0,
                  "estimator.noise_window_s": 0.0, "controller.deadband_dither": "never",
                  "controller.backlash_compensation": 0.0}


@dataclass(frozen=True)
class IdentifySettings:
    """Timing and amplitudes of the experiment (SI).

    Attributes
    ----------
    wait_s : float
        Longest wait for a ball.
    tilt_rad, tilt_half_s : float
        Doublet amplitude and half length (``+A`` then ``-A``).
    tilt_quiet_s, tilt_after_s : float
        Level-commanded time before the doublets and after them.
    safe_radius_m : float
        A reading this far from the centre stops the tilt test / the experiment.
    balance_s : float
        Closed-loop hold at the centre (noise measured on its second half).
    excite_s : float
        Closed-loop random moves.
    move_accel_m_s2, move_span_m : float
        Acceleration of the moves and the half-width of the square they stay in.
    seed : int
        Seed of the random moves.
    """

    wait_s: float = 10.0
    tilt_rad: float = 0.10
    tilt_half_s: float = 0.08
    tilt_quiet_s: float = 0.05
    tilt_after_s: float = 0.15
    safe_radius_m: float = 0.040
    balance_s: float = 4.0
    excite_s: float = 30.0
    move_accel_m_s2: float = 0.35
    move_span_m: float = 0.015
    seed: int = 0

    @property
    def duration_s(self) -> float:
        """Rig time of the whole experiment once the ball is seen, s."""
        return (self.tilt_quiet_s + 4 * self.tilt_half_s + self.tilt_after_s + self.balance_s
                + self.excite_s)


class RandomMoves(Trajectory):
    """Rest-to-rest bang-bang moves between random points, on x and y in turn.

    Each move accelerates at ``+-accel`` for ``T`` then decelerates for ``T`` (``T`` from the
    distance); a random pause of up to ``pause_max_s`` follows, then the other axis moves.
    The feedforward turns each acceleration switch into a sharp tilt step: the excitation
    the fit needs.  One axis at a time, because the swinging plate couples the axes (the
    centrifugal ``theta_x' theta_y'`` terms) in a way the per-axis fit does not model.

    Parameters
    ----------
    duration_s : float
    accel_m_s2 : float
    span_m : float
        Targets are uniform in ``[-span, span]`` on each axis.
    seed : int
    pause_max_s : float
    """

    def __init__(self, duration_s: float, accel_m_s2: float, span_m: float, seed: int = 0,
                 pause_max_s: float = 0.2):
        rng = random.Random(seed)
        segs: list[list] = [[(0.0, 0.0, 0.0, 0.0)], [(0.0, 0.0, 0.0, 0.0)]]
        t, pos, k = 0.0, [0.0, 0.0], 0
        while t < duration_s:
            target = rng.uniform(-span_m, span_m)
            dist = target - pos[k]
            if abs(dist) < 0.002:
                continue
            a = accel_m_s2 if dist > 0 else -accel_m_s2
            T = math.sqrt(abs(dist) / accel_m_s2)
            # x = x0 + a s^2 / 2 for T, then the mirror image down to rest at the target
            segs[k] += [(t, pos[k], 0.0, a), (t + T, pos[k] + 0.5 * a * T * T, a * T, -a),
                        (t + 2 * T, target, 0.0, 0.0)]
            pos[k] = target
            t += 2 * T + rng.uniform(0.0, pause_max_s)
            k = 1 - k
        self._axes = segs
        self._ends = [[seg[0] for seg in ax] for ax in segs]

    def _axis(self, k: int, t: float) -> tuple[float, float, float]:
        segs = self._axes[k]
        if t <= 0.0:
            return (0.0, 0.0, 0.0)
        i = max(0, _bisect(self._ends[k], t) - 1)
        t0, x0, v0, a = segs[i]
        s = t - t0
        # x = x0 + v0 s + a s^2 / 2
        return (x0 + v0 * s + 0.5 * a * s * s, v0 + a * s, a)

    def sample(self, t: float):
        x, vx, ax = self._axis(0, t)
        y, vy, ay = self._axis(1, t)
        return (x, y, vx, vy, ax, ay)

    def at(self, t: float):
        from .trajectories import Reference
        return Reference(*self.sample(t))


def _bisect(a: list, t: float) -> int:
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo


class IdentifyLoop:
    """The experiment as a loop: ``step(now, frame) -> (command, record)`` like ControlLoop.

    Parameters
    ----------
    cfg : Config
        What the daemon believes (limits, rig geometry, the sensor's latency and rate).
    settings : IdentifySettings

    Attributes
    ----------
    phase : str
        ``wait``, ``tilt``, ``balance``, ``excite``, ``done`` or ``failed``.
    failure : str
        Why the experiment stopped early ("" if it did not).
    axes : AxesFit or None
    mapping : tuple
        The sensor axes in use (the config's until the tilt test decides).
    offset : tuple of 2 floats
        The zero offset in use, rad.
    tilt_rec, rec : Recording
        Commands and readings of the tilt test and of the closed-loop phases.
    """

    def __init__(self, cfg, settings: IdentifySettings | None = None):
        self.cfg = cfg
        self.settings = settings or IdentifySettings()
        self.supervisor = Supervisor(State.DISCONNECTED)
        self.params = RigParams.from_config(cfg)
        self.alpha = InverseModel.from_params(self.params).alpha
        self.phase = "wait"
        self.failure = ""
        self.axes: AxesFit | None = None
        self.mapping = parse_axes(cfg.sensor.axes)
        self.offset = per_axis(cfg.servo.zero_offset_rad)
        self.tilt_rec = Recording()
        self.rec = Recording()
        self.balance_start = self.excite_start = math.nan
        self.inner: ControlLoop | None = None
        self._t_phase = math.nan
        self._seen = 0
        self._absent = 0
        self._last_cmd = self.offset
        self._last_now: float | None = None
        self._sensor_t0: int | None = None
        self._sensor_s = 0.0
        self._min_offset = math.inf
        self._raw: list[tuple[float, float, float, bool]] = []   # (sensor s, a, b, present)
        self._link_up = False

    # ------------------------------------------------------------------ runner interface
    @property
    def done(self) -> bool:
        return self.phase in ("done", "failed")

    def link_handshaking(self, now: float) -> None:
        if self.supervisor.state is State.DISCONNECTED:
            self.supervisor.to(now, State.HANDSHAKE, "link open")

    def link_up(self, now: float) -> None:
        self._link_up = True
        if self.supervisor.state in (State.DISCONNECTED, State.HANDSHAKE):
            self.supervisor.to(now, State.LEVEL, "handshake complete")
        self._t_phase = now

    def link_down(self, now: float, reason: str) -> None:
        if self._link_up and not self.done:
            self._fail(now, f"the link went down during the experiment ({reason})")

    def firmware_reset(self, now: float) -> None:
        if self._link_up and not self.done:
            self._fail(now, "the firmware restarted during the experiment")

    def fault(self, now: float, reason: str) -> None:
        self._fail(now, reason)

    # ------------------------------------------------------------------ the tick
    def step(self, now: float, frame):
        if self.done:
            return Level(), None
        if not self._link_up:
            return None, None
        plate = self._frame(now, frame)
        handler = getattr(self, "_" + self.phase)
        return handler(now, frame, plate)

    def _frame(self, now: float, frame):
        """Log a frame; return its plate coordinates (None if no usable ball)."""
        if frame is None:
            return None
        try:
            raw = int(frame.sensor_time_us)
            a, b, present = float(frame.x_m), float(frame.y_m), bool(frame.ball_present)
        except (TypeError, ValueError, AttributeError):
            return None
        if self._sensor_t0 is None:
            self._sensor_t0 = raw
            self._sensor_s = 0.0
        else:
            delta = (raw - self._sensor_t0) & 0xFFFF_FFFF
            self._sensor_s += delta * 1e-6
            self._sensor_t0 = raw
        ts = self._sensor_s
        # frames arrive no earlier than their latency: the least (arrival - scan) is the map
        self._min_offset = min(self._min_offset, now - ts)
        ok = present and math.isfinite(a) and math.isfinite(b)
        self._raw.append((ts, a, b, ok))
        if not ok:
            self._absent += 1
            return None
        self._absent = 0
        if self.phase == "tilt":
            self.tilt_rec.meas_t.append(ts)
            self.tilt_rec.meas.append((a, b))
        return sensor_to_plate(self.mapping, a, b)

    def _send(self, now: float, phx: float, phy: float, rec: Recording | None):
        """A slew- and angle-limited Servo command, logged."""
        lim = self.cfg.limits
        dt = 0.0 if self._last_now is None else max(0.0, min(now - self._last_now, 0.01))
        self._last_now = now
        step = lim.phidot_max * dt
        lx, ly = self._last_cmd
        phx = min(max(phx, lx - step), lx + step)
        phy = min(max(phy, ly - step), ly + step)
        top = self.cfg.servo.angle_max_rad
        phx = min(max(phx, -top), top)
        phy = min(max(phy, -top), top)
        self._last_cmd = (phx, phy)
        if rec is not None:
            rec.cmd_t.append(now)
            rec.cmd.append((phx, phy))
        return Servo(phx, phy)

    def _fail(self, now: float, why: str) -> None:
        if not self.done:
            self.failure = why
            self.phase = "failed"
            if self.supervisor.state is not State.FAULT:
                self.supervisor.to(now, State.FAULT, why)

    # ------------------------------------------------------------------ phases
    def _wait(self, now, frame, plate):
        s = self.settings
        self._seen = self._seen + 1 if plate is not None else 0
        if self._seen >= 5:
            self.phase = "tilt"
            self._t_phase = now
            self.supervisor.to(now, State.BALANCING, "ball seen: tilt test")
        elif now - self._t_phase > s.wait_s:
            self._fail(now, f"no ball on the plate within {s.wait_s:g} s: put the ball near "
                            "the centre and run identify again")
        return self._send(now, *self.offset, None), None

    def _tilt(self, now, frame, plate):
        s = self.settings
        u = now - self._t_phase
        q, T = s.tilt_quiet_s, s.tilt_half_s
        A = s.tilt_rad
        dx = dy = 0.0
        if q <= u < q + T:
            dx = A
        elif q + T <= u < q + 2 * T:
            dx = -A
        elif q + 2 * T <= u < q + 3 * T:
            dy = A
        elif q + 3 * T <= u < q + 4 * T:
            dy = -A
        end = q + 4 * T + s.tilt_after_s
        far = plate is not None and max(abs(plate[0]), abs(plate[1])) > s.safe_radius_m
        if self._absent >= 10:
            self._fail(now, "the ball left the plate during the tilt test: level the plate "
                            "roughly (servo.zero_offset_rad), centre the ball, run again")
            return Level(), None
        if u >= end or far:
            self._decide_axes(now, early=far and u < end)
            if self.done:
                return Level(), None
            return self._start_balance(now, frame, plate)
        ox, oy = self.offset
        return self._send(now, ox + dx, oy + dy, self.tilt_rec), None

    def _decide_axes(self, now: float, early: bool) -> None:
        # the sensor clock of the readings -> host time, then fit
        rec = self.tilt_rec
        rec.meas_t = [t + self._min_offset for t in rec.meas_t]
        try:
            fit = fit_axes(rec, self.alpha)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self._fail(now, f"the tilt test saw too little to tell the sensor axes ({exc})")
            return
        self.axes = fit
        if fit.confidence < 3.0:
            why = " (it stopped early: the ball came near the edge)" if early else ""
            self._fail(now, "cannot tell the sensor axes from the tilt test" + why +
                       f": coupling {np.round(fit.coupling, 2).tolist()}; check the wiring "
                       "and that the ball rolls freely")
            return
        self.mapping = fit.mapping
        # level-commanded drift: a = (phi - phi0) / alpha  ->  phi0 = phi - alpha a
        ax, ay = sensor_to_plate(fit.mapping, float(fit.drift_m_s2[0]), float(fit.drift_m_s2[1]))
        ox, oy = self.offset
        self.offset = (ox - self.alpha * ax * DRIFT_TRUST, oy - self.alpha * ay * DRIFT_TRUST)

    def _inner_cfg(self):
        c = self.cfg.replace(**IDENTIFY_GAINS)
        return c.replace(**{"sensor.axes": "x,y", "servo.zero_offset_rad": (0.0, 0.0)})

    def _start_balance(self, now, frame, plate):
        self.phase = "balance"
        self.balance_start = now
        self.inner = ControlLoop(self._inner_cfg(), None, t0=now)
        self.inner.link_up(now)
        self.inner.controller.reset(self._last_cmd[0] - self.offset[0],
                                    self._last_cmd[1] - self.offset[1])
        return self._closed(now, frame, plate)

    def _balance(self, now, frame, plate):
        s = self.settings
        if now - self.balance_start >= s.balance_s:
            self.phase = "excite"
            self.excite_start = now
            self.inner.set_trajectory(RandomMoves(s.excite_s, s.move_accel_m_s2, s.move_span_m,
                                                  s.seed), now)
        return self._closed(now, frame, plate)

    def _excite(self, now, frame, plate):
        if now - self.excite_start >= self.settings.excite_s:
            self.phase = "done"
            self.supervisor.to(now, State.LEVEL, "experiment complete")
            return self._send(now, *self.offset, None), None
        return self._closed(now, frame, plate)

    def _closed(self, now, frame, plate):
        s = self.settings
        inner = self.inner
        if plate is not None and max(abs(plate[0]), abs(plate[1])) > s.safe_radius_m + 0.005:
            self._fail(now, f"the ball came within {self.cfg.rig.L / 2 - s.safe_radius_m - 0.005:.3f}"
                            " m of the edge in closed loop: stopped (the rig differs from the "
                            "config more than the gentle gains allow)")
            return Level(), None
        ball = None
        if frame is not None:
            px, py = plate if plate is not None else (0.0, 0.0)
            ball = Ball(frame.sensor_time_us, px, py, plate is not None, frame.beam_count)
        cmd, record = inner.step(now, ball)
        if inner.supervisor.state is State.BALL_LOST or inner.supervisor.state is State.FAULT:
            self._fail(now, f"ball lost in closed loop ({inner.supervisor.reason})")
            return Level(), None
        if isinstance(cmd, Servo):
            ox, oy = self.offset
            return self._send(now, cmd.phi_x_rad + ox, cmd.phi_y_rad + oy, self.rec), record
        return self._send(now, *self.offset, self.rec), record

    # ------------------------------------------------------------------ results
    def readings(self, phase_from: float, phase_to: float) -> tuple[np.ndarray, np.ndarray]:
        """Scan times (host clock) and plate coordinates of present frames in a window."""
        off = self._min_offset
        ts, xy = [], []
        for t, a, b, ok in self._raw:
            th = t + off
            if ok and phase_from <= th < phase_to:
                ts.append(th)
                xy.append(sensor_to_plate(self.mapping, a, b))
        return np.asarray(ts), np.asarray(xy).reshape(-1, 2)


@dataclass
class IdentifyResult:
    """What the experiment found (SI; ``*_std`` one standard deviation)."""

    axes: str
    axes_configured: str
    axes_confidence: float
    axes_coupling: list
    x: AxisFit
    y: AxisFit
    noise_m: float
    noise_std_m: float
    rig_time_s: float
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        return d


def analyse(loop: IdentifyLoop, backlash: bool = True) -> IdentifyResult:
    """Fit the recording of a finished experiment."""
    if loop.phase != "done":
        raise RuntimeError(loop.failure or f"the experiment has not finished ({loop.phase})")
    cfg = loop.cfg
    p = loop.params
    roll_k = p.r_ball * p.r_p / p.d
    t1 = loop.excite_start + loop.settings.excite_s
    ts, xy = loop.readings(loop.balance_start + 1.0, t1 + 1.0)
    cmd_t = np.asarray(loop.rec.cmd_t)
    cmd = np.asarray(loop.rec.cmd).reshape(-1, 2)
    fits = [fit_axis(ts, xy[:, k], cmd_t, cmd[:, k], loop.alpha, roll_k,
                     t_begin=loop.balance_start, backlash=backlash, hinge_m=0.5 * p.L,
                     tilt_k=p.r_p / p.d, pwm_period_s=1.0 / cfg.servo.pwm_rate_hz,
                     deadband_rad=cfg.servo.deadband_rad) for k in (0, 1)]
    # the still ball of the balance phase's second half shows the noise
    tn, xyn = loop.readings(loop.balance_start + 0.5 * loop.settings.balance_s, loop.excite_start)
    nx = sensor_noise(xyn[:, 0], cfg.sensor.pitch_m)
    ny = sensor_noise(xyn[:, 1], cfg.sensor.pitch_m)
    noise = 0.5 * (nx[0] + ny[0])
    noise_std = 0.5 * math.hypot(nx[1], ny[1])
    ax = loop.axes
    return IdentifyResult(axes=format_axes(loop.mapping), axes_configured=cfg.sensor.axes,
                          axes_confidence=ax.confidence if ax else math.nan,
                          axes_coupling=np.round(ax.coupling, 3).tolist() if ax else [],
                          x=fits[0], y=fits[1], noise_m=noise, noise_std_m=noise_std,
                          rig_time_s=t1 - (loop.balance_start - loop.settings.tilt_quiet_s
                                           - 4 * loop.settings.tilt_half_s
                                           - loop.settings.tilt_after_s))


# --------------------------------------------------------------------------- config

def config_changes(cfg, res: IdentifyResult) -> dict:
    """``{dotted key: new value}`` for what the experiment measured (YAML-ready values)."""
    s = cfg.sensor
    latency = s.latency_scans / s.scan_rate_hz
    pwm_wait = 0.5 / cfg.servo.pwm_rate_hz
    fx, fy = res.x, res.y
    out: dict = {}
    if res.axes != cfg.sensor.axes.replace(" ", ""):
        out["sensor.axes"] = res.axes
    out["servo.zero_offset_rad"] = [round(fx.zero_offset_rad, 4), round(fy.zero_offset_rad, 4)]
    # measured: command -> frame = latency + PWM wait + servo dead time
    dead = 0.5 * (fx.dead_time_s + fy.dead_time_s) - latency - pwm_wait
    out["servo.dead_time_s"] = round(max(0.0, dead), 4)
    if cfg.estimator.dead_time_s is not None:
        out["estimator.dead_time_s"] = None        # let the estimator derive its horizon
    tx, ty = fx.lag_s, fy.lag_s
    apart = abs(tx - ty) > 2.0 * math.hypot(fx.lag_std_s, fy.lag_std_s) and \
        abs(tx - ty) > 0.15 * max(tx, ty)
    out["servo.time_constant_s"] = ([round(tx, 4), round(ty, 4)] if apart
                                    else round(0.5 * (tx + ty), 4))
    out["servo.backlash_rad"] = round(0.5 * (fx.backlash_rad + fy.backlash_rad), 4)
    # the rolling resistance is reported, not written: from a ball held in closed loop it is
    # the least certain figure (it came out 1.2-2.3x the truth on simulated rigs), and an
    # overestimate in the friction feedforward drives a limit cycle
    if math.isfinite(res.noise_m):
        out["estimator.measurement_std_m"] = round(res.noise_m, 5)
    return out


def _get(cfg, dotted: str):
    sec, key = dotted.split(".")
    v = getattr(getattr(cfg, sec), key)
    return list(v) if isinstance(v, tuple) else v


def apply_changes(cfg, changes: dict):
    """The config with ``changes`` applied (validated as if loaded)."""
    return cfg.replace(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in changes.items()})


def write_config(src: str, dst: str, changes: dict) -> list[str]:
    """Copy the YAML file ``src`` to ``dst`` with ``changes`` applied, keeping its comments.

    Returns one line per key, ``key: old -> new``.
    """
    from ruamel.yaml import YAML
    from ruamel.yaml.comments import CommentedMap, CommentedSeq

    yaml = YAML()                       # round-trip: comments, order and layout stay
    yaml.preserve_quotes = True
    yaml.representer.add_representer(
        type(None), lambda rep, _v: rep.represent_scalar("tag:yaml.org,2002:null", "null"))
    with open(src, encoding="utf-8") as fh:
        doc = yaml.load(fh)
    lines = []
    for dotted, value in changes.items():
        sec, key = dotted.split(".")
        if doc.get(sec) is None:
            doc[sec] = CommentedMap()
        node = doc[sec]
        old = node.get(key, "(default)")
        if _same(old, value) or (key not in node and value is None):
            continue                    # unchanged, or null where the default is null
        if isinstance(value, list):
            seq = CommentedSeq(value)
            seq.fa.set_flow_style()
            value_node = seq
        else:
            value_node = value
        node[key] = value_node
        lines.append(f"{dotted}: {_show(old)} -> {_show(value)}")
    with open(dst, "w", encoding="utf-8") as fh:
        yaml.dump(doc, fh)
    return lines


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    return a == b


def _show(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return str(v)


# --------------------------------------------------------------------------- report

def format_result(res: IdentifyResult, cfg) -> str:
    def ms(v, s):
        return f"{v * 1e3:.1f} +- {s * 1e3:.1f} ms"

    lines = [f"identify: {res.rig_time_s:.1f} s of rig time"]
    if res.axes != cfg.sensor.axes.replace(" ", ""):
        lines.append(f"  sensor axes: {res.axes} (config says {cfg.sensor.axes}: set "
                     f"sensor.axes: \"{res.axes}\")")
    else:
        lines.append(f"  sensor axes: {res.axes} (as configured)")
    for name, f in (("x", res.x), ("y", res.y)):
        lines.append(f"  {name}: dead time {ms(f.dead_time_s, f.dead_time_std_s)} (command -> "
                     f"frame), servo lag {ms(f.lag_s, f.lag_std_s)}, zero offset "
                     f"{f.zero_offset_rad * 1e3:.1f} +- {f.zero_offset_std_rad * 1e3:.1f} mrad, "
                     f"backlash {f.backlash_rad * 1e3:.0f} +- {f.backlash_std_rad * 1e3:.0f} mrad, "
                     f"tilt gain {f.gain:.3f} +- {f.gain_std:.3f}, rolling resistance "
                     f"{f.rolling_m_s2:.3f} +- {f.rolling_std_m_s2:.3f} m/s^2")
    lines.append(f"  sensor noise beyond quantisation: {res.noise_m * 1e3:.2f} +- "
                 f"{res.noise_std_m * 1e3:.2f} mm")
    # x'' = ... - 5/7 mu_r g sgn(x')
    mu = 0.5 * (res.x.rolling_m_s2 + res.y.rolling_m_s2) * 7.0 / (5.0 * cfg.rig.g)
    lines.append(f"  rolling resistance mu_r ~ {mu:.4f} (config {cfg.friction.mu_r:g}; not written: "
                 "set friction.mu_r by hand if a roll-down test agrees)")
    for n in res.notes:
        lines.append(f"  note: {n}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command

def run_identify_command(cfg, args) -> int:
    """``balancer identify --port URL``: run the experiment on a rig, print, write."""
    from .clock import MonotonicClock
    from .link import Link, ProtocolMismatch
    from .runner import Runner

    if getattr(args, "plant_config", None):
        from .config import load_config
        from .simulation import identify_lockstep

        plant = load_config(args.plant_config)
        print(f"balancer identify: against the simulated rig of {plant.source} (virtual time)",
              file=sys.stderr)
        loop, _rig = identify_lockstep(cfg, plant)
        return finish(cfg, loop, args)
    url = args.port or cfg.serial.url
    clock = MonotonicClock()
    link = Link.from_config(cfg.serial, url, clock=clock)
    loop = IdentifyLoop(cfg, IdentifySettings(seed=cfg.sim.seed))
    runner = Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz)
    print(f"balancer identify: experiment on the rig at {url} (about "
          f"{loop.settings.duration_s:.0f} s once a ball is on the plate)", file=sys.stderr)
    try:
        runner.run(loop.settings.wait_s + loop.settings.duration_s + 5.0,
                   should_stop=lambda: loop.done)
    except ProtocolMismatch as exc:
        print(f"balancer identify: refusing to run: {exc}", file=sys.stderr)
        return 2
    finally:
        link.level_and_close()        # LEVEL first: never leave the plate tilted
    if loop.phase == "wait" and not loop.failure:
        loop.failure = (f"no answer from a rig at {url}" if not loop._link_up else
                        "no ball was seen")
    return finish(cfg, loop, args)


def finish(cfg, loop: IdentifyLoop, args) -> int:
    """Fit, print, write (shared by the real-rig and the simulated runs)."""
    from .errors import UsageError

    if loop.phase != "done":
        print(f"balancer identify: stopped: {loop.failure or 'the experiment did not finish'}",
              file=sys.stderr)
        return 1
    res = analyse(loop)
    changes = config_changes(cfg, res)
    if args.json:
        print(json.dumps({"result": res.to_dict(), "changes": changes}, indent=2,
                         default=float))
    else:
        print(format_result(res, cfg))
    if args.write:
        src = cfg.source
        try:
            lines = write_config(src, args.write, changes)
        except OSError as exc:
            raise UsageError(f"cannot write {args.write}: {exc.strerror or exc}") from None
        print(f"wrote {args.write} (from {src}):", file=sys.stderr)
        for line in lines:
            print("  " + line, file=sys.stderr)
    if args.plot:
        plot_fit(loop, res, args.plot)
        print(f"  plot: {args.plot}", file=sys.stderr)
    return 0


def plot_fit(loop: IdentifyLoop, res: IdentifyResult, path: str) -> None:
    """PNG: readings and commands of the closed-loop phases per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts, xy = loop.readings(loop.balance_start, loop.excite_start + loop.settings.excite_s)
    ct = np.asarray(loop.rec.cmd_t)
    cmd = np.asarray(loop.rec.cmd).reshape(-1, 2)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (ax, fit) in enumerate(zip(axes, (res.x, res.y))):
        ax.plot(ts - ts[0], xy[:, k] * 1e3, ".", ms=1.5, label="reading (mm)")
        ax2 = ax.twinx()
        ax2.plot(ct - ts[0], cmd[:, k] * 1e3, "r-", lw=0.5, label="command (mrad)")
        ax.set_ylabel(f"{'xy'[k]} (mm)")
        ax2.set_ylabel("command (mrad)")
        ax.set_title(f"{'xy'[k]}: dead time {fit.dead_time_s * 1e3:.1f} ms, lag "
                     f"{fit.lag_s * 1e3:.1f} ms, zero {fit.zero_offset_rad * 1e3:.1f} mrad",
                     fontsize=9)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
