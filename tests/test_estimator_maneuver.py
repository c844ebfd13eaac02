"""Manoeuvre noise (estimator/maneuver.py)."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.estimator import maneuver as M


def test_off_adds_nothing():
    assert M.maneuver_noise(0.01, 1e-6, False) == (0.0, 0.0, 0.0)


def test_only_the_excess_over_the_threshold_is_a_kick(monkeypatch):
    monkeypatch.setattr(M, "MANEUVER_SIGMA", 3.0)
    S, T = 4e-6, M.MANEUVER_AGE_S
    y = 3.0 * math.sqrt(S) + 0.002                 # 2 mm beyond the threshold
    q00, q01, q11 = M.maneuver_noise(y, S, True)
    assert q11 == pytest.approx((0.002 / T) ** 2, rel=1e-12)     # dv ~ excess / T
    assert (q00, q01) == pytest.approx((q11 * T * T, q11 * T), rel=1e-12)
    assert M.maneuver_noise(-y, S, True) == (q00, q01, q11)      # either sign


def test_widen_adds_the_noise_to_both_filters_and_logs_it(monkeypatch):
    from balancer_daemon.estimator.kalman import AxisKalman

    monkeypatch.setattr(M, "MANEUVER_SIGMA", 3.0)
    kx, ky = AxisKalman(1e-6), AxisKalman(1e-6)
    for kf in (kx, ky):
        kf.initialize(0.0, 0.0, 1e-6, 1e-4)
    before = (kx.P11, ky.P11)
    trace: list = []
    S = 2e-6
    M.widen(kx, ky, 0.01, S, 0.0, S, True, False, trace)
    q = M.maneuver_noise(0.01, S, True)
    assert kx.P11 == pytest.approx(before[0] + q[2], rel=1e-12)
    assert ky.P11 == before[1]                        # the y axis was not flagged
    assert trace and trace[0][0] == "noise" and trace[0][1] == q
