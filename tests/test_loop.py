"""ControlLoop: closed loop on a test plant (30 mm to the centre, shaped step, kick), the
safety property under any input, state transitions, telemetry and purity."""

from __future__ import annotations

import dataclasses
import math
import time

import pytest
from hypothesis import given, settings, strategies as st

from balancer_daemon.loop import ControlLoop, TelemetryRecord
from balancer_daemon.sim import metrics as M
from balancer_daemon.sim.firmware import FirmwareEmulator
from balancer_daemon.sim.rig import SimulatedRig
from balancer_daemon.supervisor import State
from balancer_daemon.trajectories import Circle, Hold, Step
from firmware_protocol import Ball, FrameDecoder, Hello, Level, Servo, encode

#: a hand-tuned alternative to the config's gains (overrides of the reference config)
RECOMMENDED_KEYS = {"estimator.process_accel_std_m_s2": 0.1, "estimator.dead_time_s": 0.015,
                    "controller.kp": 40.0, "controller.ki": 5.0, "controller.kd": 12.0}
TICK_PHASE = 0.0005


def period_s(cfg) -> float:
    """The control period of ``cfg``, s."""
    return 1.0 / cfg.controller.rate_hz


def scan_s(cfg) -> float:
    """The sensor's scan period of ``cfg``, s."""
    return 1.0 / cfg.sensor.scan_rate_hz


@pytest.fixture(scope="module")
def recommended(cfg):
    return cfg.replace(**RECOMMENDED_KEYS)


@pytest.fixture(scope="module")
def period(cfg):
    return period_s(cfg)


# --------------------------------------------------------------------------- the simulated rig

class SimRig:
    """The simulator's rig (servos, plant, IR grid) behind its firmware emulator, without the
    link: the emulator's frames are decoded here and the newest BALL handed to the loop."""

    def __init__(self, cfg, x0=(0.0, 0.0), v0=(0.0, 0.0)):
        self.rig = SimulatedRig(cfg, x0[0], x0[1], v0[0], v0[1])
        self._decoder = FrameDecoder()
        self._balls: list = []
        self.firmware = FirmwareEmulator(cfg, self.rig, send=self._from_firmware)
        self.firmware.boot(0.0)
        self.firmware.receive(encode(Hello()), 0.0)     # open a session: BALL frames flow
        self.max_abs = 0.0

    def _from_firmware(self, data: bytes) -> None:
        self._balls.extend(m for m in self._decoder.feed(data) if isinstance(m, Ball))

    def advance(self, t):
        self.firmware.advance(t)
        x, y = self.rig.truth[:2]
        self.max_abs = max(self.max_abs, abs(x), abs(y))

    def kick(self, t, dvx, dvy):
        self.firmware.advance(max(self.firmware.t, t))
        self.rig.kick(dvx, dvy)

    def command(self, cmd, t):
        if cmd is not None:
            self.firmware.receive(encode(cmd), t)

    def newest_frame(self):
        frame = self._balls[-1] if self._balls else None
        self._balls.clear()
        return frame


