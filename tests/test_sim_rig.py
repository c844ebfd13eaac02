"""The simulated rig: servos + plant + grid in fixed plant steps."""

from __future__ import annotations

import math
import dataclasses
import random

import pytest

from balancer_daemon.model import InverseModel, RigParams, forward_model_exact, tilt_from_servo
from balancer_daemon.sim.rig import SimulatedRig

TICK = 0.005


@pytest.fixture(scope="module")
def frictionless(cfg):
    return cfg.replace(**{"friction.b": 0.0, "friction.mu_r": 0.0, "friction.rho": 0.0,
                          "friction.C_d": 0.0})


@pytest.fixture(scope="module")
def p(cfg):
    """The reference rig's parameters."""
    return RigParams.from_config(cfg)


def at_rate(cfg, hz):
    # dataclasses.replace, not cfg.replace: the config refuses rates that are not multiples
    # of the control/PWM rates, but the rig itself must still keep its step grid at them.
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, plant_rate_hz=float(hz)))


def test_ball_on_a_level_plate_stays_put(cfg):
    rig = SimulatedRig(cfg, 0.020, -0.015)
    for k in range(1, 401):
        rig.advance_to(k * TICK)
        rig.command_servos(0.0, 0.0)
    assert rig.t == pytest.approx(2.0)
    assert rig.truth == (0.020, -0.015, 0.0, 0.0, 0.0, 0.0)
    assert rig.on_plate and rig.fell_off_at is None
    xm, ym, present, beams = rig.scan()
    assert present and 14 <= beams <= 16     # 7 or 8 per axis (8 unless on the grid)
    assert abs(xm - 0.020) <= 0.00125 and abs(ym + 0.015) <= 0.00125


def test_command_is_held_until_the_pwm_edge(cfg):
    rig = SimulatedRig(cfg)
    rig.command_servos(0.05, -0.05)
    rig.advance_to(0.0199)
    assert rig.truth[4:] == (0.0, 0.0)
    rig.advance_to(0.03)
    phx, phy = rig.truth[4:]
    assert phx > 0.0 > phy and phx == pytest.approx(-phy)


@pytest.mark.parametrize("name", ["frictionless", "reference"])
def test_positive_command_tilts_the_plate_and_the_ball_follows(cfg, frictionless, p, name):
    """Once the servo has settled the ball accelerates at 5/7 g sin(theta) (less friction)."""
    rig = SimulatedRig(frictionless if name == "frictionless" else cfg, -0.04, 0.0)
    rig.command_servos(0.02, 0.0)
    rig.advance_to(0.40)                  # edge at 20 ms + 19 time constants
    x0, _, vx0, _, phx, phy = rig.truth
    assert phx == pytest.approx(0.02, abs=1e-9) and phy == 0.0
    rig.advance_to(0.60)
    x1, y1, vx1, vy1, _, _ = rig.truth
    a = (vx1 - vx0) / 0.20
    theta = tilt_from_servo(0.02, p)
    assert theta > 0.0 and vx1 > vx0 > 0.0 and x1 > x0
    if name == "frictionless":
        assert a == pytest.approx(5.0 / 7.0 * p.g * math.sin(theta), rel=1e-6)
    else:
        assert a == pytest.approx(forward_model_exact(0.02, 0.5 * (vx0 + vx1), p), rel=0.02)
        assert a < 5.0 / 7.0 * p.g * math.sin(theta)
    assert y1 == 0.0 and vy1 == 0.0


def test_ball_falls_off_and_the_grid_loses_it(cfg):
    rig = SimulatedRig(cfg, 0.04, 0.0, 0.3, 0.0)
    rig.advance_to(0.1)
    assert not rig.on_plate
    assert 0.03 < rig.fell_off_at < 0.04          # ~(0.05 - 0.04) / 0.3 s, a little slower
    assert rig.scan() == (0.0, 0.0, False, 0)
    x = rig.truth[0]
    rig.advance_to(0.2)
    assert rig.truth[0] == x and rig.truth[2:4] == (0.0, 0.0)


def test_kick(cfg):
    rig = SimulatedRig(cfg)
    rig.kick(0.1, 0.0)
    assert rig.truth[2:4] == (0.1, 0.0)
    rig.advance_to(0.05)
    assert 0.0045 < rig.truth[0] < 0.005            # rolled 5 mm, friction takes a little


