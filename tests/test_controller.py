"""Controller: exact PID values with explicit dt, anti-windup and saturation tables, output
limits, non-finite inputs, bumpless changes, feedforward through the inverse model."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from balancer_daemon import controller as C
from balancer_daemon.controller import AxisPID, Controller
from balancer_daemon.model import InverseModel, RigParams, inverse_model
from balancer_daemon.trajectories import Reference

DT = 0.005


@pytest.fixture(scope="module")
def plain(cfg):
    """A friction-free rig and no feedforward: the PID terms alone reach the output."""
    return cfg.replace(**{"friction.b": 0.0, "friction.mu_r": 0.0, "friction.rho": 0.0,
                          "controller.kp": 40.0, "controller.ki": 20.0, "controller.kd": 11.0,
                          "controller.setpoint_weight": 1.0, "controller.integral_limit_m_s2": 0.3,
                          "controller.feedforward": False})


@pytest.fixture(scope="module")
def alpha(cfg):
    return InverseModel.from_params(RigParams.from_config(cfg)).alpha


def ref(x=0.0, vx=0.0, ax=0.0, y=0.0, vy=0.0, ay=0.0):
    return Reference(x, y, vx, vy, ax, ay)


def test_exact_pid_values_over_three_steps(plain, alpha):
    c = Controller(plain)
    assert c.model.alpha == pytest.approx(alpha)
    r, st_ = ref(x=0.001, vx=0.0), (0.0, -0.002, 0.0, 0.0)
    expected_i = 0.0
    for k in range(3):
        phx, phy = c.update(DT, r, st_)
        p = c.pid_x
        e = 0.001
        expected_i += 20.0 * e * DT
        assert p.p == pytest.approx(40.0 * e, rel=1e-15)
        assert p.d == pytest.approx(11.0 * (0.0 + 0.002), rel=1e-15)
        assert p.i == pytest.approx(expected_i, rel=1e-12)
        assert p.ff == 0.0
        assert phx == pytest.approx(alpha * (p.p + p.i + p.d), rel=1e-15)
        assert phy == 0.0 and c.pid_y.p == 0.0
        assert p.saturated == 0


def test_integral_only_near_the_target(plain):
    c = Controller(plain)
    zone = C.INTEGRAL_ZONE_M
    c.update(DT, ref(x=zone * 1.01), (0.0, 0.0, 0.0, 0.0))
    assert c.pid_x.i == 0.0                   # outside the zone: P and D only
    c.update(DT, ref(x=zone * 0.99), (0.0, 0.0, 0.0, 0.0))
    assert c.pid_x.i == pytest.approx(20.0 * zone * 0.99 * DT, rel=1e-12)


@pytest.mark.parametrize("rd,v,integrates", [
    (0.0, 0.004, True),         # reference at rest, ball slower than settled_speed
    (0.0, -0.004, True),
    (0.0, 0.006, False),        # ball moving
    (0.01, 0.0, False),         # a move is running
])
def test_the_integral_also_integrates_a_still_ball_outside_the_zone(alpha, rd, v, integrates):
    pid = AxisPID(25.0, 5.0, 10.0, 1.0, 0.3, integral_zone=0.005, settled_speed=0.005)
    e = 0.012                                       # beyond the zone
    pid.step(DT, e, rd, 0.0, 0.0, v, alpha, -10.0, 10.0)
    assert pid.i == (pytest.approx(5.0 * e * DT, rel=1e-12) if integrates else 0.0)


def test_settled_speed_zero_is_the_zone_alone(alpha):
    pid = AxisPID(25.0, 5.0, 10.0, 1.0, 0.3, integral_zone=0.005)
    pid.step(DT, 0.012, 0.0, 0.0, 0.0, 0.0, alpha, -10.0, 10.0)
    assert pid.i == 0.0


# --- anti-windup: (last output, error, bounds) -> does the integral integrate?
@pytest.mark.parametrize("name,e,lo,hi,integrates,sat", [
    ("free", 0.002, -0.25, 0.25, True, 0),
    ("high, error pushes up", 0.004, -0.25, 0.001, False, 1),
    ("high, error pulls down", -0.004, -0.25, -0.05, True, 1),
    ("low, error pushes down", -0.004, -0.001, 0.25, False, -1),
    ("low, error pulls up", 0.004, 0.05, 0.25, True, -1),
])
def test_anti_windup_case_table(alpha, name, e, lo, hi, integrates, sat):
    pid = AxisPID(40.0, 20.0, 11.0, 1.0, 0.3)
    pid.i = 0.01
    phi = pid.step(DT, e, 0.0, 0.0, 0.0, 0.0, alpha, lo, hi)
    if integrates:
        assert pid.i == pytest.approx(0.01 + 20.0 * e * DT, rel=1e-12), name
    else:
        assert pid.i == 0.01, name
    assert pid.saturated == sat
    assert lo <= phi <= hi


@pytest.mark.parametrize("i0,e,expected", [
    (0.2999, 0.004, 0.3),       # clamped at the limit
    (-0.2999, -0.004, -0.3),
    (0.5, 0.004, 0.5),          # beyond the clamp (after a bumpless transfer): may not grow
    (0.5, -0.004, 0.5 - 20.0 * 0.004 * DT),   # ... but may shrink
])
def test_integral_clamp_table(alpha, i0, e, expected):
    pid = AxisPID(40.0, 20.0, 11.0, 1.0, 0.3)
    pid.i = i0
    pid.step(DT, e, 0.0, 0.0, 0.0, 0.0, alpha, -10.0, 10.0)
    assert pid.i == pytest.approx(expected, rel=1e-12)


def test_slew_and_angle_limits_always_hold(plain):
    c = Controller(plain)
    far = ref(x=0.04)
    last = 0.0
    for k in range(40):
        phx, _ = c.update(DT, far, (0.0, 0.0, 0.0, 0.0))
        assert abs(phx - last) <= plain.limits.phidot_max * DT + 1e-15
        assert abs(phx) <= plain.limits.phi_max
        last = phx
    assert phx == plain.limits.phi_max
    assert c.pid_x.saturated == 1 and c.pid_x.i == 0.0    # never wound up


def test_dt_zero_negative_nan_or_huge(plain):
    c = Controller(plain)
    c.update(DT, ref(x=0.004), (0.0, 0.0, 0.0, 0.0))
    held = c.hold()
    for dt in (0.0, -1.0, math.nan):
        i0 = c.pid_x.i
        assert c.update(dt, ref(x=0.004), (0.0, 0.0, 0.0, 0.0)) == held
        assert c.pid_x.i == i0
    # a stalled host does not earn a big jump: the slew step is capped at two periods
    phx, _ = c.update(10.0, ref(x=0.04), (0.0, 0.0, 0.0, 0.0))
    assert phx - held[0] == pytest.approx(plain.limits.phidot_max * c.max_dt, rel=1e-12)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_anything_gives_the_level_move(plain, bad):
    c = Controller(plain)
    for _ in range(5):
        c.update(DT, ref(x=0.004, y=-0.004), (0.0, 0.0, 0.0, 0.0))
    px0, py0 = c.hold()
    for r, s in ((ref(x=bad), (0.0, 0.0, 0.0, 0.0)), (ref(), (bad, 0.0, 0.0, 0.0)),
                 (ref(ay=bad), (0.0, 0.0, 0.0, 0.0)), (ref(), (0.0, 0.0, 0.0, bad))):
        phx, phy = c.update(DT, r, s)
        assert math.isfinite(phx) and math.isfinite(phy)
        step = plain.limits.phidot_max * DT
        assert abs(phx) == pytest.approx(max(0.0, abs(px0) - step), abs=1e-15)
        assert c.pid_x.i == 0.0
        px0, py0 = phx, phy
    assert c.nonfinite == 4
    # a broken gain set through the attributes is caught after the computation (an infinite
    # one is clamped by the limits anyway; NaN slips through every comparison)
    c.pid_x.kp = math.nan
    phx, phy = c.update(DT, ref(x=0.001), (0.0, 0.0, 0.0, 0.0))
    assert math.isfinite(phx) and c.nonfinite == 5


def test_huge_finite_values_are_not_taken_for_non_finite_ones(plain):
    # their sum overflows to inf (the quick test fails), each one is finite: a real update
    # (the angle limit holds), not the level move
    c = Controller(plain)
    phx, phy = c.update(DT, ref(x=1e308, y=1e308), (0.0, 0.0, 0.0, 0.0))
    assert c.nonfinite == 0
    assert phx == phy == plain.limits.phidot_max * DT          # towards them, slew-limited
    # a NaN among them still is caught
    c.update(DT, ref(x=1e308, y=1e308, vx=math.nan), (0.0, 0.0, 0.0, 0.0))
    assert c.nonfinite == 1


def test_feedforward_is_the_inverse_model(cfg):
    """With zero error the output is exactly inverse_model(r'', x') (one axis moving)."""
    cfg = cfg.replace(**{"controller.feedforward": True})
    c = Controller(cfg)
    m = c.model
    for v, a in ((0.05, 0.3), (-0.02, -0.7), (0.0, 0.1), (1e-4, 0.0)):
        c.reset(phi_x=inverse_model(a, v, m), phi_y=0.0)   # start there: no slew limiting
        phx, phy = c.update(DT, ref(x=0.01, vx=v, ax=a), (0.01, v, 0.0, 0.0))
        assert phx == pytest.approx(inverse_model(a, v, m), rel=1e-12, abs=1e-15)
        assert c.pid_x.ff == pytest.approx(a + m.friction_phi(v) / m.alpha, rel=1e-12, abs=1e-15)
        assert phy == 0.0


def test_bumpless_gain_change(plain):
    cfg = plain.replace(**{"controller.ki": 0.0})
    c = Controller(cfg)
    r, s = ref(x=0.003, vx=0.01), (0.0, 0.02, 0.0, 0.0)
    for _ in range(3):
        before, _ = c.update(DT, r, s)
    c.set_gains(kp=80.0, kd=5.0)
    after, _ = c.update(DT, r, s)
    assert after == pytest.approx(before, rel=1e-12)    # no bump at the change
    assert c.pid_x.p == pytest.approx(80.0 * 0.003)
    assert c.gains == (80.0, 0.0, 5.0, 1.0)


def test_bumpless_setpoint_weight_and_feedforward_switch(cfg):
    cfg = cfg.replace(**{"controller.ki": 0.0})
    c = Controller(cfg)
    r, s = ref(x=0.003, vx=0.01, ax=0.2), (0.0, 0.02, 0.0, 0.0)
    for _ in range(3):
        before, _ = c.update(DT, r, s)
    c.set_gains(setpoint_weight=0.5)
    c.set_feedforward(False)
    after, _ = c.update(DT, r, s)
    # the FF term moved into the integral; the weighted reference starts at the last one
    assert after == pytest.approx(before, rel=1e-9)
    c.set_feedforward(True)
    again, _ = c.update(DT, r, s)
    assert again == pytest.approx(before, rel=1e-9)


def test_setpoint_weight_is_the_equivalent_prefilter(plain):
    """r_w = b r + (1 - b) lowpass(r), T_w = kp / ki: a reference step enters by b at once
    and the rest with T_w, and the ball still ends on target without integral action."""
    cfg = plain.replace(**{"controller.setpoint_weight": 0.5})
    c = Controller(cfg)
    pid = c.pid_x
    c.update(DT, ref(x=0.0), (0.0, 0.0, 0.0, 0.0))
    c.update(DT, ref(x=0.004), (0.0, 0.0, 0.0, 0.0))
    tw = 40.0 / 20.0
    lp = 0.004 * -math.expm1(-DT / tw)
    assert pid.weight_time_constant_s == tw
    assert pid.r_w == pytest.approx(0.5 * 0.004 + 0.5 * lp, rel=1e-12)
    assert pid.p == pytest.approx(40.0 * pid.r_w, rel=1e-12)
    for _ in range(4000):
        c.update(DT, ref(x=0.004), (0.004, 0.0, 0.0, 0.0))
    assert pid.r_w == pytest.approx(0.004, rel=1e-3)


def test_level_ramps_down_and_resets(plain):
    c = Controller(plain)
    c.reset(phi_x=0.2, phi_y=-0.06)
    c.pid_x.i = 0.2
    seq = [c.level(DT) for _ in range(10)]
    step = plain.limits.phidot_max * DT
    assert seq[0] == pytest.approx((0.2 - step, -0.06 + step))
    assert seq[2][1] == 0.0 and seq[-1] == (0.0, 0.0)
    assert c.pid_x.i == 0.0


def test_set_gains_validation(plain):
    c = Controller(plain)
    with pytest.raises(ValueError):
        c.set_gains(kp=-1.0)
    with pytest.raises(ValueError):
        c.set_gains(kd=math.nan)
    with pytest.raises(ValueError):
        c.set_gains(setpoint_weight=1.5)
    assert c.gains == (40.0, 20.0, 11.0, 1.0)


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.floats(min_value=-0.02, max_value=0.05),
                                    st.sampled_from([math.nan, math.inf, 0.0])),
                          finite, finite, finite, finite, finite), min_size=1, max_size=30))
def test_any_inputs_give_limited_finite_outputs(cfg, seq):
    c = Controller(cfg)
    last = (0.0, 0.0)
    lim = cfg.limits
    for dt, rx, rvx, ax, x, vx in seq:
        out = c.update(dt, Reference(rx, -rx, rvx, rvx, ax, ax), (x, vx, -x, vx))
        allowed = lim.phidot_max * (min(dt, c.max_dt) if dt > 0 else 0.0) + 1e-12
        for o, l in zip(out, last):
            assert math.isfinite(o) and abs(o) <= lim.phi_max
            assert abs(o - l) <= allowed
        last = out


def test_weight_time_constant_has_one_home():
    assert C.weight_time_constant(40.0, 5.0) == 8.0
    assert C.weight_time_constant(16.0, 0.0) == 0.25
    assert C.weight_time_constant(0.0, 0.0) == 0.0
    pid = AxisPID(40.0, 5.0, 12.0, setpoint_weight=0.5)
    assert pid.weight_time_constant_s == C.weight_time_constant(40.0, 5.0)