def run_closed_loop(cfg, trajectory, seconds, x0=(0.0, 0.0), v0=(0.0, 0.0), kicks=()):
    """Returns ``(loop, rig, out)``, ``out`` a list of ``(t, x_true, y_true, record, cmd)``."""
    rig = SimRig(cfg, x0, v0)
    loop = ControlLoop(cfg, trajectory, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    kicks = list(kicks)
    out = []
    period = period_s(cfg)
    for k in range(int(round(seconds / period))):
        now = k * period + TICK_PHASE
        while kicks and kicks[0][0] <= now:
            t_kick, dvx, dvy = kicks.pop(0)
            rig.kick(t_kick, dvx, dvy)
        rig.advance(now)
        cmd, rec = loop.step(now, rig.newest_frame())
        rig.command(cmd, now)
        x, y = rig.rig.truth[:2]
        out.append((now, x, y, rec, cmd))
    return loop, rig, out


def settling(out, t0, target, band):
    """Settling time by the metrics module (the simulator's scoring of the same run)."""
    t, x, y = zip(*((o[0], o[1], o[2]) for o in out))
    return M.settling_time(t, x, y, target, t0, band)


def rms_mm(out, t0, target=(0.0, 0.0)):
    t, x, y = zip(*((o[0], o[1], o[2]) for o in out))
    n = len(t)
    return M.rms_distance_mm(t, x, y, [target[0]] * n, [target[1]] * n, t0)


# --------------------------------------------------------------------------- closed loop

def test_brings_a_ball_from_30mm_to_the_centre_and_holds_it(recommended, capsys):
    """The ball placed 30 mm off, reference the centre: it comes in, never leaves the plate,
    ends within 1 mm and stays."""
    loop, rig, out = run_closed_loop(recommended, Hold(0.0, 0.0), 4.0, x0=(0.03, 0.0))
    assert loop.supervisor.state is State.BALANCING
    assert loop.last_error == ""
    assert rig.max_abs < 0.5 * recommended.rig.L - recommended.rig.r_ball
    undershoot = max(0.0, -min(x for t, x, *_ in out))          # past the centre, m
    ts = settling(out, 0.0, (0.0, 0.0), 0.001)
    final = max(math.hypot(x, y) for t, x, y, *_ in out if t >= 3.0)
    ss = rms_mm(out, 3.0)
    with capsys.disabled():
        print(f"\n[loop] 30 mm -> centre (hard): 1 mm settling {ts:.3f} s, overshoot "
              f"{100 * undershoot / 0.03:.2f} %, steady-state RMS {ss:.3f} mm, "
              f"worst in the last second {final * 1e3:.2f} mm")
    assert final < 1.0e-3
    assert ss < 0.5
    assert ts < 1.5


def test_shaped_step_meets_the_tuning_target(recommended, capsys):
    """30 mm to the centre along a 0.5 s minimum-jerk step: settling (max(2 %, 1 mm) band)
    and overshoot within the issue's targets."""
    t_step = 0.5
    traj = Step(t_step, 0.03, 0.0, 0.0, 0.0, shape_s=0.5)
    loop, rig, out = run_closed_loop(recommended, traj, 3.5, x0=(0.03, 0.0))
    ts = settling(out, t_step, (0.0, 0.0), max(0.02 * 0.03, 0.001))
    po = 100 * max(0.0, -min(x for t, x, *_ in out if t >= t_step)) / 0.03
    ss = rms_mm(out, 2.5)
    track = max(abs(x - traj.at(t).x) for t, x, *_ in out if t >= t_step) * 1e3
    with capsys.disabled():
        print(f"\n[loop] 30 mm shaped step (0.5 s min-jerk): settling {ts:.3f} s, overshoot "
              f"{po:.2f} %, steady-state RMS {ss:.3f} mm, worst tracking error {track:.2f} mm")
    assert loop.last_error == ""
    assert ts <= 0.6
    assert po <= 3.0
    assert ss <= 0.4


def test_kick_deviation_stays_within_15mm(recommended, capsys):
    loop, rig, out = run_closed_loop(recommended, Hold(0.0, 0.0), 3.0, kicks=((1.0, 0.1, 0.0),))
    dev = max(math.hypot(x, y) for t, x, y, *_ in out if t >= 1.0) * 1e3
    back = settling(out, 1.0, (0.0, 0.0), 0.002)
    with capsys.disabled():
        print(f"\n[loop] 0.1 m/s kick: max deviation {dev:.2f} mm, back within 2 mm after "
              f"{back:.2f} s")
    assert loop.supervisor.state is State.BALANCING
    assert dev <= 15.0
    assert back <= 1.0


def test_config_default_gains_also_bring_the_ball_in(cfg):
    loop, rig, out = run_closed_loop(cfg, Hold(0.0, 0.0), 4.0, x0=(0.03, 0.0))
    assert max(math.hypot(x, y) for t, x, y, *_ in out if t >= 3.0) < 1.5e-3
    assert rig.max_abs < 0.5 * cfg.rig.L


def test_follows_a_circle(recommended):
    circ = Circle(0.02, 3.0)
    loop, rig, out = run_closed_loop(recommended, circ, 6.0, x0=(0.02, 0.0))
    err = [math.hypot(x - circ.at(t).x, y - circ.at(t).y) for t, x, y, *_ in out if t >= 3.0]
    assert math.sqrt(sum(e * e for e in err) / len(err)) < 1.5e-3


# --------------------------------------------------------------------------- safety property

def _frame(us, x, y, present):
    return Ball(us & 0xFFFF_FFFF, x, y, present, 16 if present else 0)


wild = st.one_of(st.floats(min_value=-0.06, max_value=0.06), st.sampled_from(
    [math.nan, math.inf, -math.inf, 1e9, -0.9, 0.0]))
#: a plausible frame: one scan later, the ball near (10, -5) mm
good = st.one_of(st.just((5000, 0.01, -0.005, True)),
                 st.tuples(st.just(5000), st.floats(min_value=0.0097, max_value=0.0103),
                           st.floats(min_value=-0.0053, max_value=-0.0047), st.just(True)))
bad = st.tuples(st.one_of(st.just(5000), st.integers(-2**32, 2**33)), wild, wild, st.booleans())
#: a tick's dt, s; "period" stands for one control period (the config is the test's fixture)
tick = st.tuples(st.just("tick"),
                 st.one_of(st.just("period"), st.just("period"),
                           st.floats(min_value=-0.02, max_value=0.2),
                           st.sampled_from([0.0, math.nan, 5.0])),
                 st.one_of(good, good, good, good, good, bad, st.none()))
event = st.one_of(*([tick] * 20), st.sampled_from([("up",), ("down",), ("handshake",), ("reset",), ("fault",),
                                   ("clear",)]))


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.lists(event, min_size=10, max_size=150), st.sampled_from([{}, RECOMMENDED_KEYS]))
def test_every_command_is_finite_and_within_angle_and_slew_limits(cfg, period, events, overrides):
    """Whatever arrives (NaN, inf, absent balls, jumps, wrapped or backward timestamps,
    dt <= 0, link events), step() never raises and every SERVO command is finite and within
    phi_max and phidot_max of the previous one."""
    cfg = cfg.replace(**overrides)
    loop = ControlLoop(cfg, Circle(0.02, 2.0))
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    lim = cfg.limits
    now, us = 0.0, 0
    last_cmd = (0.0, 0.0)          # what the servo was last told (level after events)
    last_t = None
    # start from a balanced ball, so the random part also hits the closed loop
    warm_up = [("tick", period, (5000, 0.01, -0.005, True))] * 10
    for ev in warm_up + list(events):
        kind = ev[0]
        if kind != "tick":
            {"up": lambda: loop.link_up(now), "down": lambda: loop.link_down(now, "test"),
             "handshake": lambda: loop.link_handshaking(now),
             "reset": lambda: loop.firmware_reset(now),
             "fault": lambda: loop.fault(now, "test fault"),
             "clear": lambda: loop.clear_fault(now)}[kind]()
            last_cmd, last_t = (0.0, 0.0), None
            continue
        _, dt, fr = ev
        dt = period if dt == "period" else dt
        now = now + dt if dt == dt else math.nan
        frame = None
        if fr is not None:
            dus, x, y, present = fr
            us += dus
            frame = _frame(us, x, y, present)
        cmd, rec = loop.step(now, frame)
        assert isinstance(rec, TelemetryRecord)
        if cmd is None or isinstance(cmd, Level):
            last_cmd, last_t = (0.0, 0.0), None
            continue
        assert isinstance(cmd, Servo)
        for v, l in ((cmd.phi_x_rad, last_cmd[0]), (cmd.phi_y_rad, last_cmd[1])):
            assert math.isfinite(v)
            assert abs(v) <= lim.phi_max
            if last_t is not None and now == now:
                gap = max(0.0, now - last_t)
                assert abs(v - l) <= lim.phidot_max * gap + 1e-12
        last_cmd = (cmd.phi_x_rad, cmd.phi_y_rad)
        if now == now:
            last_t = now
        if now != now:
            now = loop._last_now or 0.0
    assert loop.last_error == ""
    STATES_SEEN.update(tr[2] for tr in loop.supervisor.transitions)


