"""The simulated hobby servo: exact lag + slew, PWM hold, deadband, clamp."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.config import ServoConfig
from balancer_daemon.sim.servo import Backlash, Servo

FRAME = 1.0 / 50.0


def make(tau=0.02, slew=5.0, deadband=0.0, pwm=50.0, angle_max=0.30, phi0=0.0) -> Servo:
    return Servo(tau, slew, deadband, pwm, angle_max, phi0)


def analytic(phi0: float, target: float, tau: float, slew: float, t: float) -> tuple[float, float]:
    """Angle and rate ``t`` s after the target was set: slew segment, then exponential."""
    e0 = target - phi0
    sgn = 1.0 if e0 >= 0 else -1.0
    thr = slew * tau
    t_slew = max(0.0, (abs(e0) - thr) / slew)
    if t < t_slew:
        return phi0 + sgn * slew * t, sgn * slew
    e = sgn * min(abs(e0), thr)
    if tau == 0.0:
        return target, 0.0
    e_t = e * math.exp(-(t - t_slew) / tau)
    return target - e_t, e_t / tau


# (tau, slew, phi0, command): pure exponential, slew then exponential, negative, pure slew
CASES = [
    (0.02, 5.0, 0.0, 0.05),      # |step| 0.05 < slew*tau = 0.1: exponential only
    (0.02, 5.0, 0.0, 0.25),      # slew for 30 ms, then exponential
    (0.02, 5.0, 0.1, -0.2),      # negative step with slew
    (0.05, 2.0, -0.1, 0.0),      # exactly at slew*tau = 0.1: exponential from the start
    (0.0, 5.0, 0.0, 0.2),        # no lag: pure slew limiter, arrives after 40 ms
    (0.01, 50.0, 0.0, 0.3),      # fast servo
]


@pytest.mark.parametrize("tau,slew,phi0,cmd", CASES)
def test_step_response_is_exact(tau, slew, phi0, cmd):
    s = make(tau=tau, slew=slew, phi0=phi0)
    s.command(cmd)
    s.advance(FRAME)                      # the first edge latches the command
    assert s.target == cmd and s.phi == phi0
    for dt in (0.001, 0.0137, 0.03, 0.04, 0.0555, 0.1, 0.25):
        s.advance(FRAME + dt)
        phi, rate = analytic(phi0, cmd, tau, slew, dt)
        assert s.phi == pytest.approx(phi, abs=1e-12), dt
        assert s.phidot == pytest.approx(rate, abs=1e-9), dt


@pytest.mark.parametrize("tau,slew,phi0,cmd", CASES)
def test_many_small_advances_equal_one_big(tau, slew, phi0, cmd):
    a = make(tau=tau, slew=slew, phi0=phi0)
    b = make(tau=tau, slew=slew, phi0=phi0)
    a.command(cmd)
    b.command(cmd)
    for k in range(1, 401):
        a.advance(k * 0.00025)
    b.advance(0.1)
    assert a.phi == pytest.approx(b.phi, abs=1e-13)
    assert a.phidot == pytest.approx(b.phidot, abs=1e-10)


def test_slew_rate_is_the_limit_and_its_end_is_a_kink():
    s = make(tau=0.02, slew=4.0)
    s.command(0.3)
    s.advance(FRAME)
    s.advance(FRAME + 0.01)
    assert s.phidot == 4.0
    assert s.phi == pytest.approx(0.04, abs=1e-15)
    assert s.next_kink == 2 * FRAME       # the next edge comes first
    s.advance(0.065)
    # the slew ends where the error is slew*tau = 0.08: (0.3 - 0.08) / 4 = 55 ms after the edge
    assert s.next_kink == pytest.approx(FRAME + 0.055, abs=1e-15)
    s.advance(FRAME + 0.055)
    assert s.phi == pytest.approx(0.3 - 0.08, abs=1e-15)
    assert s.phidot == pytest.approx(4.0) and s.next_kink == 4 * FRAME


@pytest.mark.parametrize("tau,slew,phi0,cmd", CASES)
def test_advance_mid_samples_the_midpoint(tau, slew, phi0, cmd):
    a = make(tau=tau, slew=slew, phi0=phi0)
    b = make(tau=tau, slew=slew, phi0=phi0)
    a.command(cmd)
    b.command(cmd)
    for k in range(1, 101):
        t1 = k * 0.0025
        b.advance(t1 - 0.00125)
        mid_b = (b.phi, b.phidot)
        b.advance(t1)
        mid_a = a.advance_mid(t1)
        assert mid_a == pytest.approx(mid_b, abs=1e-12)
        assert (a.phi, a.phidot, a.phidot_before, a.target) == pytest.approx(
            (b.phi, b.phidot, b.phidot_before, b.target), abs=1e-12)


# --------------------------------------------------------------------------- PWM hold

def test_command_mid_frame_waits_for_the_next_edge():
    s = make()
    s.advance(0.005)
    s.command(0.05)
    s.advance(FRAME - 1e-9)
    assert s.target == 0.0 and s.phi == 0.0 and s.phidot == 0.0
    s.advance(FRAME)
    assert s.target == 0.05
    assert s.phi == 0.0                   # it starts moving at the edge
    assert s.phidot == pytest.approx(0.05 / 0.02)
    assert s.phidot_before == 0.0         # left derivative: still at rest just before


def test_command_on_an_edge_waits_a_whole_frame():
    s = make()
    s.advance(FRAME)                      # edge at FRAME processed by this call
    s.command(0.05)
    s.advance(2 * FRAME - 1e-9)
    assert s.target == 0.0 and s.phi == 0.0
    s.advance(2 * FRAME)
    assert s.target == 0.05


def test_command_written_ahead_of_the_servo_time():
    """A command written at t=0.025 must not be latched by the edge at 0.02."""
    s = make()
    s.command(0.05, at_s=0.025)
    s.advance(FRAME)
    assert s.target == 0.0
    s.advance(2 * FRAME)
    assert s.target == 0.05


def test_only_the_latest_command_of_a_frame_counts():
    s = make()
    s.command(0.1)
    s.advance(0.01)
    s.command(-0.07)
    s.advance(FRAME)
    assert s.target == -0.07


def test_edges_are_at_multiples_of_the_frame():
    s = make(pwm=50.0)
    s.command(0.01)
    s.advance(0.5)
    assert s.next_edge == pytest.approx(0.52)


# --------------------------------------------------------------------------- deadband, clamp

def test_deadband_ignores_small_changes():
    s = make(deadband=0.002)
    s.command(0.0015)
    s.advance(FRAME)
    assert s.target == 0.0                # below the deadband: ignored
    s.command(0.0025)
    s.advance(2 * FRAME)
    assert s.target == 0.0025
    s.command(0.0025 + 0.0019)
    s.advance(3 * FRAME)
    assert s.target == 0.0025
    s.command(0.0025 - 0.002)             # exactly the deadband: taken
    s.advance(4 * FRAME)
    assert s.target == pytest.approx(0.0005)


def test_deadband_compares_with_the_target_not_the_last_command():
    """Creeping commands are taken once they add up to the deadband."""
    s = make(deadband=0.002)
    s.command(0.001)
    s.advance(FRAME)
    assert s.target == 0.0
    s.command(0.002)
    s.advance(2 * FRAME)
    assert s.target == 0.002


@pytest.mark.parametrize("cmd,expected", [(1.0, 0.3), (-2.0, -0.3), (0.29, 0.29), (0.3, 0.3)])
def test_commands_are_clamped(cmd, expected):
    s = make(angle_max=0.3)
    s.command(cmd)
    s.advance(FRAME)
    assert s.target == expected
    s.advance(2.0)
    assert s.phi == pytest.approx(expected, abs=1e-12)
    assert abs(s.phi) <= 0.3


def test_initial_angle_is_clamped_and_held():
    s = make(phi0=0.5, angle_max=0.3)
    assert s.phi == s.target == 0.3
    s.advance(1.0)
    assert s.phi == 0.3 and s.phidot == 0.0


# --------------------------------------------------------------------------- misc

def test_non_finite_command_and_time_going_back_are_errors():
    s = make()
    with pytest.raises(ValueError):
        s.command(float("nan"))
    s.advance(0.1)
    with pytest.raises(ValueError):
        s.advance(0.05)


def test_phidot_before_differs_only_at_a_changing_edge():
    s = make()
    s.command(0.05)
    s.advance(0.013)
    assert s.phidot_before == s.phidot
    s.advance(FRAME)
    s.command(-0.05)
    s.advance(2 * FRAME)
    assert s.phidot_before > 0.0 > s.phidot


def test_from_config_defaults():
    s = Servo.from_config(ServoConfig())
    assert (s.tau, s.slew, s.deadband, s.pwm_rate_hz, s.angle_max) == (0.02, 5.0, 0.002, 50.0,
                                                                       0.30)


def test_backlash_output_waits_inside_the_gap_then_follows():
    b = Backlash(0.02)
    assert b.follow(0.009) == 0.0 and b.side == 0 and b.rate(1.0) == 0.0
    assert b.follow(0.03) == pytest.approx(0.02) and b.side == 1
    assert b.rate(1.0) == 1.0 and b.rate(-1.0) == 0.0
    assert b.follow(0.015) == pytest.approx(0.02) and b.side == 0     # turned back: in the gap
    assert b.follow(-0.01) == pytest.approx(0.0) and b.side == -1     # pushed from the other side
    assert b.rate(-2.0) == -2.0


def test_per_axis_time_constant_from_config(cfg):
    cfg = cfg.replace(**{"servo.time_constant_s": [0.02, 0.05]})
    assert Servo.from_config(cfg, axis=0).tau == 0.02
    assert Servo.from_config(cfg, axis=1).tau == 0.05
