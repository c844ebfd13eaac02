"""AxisKalman: the hand-unrolled 2x2 filter against filterpy (the oracle), step by step."""

from __future__ import annotations

import random

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as fp_predict
from filterpy.kalman import update as fp_update

from balancer_daemon.estimator import AxisKalman, measurement_variance


def close(a, b, what="", scale=0.0):
    """Agreement to 1e-12 relative (``scale``: the size of the operands of a difference)."""
    a = np.asarray(a, dtype=float).reshape(-1)
    b = np.asarray(b, dtype=float).reshape(-1)
    assert a.shape == b.shape, what
    tol = 1e-12 * np.maximum(np.maximum(np.abs(a), np.abs(b)), scale) + 1e-18
    assert np.all(np.abs(a - b) <= tol), f"{what}: {a} vs {b} (diff {np.abs(a - b)})"


def _filterpy_pair(x0, v0, P00, P11, R):
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.x = np.array([[x0], [v0]])
    kf.P = np.array([[P00, 0.0], [0.0, P11]])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[R]])
    return kf, (kf.x.copy(), kf.P.copy())


def _fpmats(dt, var):
    F = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    Q = Q_discrete_white_noise(dim=2, dt=dt, var=var)
    return F, B, Q


def test_axis_kalman_matches_filterpy_step_by_step(cfg):
    """Random predicts (varying dt, u, Q), updates (varying z, R) and skipped updates:
    every x, P, prior, K, S, y equal filterpy's object and procedural API to 1e-12."""
    scan = 1.0 / cfg.sensor.scan_rate_hz
    rng = random.Random(1234)
    R0 = measurement_variance(cfg.sensor.pitch_m)
    mine = AxisKalman(R0)
    mine.initialize(0.012, -0.03, R0, 0.01)
    kf, (x, P) = _filterpy_pair(0.012, -0.03, R0, 0.01, R0)
    H = np.array([[1.0, 0.0]])
    for k in range(400):
        dt = rng.choice([scan, scan, scan, 2 * scan, 0.0049, 0.0012])
        u = rng.uniform(-1.5, 1.5)
        var = rng.choice([0.09, 0.25, 1.0])
        mine.predict(dt, u, var)
        F, B, Q = _fpmats(dt, var)
        kf.predict(u=np.array([[u]]), B=B, F=F, Q=Q)
        x, P = fp_predict(x, P, F=F, Q=Q, u=np.array([[u]]), B=B)
        close(mine.x_prior, kf.x_prior, f"x_prior {k}", scale=0.05)
        close(mine.P_prior, kf.P_prior, f"P_prior {k}")
        close(mine.x, x, f"procedural x {k}")
        close(mine.P, P, f"procedural P {k}")
        close(mine.F, F, "F")
        close(mine.B, B, "B")
        close(mine.Q, Q, "Q")
        r = rng.random()
        if r < 0.2:
            mine.skip_update()
            kf.update(None)
            x, P = fp_update(x, P, None, R0)
        else:
            z = mine.pos + rng.gauss(0.0, 0.001)
            Rk = R0 if r < 0.6 else rng.uniform(1e-8, 1e-6)
            mine.update(z, Rk)
            kf.update(z, R=Rk)
            x, P, y, K, S, _ll = fp_update(x, P, np.array([[z]]), np.array([[Rk]]), H,
                                           return_all=True)
            close(mine.K, kf.K, f"K {k}")
            close(mine.S, kf.S, f"S {k}")
            close(mine.y, kf.y, f"y {k}", scale=0.05)
            close(mine.K, K, f"procedural K {k}")
            close(mine.S, S, f"procedural S {k}")
            close(mine.y, y, f"procedural y {k}", scale=0.05)
            assert mine.mahalanobis == pytest.approx(kf.mahalanobis, rel=1e-12)
        close(mine.x_post, kf.x_post, f"x_post {k}")
        close(mine.P_post, kf.P_post, f"P_post {k}")
        close(mine.x, x, f"procedural x_post {k}")
        close(mine.P, P, f"procedural P_post {k}")


def test_finiteness_of_a_filter():
    a = AxisKalman(1e-6)
    assert a.is_finite()
    a.initialize(0.0, float("nan"), 1e-6, 1.0)
    assert not a.is_finite()
    a.initialize(0.0, 0.0, 0.0, 1.0)              # a covariance that is not positive
    assert not a.is_finite()