STATES_SEEN: set = set()


def test_the_property_test_reached_every_state():
    """The generated sequences do exercise the closed loop, not just the idle states."""
    if not STATES_SEEN:
        pytest.skip("run together with the property test")
    assert {State.BALANCING, State.BALL_LOST, State.FAULT, State.LEVEL} <= STATES_SEEN


# --------------------------------------------------------------------------- states, telemetry

def feed(loop, t0, n, x=0.01, y=0.0, present=True, us0=None):
    """n ticks with a frame each (one scan apart); returns the commands and records."""
    out = []
    period, scan = period_s(loop.cfg), scan_s(loop.cfg)
    for k in range(n):
        now = t0 + k * period
        us = int(round((now if us0 is None else us0 + k * scan) * 1e6))
        out.append(loop.step(now, Ball(us & 0xFFFF_FFFF, x, y, present, 16 if present else 0)))
    return out


def test_state_walk_through_the_whole_machine(cfg):
    loop = ControlLoop(cfg)
    sup = loop.supervisor
    cmd, rec = loop.step(0.0, Ball(0, 0.01, 0.0, True, 16))
    assert cmd is None and sup.state is State.DISCONNECTED and math.isnan(rec.phi_x)
    loop.link_handshaking(0.01)
    assert loop.step(0.02, None)[0] is None and sup.state is State.HANDSHAKE
    loop.link_up(0.03)
    assert sup.state is State.LEVEL
    # a ball: acquired after a few consistent frames
    res = feed(loop, 0.04, 8)
    assert sup.state is State.BALANCING
    assert "acquired" in sup.reason
    assert all(isinstance(c, Servo) for c, _ in res)
    # the ball disappears: BALL_LOST after lost_after_missing absent frames
    res = feed(loop, 0.2, cfg.estimator.lost_after_missing + 2, present=False)
    assert sup.state is State.BALL_LOST and "absent" in sup.reason
    cmds = [c for c, _ in res]
    assert all(isinstance(c, Servo) for c in cmds)
    assert all(math.isnan(r.p_x) for _, r in res[-2:])            # no PID outside BALANCING
    assert loop.controller.pid_x.i == 0.0
    # it comes back: LEVEL, then BALANCING
    feed(loop, 0.5, 1)
    assert sup.state is State.LEVEL and "again" in sup.reason
    feed(loop, 0.51, 6)
    assert sup.state is State.BALANCING
    # a servo fault: latched, Level() every tick, through link events
    loop.fault(0.6, "servo fault")
    assert loop.step(0.61, None)[0] == Level()
    loop.link_down(0.62, "cable")
    loop.link_handshaking(0.63)
    loop.link_up(0.64)
    assert sup.state is State.FAULT
    loop.clear_fault(0.65)
    assert sup.state is State.LEVEL
    # an unexpected BOOT: handshake again, estimator forgets the old sensor clock
    loop.firmware_reset(0.7)
    assert sup.state is State.HANDSHAKE and not loop.estimator.initialized
    assert loop.estimator.offset_s is None
    loop.link_down(0.8, "unplugged")
    assert sup.state is State.DISCONNECTED
    reasons = [tr[3] for tr in sup.transitions]
    assert reasons[0] == "link open, handshake in progress"
    assert all(isinstance(tr[0], float) and isinstance(tr[1], State) for tr in sup.transitions)


