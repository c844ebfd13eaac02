"""AccelBias: a slow acceleration bias from the filter's velocity corrections of a still ball."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.estimator.bias import CONFIRM_S, STILL_FOR_S, STILL_SPEED_M_S, AccelBias

DT = 0.005


def still(b: AccelBias, n: int, dvx: float, dvy: float = 0.0) -> None:
    for _ in range(n):
        b.learn(dvx, dvy, 0.0, 0.0)


def test_the_shipped_gate():
    b = AccelBias(0.7, 0.5, DT)
    assert (STILL_SPEED_M_S, STILL_FOR_S, CONFIRM_S) == (0.02, 0.25, 0.1)
    assert (b.still_updates, b.confirm_updates) == (50, 20)


def test_it_learns_only_after_the_ball_has_been_still_long_enough():
    b = AccelBias(0.5, 1.0, DT, still_speed_m_s=0.02, still_for_s=0.25, confirm_s=0.0)
    still(b, 50, 0.001, -0.002)
    assert (b.x, b.y) == (0.0, 0.0)
    still(b, 1, 0.001, -0.002)
    # b += dv / tau from the 51st still update on
    assert b.x == pytest.approx(0.001 / 0.5, rel=1e-15)
    assert b.y == pytest.approx(-0.002 / 0.5, rel=1e-15)


def test_a_correction_counts_only_once_confirmed_by_a_still_ball():
    """confirm_s 0.02 s = 4 updates: a correction counts 4 updates later, and all pending
    ones are dropped when the ball moves (a kick's first correction)."""
    b = AccelBias(0.5, 1.0, DT, still_for_s=0.0, confirm_s=0.02)
    still(b, 1, 0.004)                # a kick's correction while the ball looks still ...
    still(b, 3, 0.0)
    assert b.x == 0.0                 # ... waiting
    b.learn(0.0, 0.0, 0.03, 0.0)      # ... and the ball moves: dropped
    still(b, 10, 0.0)
    assert b.x == 0.0
    still(b, 1, 0.004)
    still(b, 3, 0.0)
    assert b.x == 0.0
    still(b, 1, 0.0)                  # 4 still updates later it counts
    assert b.x == pytest.approx(0.004 / 0.5, rel=1e-15)


def test_a_moving_axis_does_not_learn_and_starts_counting_again():
    b = AccelBias(0.5, 1.0, DT, still_speed_m_s=0.02, still_for_s=0.05, confirm_s=0.0)  # 10
    still(b, 11, 0.001)
    assert b.x == pytest.approx(0.002, rel=1e-15)
    b.learn(0.001, 0.001, 0.03, 0.0)          # x moving: no learning on x; y still learns
    assert b.x == pytest.approx(0.002, rel=1e-15) and b.y == pytest.approx(0.002, rel=1e-15)
    still(b, 10, 0.001)
    assert b.x == pytest.approx(0.002, rel=1e-15)   # 10 still updates since: not yet
    still(b, 1, 0.001)
    assert b.x == pytest.approx(0.004, rel=1e-15)


def test_the_bias_follows_a_constant_acceleration_with_its_time_constant():
    """Fed the corrections a filter makes for an unmodelled acceleration a, ``dv = (a - b)
    dt``, the bias reaches ``a (1 - (1 - dt/tau)^n)``: 1 - 1/e after about tau."""
    tau, a = 0.7, 0.24
    b = AccelBias(tau, 1.0, DT, still_for_s=0.0, confirm_s=0.0)
    n = int(round(tau / DT))
    for _ in range(n):
        b.learn((a - b.x) * DT, 0.0, 0.0, 0.0)
    assert b.x == pytest.approx(a * (1.0 - (1.0 - DT / tau) ** n), rel=1e-12)
    assert b.x == pytest.approx(a * (1.0 - math.exp(-1.0)), rel=0.01)


def test_clamp_off_and_non_finite():
    b = AccelBias(0.1, 0.3, DT, still_for_s=0.0, confirm_s=0.0)
    still(b, 1, 1.0, -1.0)
    assert (b.x, b.y) == (0.3, -0.3)
    still(b, 1, math.nan, 0.0)
    assert (b.x, b.y) == (0.3, -0.3)
    b.learn(0.0, 0.0, math.inf, 0.0)
    assert (b.x, b.y) == (0.3, -0.3)
    b.reset()
    assert (b.x, b.y) == (0.0, 0.0)
    off = AccelBias(0.0, 0.3, DT, still_for_s=0.0)
    still(off, 100, 0.01)
    assert not off.enabled and (off.x, off.y) == (0.0, 0.0)


def test_from_config_reads_the_keys_and_the_scan_rate(cfg):
    c = cfg.replace(**{"estimator.bias_time_constant_s": 0.8, "estimator.bias_limit_m_s2": 0.4,
                       "sensor.scan_rate_hz": 100.0})
    b = AccelBias.from_config(c)
    assert (b.tau_s, b.limit, b.enabled) == (0.8, 0.4, True)
    assert (b.still_updates, b.confirm_updates) == (25, 10)       # 0.25 s and 0.1 s at 100 Hz


def test_the_estimator_composes_it_and_a_ball_loss_keeps_it(cfg):
    from balancer_daemon.estimator import BallEstimator
    est = BallEstimator(cfg)
    assert est.bias.enabled and est.bias.tau_s == cfg.estimator.bias_time_constant_s
    est.bias.x = 0.1                     # as if learnt
    est.reset("ball lost")
    assert est.bias.x == 0.1             # the plate is still off level
    assert not BallEstimator(cfg.replace(**{"estimator.bias_time_constant_s": 0.0})).bias.enabled
