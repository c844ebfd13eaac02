"""FilterPair: both axes' filters in step, bit for bit what AxisKalman does axis by axis."""

from __future__ import annotations

import math
import random

from balancer_daemon.estimator.filters import FilterPair
from balancer_daemon.estimator.kalman import AxisKalman
from balancer_daemon.estimator.measurement import CellMeasurement, GaussianMeasurement

R = 0.0025 ** 2 / 12.0


def state(kf: AxisKalman) -> tuple:
    return (kf.pos, kf.vel, kf.P00, kf.P01, kf.P11, kf.x_prior, kf.P_prior, kf.dt, kf.u,
            kf.accel_var)


def test_the_pair_runs_each_axis_filter_exactly():
    rng = random.Random(5)
    pair, ax, ay = FilterPair(R), AxisKalman(R), AxisKalman(R)
    for kf in (pair.kx, ax):
        kf.initialize(0.003, -0.02, R, 0.01, 1e-6)
    for kf in (pair.ky, ay):
        kf.initialize(-0.01, 0.05, 2 * R, 0.02, -1e-6)
    for _ in range(200):
        dt, ux, uy = rng.choice([0.005, 0.0049, 0.0101]), rng.gauss(0, 1), rng.gauss(0, 1)
        pair.predict(dt, ux, uy, 0.3)
        ax.predict(dt, ux, 0.3)
        ay.predict(dt, uy, 0.3)
        assert state(pair.kx) == state(ax) and state(pair.ky) == state(ay)     # exactly
        zx, zy = ax.pos + rng.gauss(0, 1e-3), ay.pos + rng.gauss(0, 1e-3)
        assert pair.update(GaussianMeasurement(R, 0.00125), zx, zy) == ((zx, R), (zy, R))
        ax.update(zx)
        ay.update(zy)
        assert state(pair.kx) == state(ax) and state(pair.ky) == state(ay)


def test_an_update_that_leaves_a_state_not_finite_is_refused():
    pair = FilterPair(R)
    pair.start(0.0, 0.0, 0.0, 0.0, R, 1.0)
    assert pair.update(GaussianMeasurement(R, 0.00125), 0.0, 0.0) is not None
    assert pair.update(GaussianMeasurement(R, 0.00125), 0.0, math.nan) is None
    pair.start(0.0, 0.0, 0.0, 0.0, R, 1.0)
    pair.kx.P11 = 0.0                         # a covariance that is not positive
    assert pair.update(CellMeasurement(R, 0.00125), 1.0, 0.0) is None


def test_the_trace_records_each_operation_only_when_asked():
    pair = FilterPair(R)
    pair.start(0.001, 0.0, 0.0, 0.0, R, 1.0)
    pair.predict(0.005, 0.0, 0.0, 0.1)
    pair.skip()
    assert pair.trace is None
    pair.trace = []
    pair.start(0.001, 0.01, -0.002, 0.0, R, 0.5)
    pair.predict(0.005, 0.1, -0.1, 0.1)
    pair.skip()
    pair.update(GaussianMeasurement(R, 0.00125), 0.001, -0.002)
    pair.widen(0.01, 1e-6, 0.0, 1e-6, True, False)
    kinds = [e[0] for e in pair.trace]
    assert kinds == ["init", "predict", "skip", "update", "noise"]
    assert pair.trace[0] == ("init", 0.001, -0.002, 0.01, 0.0, R, 0.5)
    assert pair.trace[1][:5] == ("predict", 0.005, 0.1, -0.1, 0.1)
    assert pair.maneuvers == 1