def closed_loop_commands(cfg, seconds=1.0):
    """Commands of a PD on the true state (the config's gains through the inverse model,
    clamped to limits.phi_max), tracking a 20 mm circle from a 2 kHz run: replayed open
    loop below, a closed-loop-like input."""
    alpha = InverseModel.from_params(RigParams.from_config(cfg)).alpha
    kp, kd, lim = cfg.controller.kp, cfg.controller.kd, cfg.limits.phi_max
    rig = SimulatedRig(at_rate(cfg, 2000), 0.02, -0.015)
    cmds = []
    for k in range(int(round(seconds / TICK))):
        rig.advance_to(k * TICK)
        x, y, vx, vy, _, _ = rig.truth
        w = 2.0 * math.pi * k * TICK
        c = tuple(max(-lim, min(lim, alpha * (-kp * (p - r) - kd * v)))
                  for p, r, v in ((x, 0.02 * math.cos(w), vx), (y, 0.02 * math.sin(w), vy)))
        cmds.append(c)
        rig.command_servos(*c)
    return cmds


def replay(cfg, cmds):
    rig = SimulatedRig(cfg, 0.02, -0.015)
    out = []
    for k, c in enumerate(cmds):
        rig.advance_to(k * TICK)
        out.append(rig.truth)
        rig.command_servos(*c)
    return out, rig


def test_fixed_steps_do_not_depend_on_how_time_is_asked_for(cfg):
    """Advancing in odd increments gives the same trajectory at the step times."""
    cmds = closed_loop_commands(cfg, 0.5)
    a, rig_a = replay(at_rate(cfg, 400), cmds)
    rig = SimulatedRig(at_rate(cfg, 400), 0.02, -0.015)
    for k, c in enumerate(cmds):
        rig.advance_to(k * TICK - 0.0013 if k else 0.0)   # between steps: remainder kept
        rig.advance_to(k * TICK)
        assert rig.truth == a[k]
        rig.command_servos(*c)


def test_commands_between_steps_are_latched_at_the_right_edge(cfg):
    """Commanded at 21 ms, when the servo has only been stepped to 20 ms: the edge at 20 ms
    must not take it."""
    rig = SimulatedRig(at_rate(cfg, 200))        # steps every 5 ms
    rig.advance_to(0.0249)                       # plant and servos at 20 ms
    rig.command_servos(0.1, 0.0)
    rig.advance_to(0.04)
    assert rig.truth[4] == 0.0
    assert rig.servo_x.target == 0.1             # latched at the 40 ms edge


def test_400hz_tracks_a_fine_reference_to_a_micrometre(cfg):
    """The recommended plant rate against 4 kHz, same commands (a 1 s closed-loop run)."""
    cmds = closed_loop_commands(cfg, 1.0)
    ref, _ = replay(at_rate(cfg, 4000), cmds)
    got, rig = replay(at_rate(cfg, 400), cmds)
    assert rig.on_plate
    err = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(ref, got))
    assert err < 1e-6


def test_slew_kinks_inside_a_step_are_integrated_exactly(frictionless):
    """A big command: the slew segment ends inside a 5 ms step; splitting there keeps RK4's
    order, so 200 Hz agrees with 4 kHz (frictionless, to isolate the servo input)."""
    cmds = [(0.22, -0.17)] * 4 + [(-0.13, 0.21)] * 8 + [(0.0, 0.0)] * 20
    ref, _ = replay(at_rate(frictionless, 4000), cmds)
    got, _ = replay(at_rate(frictionless, 200), cmds)
    err = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(ref, got))
    assert err < 1e-7


@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_random_commands_at_odd_rates_keep_the_step_grid(cfg, tau):
    """PWM edges off the step grid (300 Hz), commands between steps, a pure slew limiter."""
    cfg = at_rate(cfg.replace(**{"servo.time_constant_s": tau}), 300)
    rig = SimulatedRig(cfg)
    rng = random.Random(9)
    t = 0.0
    for _ in range(300):
        t += rng.uniform(0.0005, 0.006)
        rig.advance_to(t)
        rig.command_servos(rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01))
        phx = rig.truth[4]
        assert abs(phx) <= 0.01 + 1e-15
    assert rig.servo_x.t == rig.servo_y.t == int(t * 300 + 1e-6) / 300
    assert rig.plant.t == pytest.approx(rig.servo_x.t, abs=1e-12)


