"""DeadTimeObserver: the dead time beyond the believed one, from the filter's innovations."""

from __future__ import annotations

import math
import random

import pytest

from balancer_daemon.config import load_config
from balancer_daemon.estimator.ball import BallEstimator
from balancer_daemon.estimator.delay import APPLY_OFF_S, APPLY_ON_S, DeadTimeObserver
from balancer_daemon.estimator.kalman import AxisKalman

DT = 0.005
ALPHA = 0.1                  # rad per m/s^2 (the test's own rig: 0.02 rad is 0.2 m/s^2)
R = 0.0008 ** 2
ACCEL_VAR = 0.1 ** 2


def run_axis(true_delay_s: float, seconds: float, amp_rad: float = 0.02, freq_hz: float = 1.0,
             noise_m: float = 0.0005, seed: int = 1) -> DeadTimeObserver:
    """One axis: a ball driven by ``phi(t - true_delay)`` (truth) and a filter driven by
    ``phi(t - applied)`` (the observer's belief), readings with white noise."""
    rng = random.Random(seed)
    obs = DeadTimeObserver(0.1, -0.015, DT, ALPHA, R)
    kf, ky = AxisKalman(R), AxisKalman(R)
    kf.initialize(0.0, 0.0, R, 0.01)
    ky.initialize(0.0, 0.0, R, 0.01)

    def phi(t):
        return amp_rad * math.sin(2.0 * math.pi * freq_hz * t) if t > 0.0 else 0.0

    x = v = 0.0
    for k in range(int(seconds / DT)):
        t = (k + 1) * DT
        # truth: x'' = phi(t - d) / alpha  (semi-implicit, fine steps)
        for j in range(10):
            s = t - DT + (j + 0.5) * DT / 10
            v += phi(s - true_delay_s) / ALPHA * DT / 10
            x += v * DT / 10
        a_model = phi(t - 0.5 * DT - obs.applied) / ALPHA
        kf.predict(DT, a_model, ACCEL_VAR)
        ky.predict(DT, 0.0, ACCEL_VAR)
        obs.predicted(DT, phi(t - obs.applied), 0.0)
        z = x + rng.gauss(0.0, noise_m)
        e = z - kf.pos
        kf.update(z)
        ky.update(ky.pos)
        obs.updated(kf, ky, e, 0.0, True, True, True)
    return obs


def test_it_learns_an_unmodelled_dead_time_and_applies_it():
    obs = run_axis(0.06, 6.0)
    assert obs.d == pytest.approx(0.06, abs=0.012)
    assert obs.applied == pytest.approx(obs.d, abs=0.003)
    assert obs.updates > 0


def test_a_rig_that_matches_its_config_keeps_the_configured_delay():
    obs = run_axis(0.0, 6.0)
    assert abs(obs.d) < APPLY_OFF_S
    assert obs.applied == 0.0


def test_a_ball_at_rest_teaches_nothing():
    """A still ball's reading is off its cell's centre by the same amount every frame: that
    is no delay, and the speed gate keeps it out."""
    obs = DeadTimeObserver(0.1, -0.015, DT, ALPHA, R)
    kx, ky = AxisKalman(R), AxisKalman(R)
    kx.initialize(0.0, 0.0, R, 1e-6)
    ky.initialize(0.0, 0.0, R, 1e-6)
    for k in range(400):
        obs.predicted(DT, 0.001 * (k % 2), 0.0)     # the servo dithers, the ball does not move
        kx.predict(DT, 0.0, ACCEL_VAR)
        ky.predict(DT, 0.0, ACCEL_VAR)
        obs.updated(kx, ky, 0.001, -0.001, False, False, True)
    assert (obs.d, obs.applied, obs.updates) == (0.0, 0.0, 0)


def test_the_estimate_stays_within_its_bounds():
    obs = run_axis(0.25, 6.0)
    assert obs.d <= 0.1 + 1e-12
    obs = DeadTimeObserver(0.1, -0.015, DT, ALPHA, R)
    assert obs.min_s == -0.015
    assert DeadTimeObserver(0.1, 0.02, DT, ALPHA, R).min_s == 0.0


def test_the_applied_belief_switches_with_hysteresis_and_a_bounded_rate():
    obs = DeadTimeObserver(0.1, -0.015, DT, ALPHA, R, step_max_s=0.001)
    obs.d = 0.9 * APPLY_ON_S
    obs._apply()
    assert obs.applied == 0.0
    obs.d = 1.5 * APPLY_ON_S
    obs._apply()
    assert obs.applied == pytest.approx(0.001)
    for _ in range(100):
        obs._apply()
    assert obs.applied == pytest.approx(obs.d)
    obs.d = 0.5 * (APPLY_ON_S + APPLY_OFF_S)      # between the thresholds: still engaged
    obs._apply()
    assert obs.engaged
    obs.d = 0.5 * APPLY_OFF_S
    for _ in range(100):
        obs._apply()
    assert obs.applied == pytest.approx(0.0) and not obs.engaged


def test_the_estimator_builds_it_only_when_asked_and_moves_its_actuator_delay():
    cfg = load_config("config/balancer.yaml")
    assert BallEstimator(cfg).delay is None
    est = BallEstimator(cfg.replace(**{"estimator.dead_time_adapt": True,
                                       "estimator.dead_time_adapt_max_s": 0.05}))
    assert est.delay is not None and est.delay.max_s == 0.05
    assert est.delay.min_s == pytest.approx(-est.timing.actuator_delay_s)
    assert est.actuator_delay_s == est.timing.actuator_delay_s