def test_level_ramps_within_the_slew_limit(cfg, period):
    loop = ControlLoop(cfg)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    loop.controller.reset(phi_x=0.2, phi_y=-0.2)         # as if balancing a moment ago
    prev = (0.2, -0.2)
    for k in range(1, 20):
        cmd, _ = loop.step(k * period, None)
        assert isinstance(cmd, Servo)
        for v, p in ((cmd.phi_x_rad, prev[0]), (cmd.phi_y_rad, prev[1])):
            assert abs(v - p) <= cfg.limits.phidot_max * period + 1e-15
        prev = (cmd.phi_x_rad, cmd.phi_y_rad)
    assert prev == (0.0, 0.0)


def test_telemetry_record_fields_and_nan_semantics(cfg):
    names = [f.name for f in dataclasses.fields(TelemetryRecord)]
    assert names[:23] == ["t", "state", "present", "x_meas", "y_meas", "x_est", "y_est",
                          "vx_est", "vy_est", "x_ref", "y_ref", "phi_x", "phi_y", "p_x", "i_x",
                          "d_x", "ff_x", "p_y", "i_y", "d_y", "ff_y", "outliers", "missing"]
    loop = ControlLoop(cfg, Step(0.0, 0.0, 0.0, 0.01, 0.0), t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    res = feed(loop, 0.005, 10, x=0.004)
    cmd, rec = res[-1]
    assert rec.state == "BALANCING" and rec.present
    assert (rec.x_meas, rec.y_meas) == (0.004, 0.0)
    assert rec.x_ref == 0.01                           # the reference at t, not previewed
    assert (rec.phi_x, rec.phi_y) == (cmd.phi_x_rad, cmd.phi_y_rad)
    # the terms add up to the commanded acceleration (no limit active here)
    alpha = loop.model.alpha
    assert alpha * (rec.p_x + rec.i_x + rec.d_x + rec.ff_x) == pytest.approx(rec.phi_x, abs=1e-12)
    assert math.isfinite(rec.x_pred)
    cmd, rec = loop.step(0.06, None)
    assert not rec.present and math.isnan(rec.x_meas)
    assert rec.outliers == 0 and rec.missing == 0


def test_step_is_pure(cfg, monkeypatch):
    """No clock reads inside step (the runner owns time)."""
    loop = ControlLoop(cfg)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)

    def boom(*a, **k):
        raise AssertionError("step() read a clock")

    for name in ("time", "monotonic", "perf_counter", "monotonic_ns", "perf_counter_ns",
                 "time_ns", "sleep"):
        monkeypatch.setattr(time, name, boom)
    feed(loop, 0.005, 20)
    loop.step(0.2, None)
    assert loop.last_error == ""


