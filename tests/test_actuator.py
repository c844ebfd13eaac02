"""actuator: the backlash inverse, the deadband dither and the SERVO they make."""

from __future__ import annotations

import math

import pytest

from firmware_protocol import Servo

from balancer_daemon.actuator import BacklashInverse, DeadbandDither, ServoOutput
from balancer_daemon.model import InverseModel, RigParams
from balancer_daemon.sim.servo import Backlash


def test_reversals_jump_across_the_gap_and_holding_keeps_the_side():
    inv = BacklashInverse(0.010, 1.0)              # h = 5 mrad
    assert inv.command(0.002, -0.001, 0.25) == pytest.approx((0.007, -0.006), abs=1e-15)
    assert inv.command(0.003, -0.001, 0.25) == pytest.approx((0.008, -0.006), abs=1e-15)
    assert inv.command(0.001, 0.0, 0.25) == pytest.approx((-0.004, 0.005), abs=1e-15)


def test_it_inverts_the_simulated_play():
    """Through the simulator's play (sim/servo.Backlash), the plate ends where it was asked."""
    inv = BacklashInverse(0.015, 1.0)
    play = Backlash(0.015)
    for p in (0.01, 0.02, 0.015, -0.01, -0.012, 0.004, 0.004, 0.03):
        sx, _ = inv.command(p, 0.0, 0.25)
        assert play.follow(sx) == pytest.approx(p, abs=1e-15)


def test_share_limit_off_and_nan():
    half = BacklashInverse(0.010, 0.5)             # h = 2.5 mrad
    assert half.command(0.001, 0.0, 0.25)[0] == pytest.approx(0.0035, abs=1e-15)
    lim = BacklashInverse(0.010, 1.0)
    assert lim.command(0.248, -0.248, 0.25) == (0.25, -0.25)   # never beyond the angle limit
    off = BacklashInverse(0.010, 0.0)
    assert not off.enabled and off.command(0.1, -0.1, 0.25) == (0.1, -0.1)
    nan = BacklashInverse(0.010, 1.0)
    assert math.isnan(nan.command(math.nan, 0.0, 0.25)[0])
    assert nan.command(0.001, 0.0, 0.25)[0] == pytest.approx(0.006, abs=1e-15)   # not stuck


def test_from_config_is_off_unless_asked(cfg):
    assert not BacklashInverse.from_config(cfg.replace(**{"servo.backlash_rad": 0.015})).enabled
    on = cfg.replace(**{"servo.backlash_rad": 0.015, "controller.backlash_compensation": 1.0})
    assert BacklashInverse.from_config(on).command(0.001, 0.0, 0.25)[0] == pytest.approx(0.0085)


def test_dither_alternates_half_the_deadband_every_pwm_frame():
    d = DeadbandDither(0.002, 50.0, True)
    assert d.amplitude_rad == 0.001
    # frames [0, 20 ms), [20, 40 ms), ...: -a, +a, -a
    assert [d.offset(t) for t in (0.0, 0.019, 0.020, 0.039, 0.040)] == \
        [-0.001, -0.001, 0.001, 0.001, -0.001]
    assert d.offset(math.nan) == 0.0
    assert DeadbandDither(0.002, 50.0, False).offset(0.03) == 0.0
    assert DeadbandDither(0.0, 50.0, True).offset(0.03) == 0.0


def test_auto_dithers_only_a_sensor_that_resolves_the_dead_zone(cfg):
    """Dead zone width 2 deadband / (alpha kp): about 0.97 mm on the reference rig, so the
    2.5 mm cells are left alone and a 0.5 mm grid is dithered."""
    from balancer_daemon.model import InverseModel, RigParams
    alpha = InverseModel.from_params(RigParams.from_config(cfg)).alpha
    zone = 2.0 * cfg.servo.deadband_rad / (alpha * cfg.controller.kp)
    assert 0.0009 < zone < 0.0011
    assert not DeadbandDither.wanted(cfg, alpha)
    assert DeadbandDither.wanted(cfg.replace(**{"sensor.pitch_m": 0.0005}), alpha)
    assert DeadbandDither.wanted(cfg.replace(**{"controller.deadband_dither": "always"}), alpha)
    fine_off = cfg.replace(**{"sensor.pitch_m": 0.0001, "controller.deadband_dither": "never"})
    assert not DeadbandDither.wanted(fine_off, alpha)
    assert DeadbandDither.from_config(fine_off, alpha).amplitude_rad == 0.0


def test_servo_output_adds_play_dither_and_level_pose_in_that_order():
    out = ServoOutput(BacklashInverse(0.010, 1.0), DeadbandDither(0.002, 50.0, True),
                      (0.01, -0.02))
    # rising from 0: +5 mrad of play; frame 1 of 50 Hz (odd): +1 mrad of dither; the pose
    s = out.command(0.025, 0.002, -0.001, 0.25, at_rest=True)
    assert isinstance(s, Servo)
    assert (s.phi_x_rad, s.phi_y_rad) == pytest.approx((0.018, -0.025), abs=1e-15)
    # moving: no dither; y held at the play's far side (-6 mrad)
    s = out.command(0.045, 0.003, -0.001, 0.25, at_rest=False)
    assert (s.phi_x_rad, s.phi_y_rad) == pytest.approx((0.018, -0.026), abs=1e-15)


def test_servo_output_from_config_is_the_level_pose_alone_by_default(cfg):
    """The reference rig: no play believed, its 2.5 mm cells do not resolve the dead zone."""
    alpha = InverseModel.from_params(RigParams.from_config(cfg)).alpha
    out = ServoOutput.from_config(cfg, alpha, (0.003, -0.004))
    s = out.command(1.0, 0.1, -0.2, 0.25, at_rest=True)
    assert (s.phi_x_rad, s.phi_y_rad) == (0.1 + 0.003, -0.2 - 0.004)