def test_noise_follows_the_seed(cfg):
    cfg = cfg.replace(**{"sensor.noise_m": 0.001, "sensor.dropout_prob": 0.1})
    r1, r2, r3 = SimulatedRig(cfg, seed=5), SimulatedRig(cfg, seed=5), SimulatedRig(cfg, seed=6)
    s1 = [r1.scan() for _ in range(50)]
    assert s1 == [r2.scan() for _ in range(50)]
    assert s1 != [r3.scan() for _ in range(50)]
    assert SimulatedRig(cfg).seed == cfg.sim.seed


def test_time_cannot_go_back(cfg):
    rig = SimulatedRig(cfg)
    rig.advance_to(0.1)
    with pytest.raises(ValueError):
        rig.advance_to(0.05)


def _first_motion(rig, cmd=0.05, until=0.3):
    """Time at which the plate input first moves after a command at t = 0."""
    rig.command_servos(cmd, 0.0)
    base = rig.truth[4]
    t = 0.0
    while t < until:
        t = round(t + 0.0025, 6)
        rig.advance_to(t)
        if abs(rig.truth[4] - base) > 1e-9:
            return t
    return math.inf


def test_dead_time_delays_the_servo_by_that_much(cfg):
    t0 = _first_motion(SimulatedRig(cfg))
    t1 = _first_motion(SimulatedRig(cfg.replace(**{"servo.dead_time_s": 0.060})))
    # the first PWM edge after the command, then the first edge after the delayed command
    assert t0 == pytest.approx(0.0225, abs=0.003)
    assert t1 == pytest.approx(0.0825, abs=0.003)


def test_zero_offset_tilts_the_plate_at_servo_zero_and_is_levelled_by_the_offset(cfg):
    cfg = cfg.replace(**{"servo.zero_offset_rad": [0.02, -0.01]})
    tilted = SimulatedRig(cfg)
    for k in range(1, 101):
        tilted.advance_to(k * TICK)
        tilted.command_servos(0.0, 0.0)
    x, y = tilted.truth[:2]
    assert x < -1e-3 and y > 1e-3          # rolls toward -x, +y (plate sees -offset)
    level = SimulatedRig(cfg)
    for k in range(1, 101):
        level.command_servos(0.02, -0.01)
        level.advance_to(k * TICK)
    assert level.truth[4:] == pytest.approx((0.0, 0.0), abs=1e-12)
    # only the first PWM frame and the lag (before the offset reached the servo) moved it
    assert abs(level.truth[0]) < 0.1 * abs(x) and abs(level.truth[1]) < 0.1 * abs(y)


def test_per_axis_lag(cfg):
    cfg = cfg.replace(**{"servo.time_constant_s": [0.01, 0.05]})
    rig = SimulatedRig(cfg)
    rig.command_servos(0.02, 0.02)
    rig.advance_to(0.02 + 0.03)             # 30 ms after the first edge
    phx, phy = rig.truth[4:]
    assert phx == pytest.approx(0.02 * (1 - math.exp(-3.0)), rel=1e-6)
    assert phy == pytest.approx(0.02 * (1 - math.exp(-0.6)), rel=1e-6)


def test_backlash_swallows_a_small_reversal(cfg):
    cfg = cfg.replace(**{"servo.backlash_rad": 0.015})
    rig = SimulatedRig(cfg)
    rig.command_servos(0.03, 0.0)
    rig.advance_to(0.5)
    assert rig.truth[4] == pytest.approx(0.03 - 0.0075, abs=1e-6)
    rig.command_servos(0.03 - 0.01, 0.0)    # back by less than the play: the plate stays
    rig.advance_to(1.0)
    assert rig.truth[4] == pytest.approx(0.03 - 0.0075, abs=1e-6)
    rig.command_servos(0.0, 0.0)            # back by more: pushed from the other side
    rig.advance_to(1.5)
    assert rig.truth[4] == pytest.approx(0.0075, abs=1e-6)


def test_the_grid_reports_in_its_own_axes(cfg):
    rig = SimulatedRig(cfg.replace(**{"sensor.axes": "y,-x"}), 0.02, -0.01)
    xm, ym, present, _ = rig.scan()
    assert present and xm == pytest.approx(-0.01, abs=0.00125) and ym == pytest.approx(-0.02, abs=0.00125)