def test_bumpless_gain_change_through_the_loop(cfg, period):
    loop = ControlLoop(cfg.replace(**{"controller.ki": 0.0}))
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    feed(loop, 0.005, 30, x=0.003)
    c_before = loop.controller.hold()
    loop.set_gains(kp=60.0, kd=8.0)
    cmd, _ = loop.step(30 * period + 0.005, Ball(int(round((30 * period + 0.005) * 1e6)), 0.003,
                                                  0.0, True, 16))
    # the output moves only by the controller's ordinary update, not by the gain change
    assert abs(cmd.phi_x_rad - c_before[0]) < 0.01
    assert loop.controller.gains[:3] == (60.0, 0.0, 8.0)


def test_set_trajectory_restarts_the_reference_clock(cfg):
    loop = ControlLoop(cfg)
    loop.set_trajectory(Step(1.0, 0.0, 0.0, 0.02, 0.0), t0=5.0)
    assert loop.trajectory.at(5.5 - loop.t0).x == 0.0
    assert loop.trajectory.at(6.5 - loop.t0).x == 0.02
    loop.set_trajectory(None, 0.0)
    assert isinstance(loop.trajectory, Hold)


def test_the_kick_recovery_hears_each_new_hold_once_when_balancing_starts(cfg, period):
    # its brace waits until the reference has rested a while: a Hold rests from the first
    # balancing tick on, a new Hold (a jump) from the first tick after it was set
    loop = ControlLoop(cfg, Hold(0.0, 0.0))
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    rec = loop.recovery
    out = feed(loop, 0.0, 40, x=0.0)
    first = next(r.t for _c, r in out if r.state == "BALANCING")
    assert (rec.ref_x, rec.ref_y) == (0.0, 0.0)
    assert rec.t_moved == pytest.approx(first + loop.preview_s, abs=1e-12)
    t_rested = rec.t_moved
    feed(loop, 40 * period, 20, x=0.0)
    assert rec.t_moved == t_rested                   # still resting since then
    loop.set_trajectory(Hold(0.002, 0.0), t0=60 * period)
    out = feed(loop, 60 * period, 3, x=0.0)
    assert rec.ref_x == 0.002 and out[0][1].state == "BALANCING"
    assert rec.t_moved == pytest.approx(loop.preview_s, abs=1e-12)    # trajectory time 0


