"""DeadTimePredictor and RollingGeometry: kinematics through the servo-command model, and
the conversion from the rolling centre back to the ball relative to the plate."""

from __future__ import annotations

import math
import random

import pytest

from balancer_daemon.estimator import AxisKalman
from balancer_daemon.estimator.predictor import DeadTimePredictor
from balancer_daemon.estimator.rolling import RollingGeometry
from balancer_daemon.estimator.servo_model import ServoCommandModel
from balancer_daemon.estimator.timing import EstimatorTiming
from balancer_daemon.model import (InverseModel, RigParams, linkage_tilts, tilt_from_servo,
                                   tilt_rate)


@pytest.fixture(scope="module")
def p(cfg):
    return RigParams.from_config(cfg)


@pytest.fixture(scope="module")
def model(p):
    return InverseModel.from_params(p)


def filters(x, vx, y, vy):
    kx, ky = AxisKalman(1e-6), AxisKalman(1e-6)
    kx.initialize(x, vx, 1e-6, 1.0)
    ky.initialize(y, vy, 1e-6, 1.0)
    return kx, ky


def test_rolling_offsets_are_r_theta_and_r_theta_rate(p):
    g = RollingGeometry(p.r_ball, p.r_p, p.d, 0.02)
    ox, oxd, oy, oyd = g.offsets(0.1, -0.2, 0.3, -0.1)
    assert ox == pytest.approx(p.r_ball * tilt_from_servo(0.1, p), rel=1e-15)
    assert oxd == pytest.approx(p.r_ball * tilt_rate(0.1, (0.3 - 0.1) / 0.02, p), rel=1e-14)
    assert oy == pytest.approx(p.r_ball * tilt_from_servo(-0.2, p), rel=1e-15)
    assert oyd == pytest.approx(p.r_ball * tilt_rate(-0.2, (-0.1 + 0.2) / 0.02, p), rel=1e-14)
    assert RollingGeometry(0.0, p.r_p, p.d, 0.02).offsets(0.1, 0.1, 0.2, 0.2) == (0.0, 0.0, 0.0, 0.0)


def test_rolling_offsets_are_the_models_linkage_to_the_last_bit(p):
    """offsets is model.linkage_tilts scaled by r_ball in the helper (the linkage's one
    home): the same floats as scaling its results, exactly, for angles and commands across
    the servo's range, both signs, at rest and turning."""
    rng = random.Random(8)
    for tau in (0.02, 0.0):
        g = RollingGeometry(p.r_ball, p.r_p, p.d, tau)
        for _ in range(2000):
            px, py, cx, cy = (rng.uniform(-1.2, 1.2) for _ in range(4))
            if rng.random() < 0.1:
                cx, cy = px, py
            rate = (lambda c, q: (c - q) / tau) if tau > 0.0 else (lambda c, q: 0.0)
            want = linkage_tilts(px, rate(cx, px), py, rate(cy, py), p.r_p, p.d)
            assert g.offsets(px, py, cx, cy) == tuple(p.r_ball * w for w in want)


def test_constant_angle_is_constant_acceleration(p, model):
    """Servo held at phi, no friction (ball at rest relative to the plate is friction-free
    only at v = 0, so start at rest): xi(T) = xi + a T^2/2 with a = phi / alpha."""
    servo = ServoCommandModel(0.02)
    servo.assume(0.05, -0.05)
    roll = RollingGeometry(p.r_ball, p.r_p, p.d, 0.02)
    pr = DeadTimePredictor(servo, model, roll, max_horizon_s=0.25)
    kx, ky = filters(0.01, 0.0, -0.01, 0.0)
    T = 0.015
    x, vx, y, vy = pr.predict(0.0, T, kx, ky, 0.0, 0.0)
    a = 0.05 / model.alpha
    assert pr.xi == pytest.approx((0.01 + 0.5 * a * T * T, a * T, -0.01 - 0.5 * a * T * T, -a * T),
                                  rel=1e-12)
    ox, oxd, oy, oyd = roll.offsets(0.05, -0.05, 0.05, -0.05)
    assert (x, vx, y, vy) == pytest.approx((pr.xi[0] - ox, pr.xi[1] - oxd, pr.xi[2] - oy,
                                            pr.xi[3] - oyd), rel=1e-12)
    # no horizon: the state itself; a horizon beyond the cap is cut to it
    assert pr.predict(0.0, 0.0, kx, ky, 0.0, 0.0)[0] == pytest.approx(0.01 - ox)
    pr.predict(0.0, 10.0, kx, ky, 0.0, 0.0)
    assert pr.xi[1] == pytest.approx(a * 0.25, rel=1e-9)


def test_friction_decelerates_a_rolling_ball(p, model):
    servo = ServoCommandModel(0.02)
    pr = DeadTimePredictor(servo, model, RollingGeometry(p.r_ball, p.r_p, p.d, 0.02), 0.25)
    kx, ky = filters(0.0, 0.1, 0.0, 0.0)
    _x, vx, _y, vy = pr.predict(0.0, 0.015, kx, ky, 0.1, 0.0)
    assert 0.0 < vx < 0.1 and vy == 0.0
    assert math.isfinite(pr.xi[0])


def test_timing_from_the_config(cfg):
    tm = EstimatorTiming.from_config(cfg)
    scan = 1.0 / cfg.sensor.scan_rate_hz
    assert tm.scan_period_s == scan
    assert tm.latency_s == cfg.sensor.latency_scans * scan
    # estimator.dead_time_s null: latency + mean PWM wait + servo.dead_time_s, entered once each
    assert tm.dead_time_s == pytest.approx(tm.latency_s + 0.5 / cfg.servo.pwm_rate_hz
                                           + cfg.servo.dead_time_s)
    assert tm.actuator_delay_s == pytest.approx(max(0.0, tm.dead_time_s - tm.latency_s))
    assert tm.servo_tau_s == cfg.servo.time_constant_s
    explicit = EstimatorTiming.from_config(cfg.replace(**{"estimator.dead_time_s": 0.04}))
    assert explicit.dead_time_s == 0.04
    uneven = EstimatorTiming.from_config(cfg.replace(**{"servo.time_constant_s": [0.02, 0.04]}))
    assert uneven.servo_tau_s == pytest.approx(0.03)
    short = EstimatorTiming.from_config(cfg.replace(**{"estimator.dead_time_s": 0.0}))
    assert short.actuator_delay_s == 0.0


def test_a_bias_adds_its_acceleration_over_the_horizon(p, model):
    """bias b: xi(T) gains b T^2/2, xi'(T) gains b T (exactly, on top of the servo's)."""
    servo = ServoCommandModel(0.02)
    servo.assume(0.03, 0.0)
    roll = RollingGeometry(p.r_ball, p.r_p, p.d, 0.02)
    pr = DeadTimePredictor(servo, model, roll, max_horizon_s=0.25)
    T = 0.02
    plain = pr.predict(0.0, T, *filters(0.01, 0.0, 0.0, 0.0), 0.0, 0.0)
    biased = pr.predict(0.0, T, *filters(0.01, 0.0, 0.0, 0.0), 0.0, 0.0, 0.2, -0.1)
    assert biased[0] - plain[0] == pytest.approx(0.5 * 0.2 * T * T, rel=1e-9)
    assert biased[1] - plain[1] == pytest.approx(0.2 * T, rel=1e-9)
    assert biased[2] - plain[2] == pytest.approx(-0.5 * 0.1 * T * T, rel=1e-9)
    assert biased[3] - plain[3] == pytest.approx(-0.1 * T, rel=1e-9)