def test_feedforward_follows_the_plate_rotation_along_a_planned_move(cfg):
    """Along a planned move the FF term is model.feedforward_accel of the reference read one
    servo lag after the preview (plus the friction feedforward): the rotation's fling and
    the large angle are asked for, not just r''."""
    from balancer_daemon.model import feedforward_accel, friction_phi_2d
    from balancer_daemon.trajectories import Move, planning_limits

    move = Move(0.05, 0.0, 0.0, 0.03, 0.0, planning_limits(cfg))
    loop = ControlLoop(cfg, move, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    records = [rec for _cmd, rec in feed(loop, 0.005, 30, x=0.0)]
    checked, gap = 0, 0.0
    for rec in records:
        if rec.state != "BALANCING":
            continue
        t_ff = rec.t - loop.t0 + loop.preview_s + loop.ff_lead_s
        r = move.at(t_ff)
        jx, jy = move.jerk(t_ff)
        fx, fy = feedforward_accel(r.x, r.y, r.ax, r.ay, jx, jy, loop.params, loop.model)
        # the controller adds the friction at the predicted velocity (< 0.2 m/s here)
        fric = abs(friction_phi_2d(0.2, 0.0, loop.model)[0]) / loop.model.alpha
        assert abs(rec.ff_x - fx) <= fric
        gap = max(gap, abs(fx - r.ax))
        checked += 1
    # the correction (fling + large angle) is several times what friction could hide
    assert checked > 20 and gap > 3 * fric


# --------------------------------------------------------------------------- beliefs about the rig

def _level_loop(cfg):
    loop = ControlLoop(cfg, Hold(0.0, 0.0))
    loop.link_up(0.0)
    return loop


def test_the_believed_zero_offset_is_added_to_every_command(cfg, period):
    loop = _level_loop(cfg.replace(**{"servo.zero_offset_rad": [0.02, -0.01]}))
    cmd = None
    for k in range(100):                  # level pose, slewed to from the offset
        cmd, rec = loop.step(k * period, None)
    assert isinstance(cmd, Servo)
    assert (cmd.phi_x_rad, cmd.phi_y_rad) == pytest.approx((0.02, -0.01))
    assert (rec.phi_x, rec.phi_y) == pytest.approx((0.0, 0.0))     # telemetry: from level


@pytest.mark.parametrize("axes", ["-x,y", "y,x", "y,-x", "-y,-x"])
def test_the_believed_sensor_axes_are_undone(cfg, period, axes):
    from balancer_daemon.model import parse_axes, plate_to_sensor

    loop = _level_loop(cfg.replace(**{"sensor.axes": axes}))
    a, b = plate_to_sensor(parse_axes(axes), 0.010, -0.020)
    for k in range(8):
        loop.step(k * period, Ball(int(k * scan_s(cfg) * 1e6), a, b, True, 16))
    assert (loop.estimator.z_x, loop.estimator.z_y) == pytest.approx((0.010, -0.020))
