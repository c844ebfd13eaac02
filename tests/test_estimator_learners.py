"""OnlineLearners: which learners run, decided once from the config, and a noise retune."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.estimator.kalman import AxisKalman, measurement_variance
from balancer_daemon.estimator.learners import OnlineLearners
from balancer_daemon.estimator.measurement import CellMeasurement
from balancer_daemon.estimator.noise import cell_for_noise


def learners(cfg, **keys):
    c = cfg.replace(**{f"estimator.{k}": v for k, v in keys.items()})
    return OnlineLearners.from_config(c, 0.7, 0.02, measurement_variance(c.sensor.pitch_m))


def test_a_learner_that_is_off_has_no_per_tick_entry(cfg):
    off = learners(cfg, noise_window_s=0.0, bias_time_constant_s=0.0, dead_time_adapt=False)
    assert off.observe is None and off.bias_on is None and off.delay is None
    on = learners(cfg, noise_window_s=2.0, bias_time_constant_s=0.7, dead_time_adapt=True)
    assert on.observe == on.noise.observe and on.bias_on is on.bias and on.delay is not None


def test_a_noise_figure_retunes_the_filters_the_cell_and_the_delay_learner(cfg):
    lr = learners(cfg, noise_window_s=2.0, dead_time_adapt=True, measurement_std_m=0.0)
    pitch = cfg.sensor.pitch_m
    kx, ky, cell = AxisKalman(1.0), AxisKalman(1.0), CellMeasurement(1.0, 0.5 * pitch)
    lr.noise.std_m = 0.0004
    R = lr.retune(kx, ky, cell)
    assert R == measurement_variance(pitch, 0.0004)
    assert kx.R == ky.R == cell.R == lr.delay.var == R
    half, soft = cell_for_noise(pitch, 0.0, 0.0004)
    assert cell.half_width_m == half and cell.noise_var == pytest.approx(soft)
    assert cell.half_width_m > 0.5 * pitch and math.isfinite(cell.noise_var)


def test_the_delay_learner_takes_an_update_and_says_what_it_applies(cfg):
    """delay_updated is DeadTimeObserver.updated with the axes the strategy used."""
    lr, ref = learners(cfg, dead_time_adapt=True), learners(cfg, dead_time_adapt=True)
    kx, ky = AxisKalman(1e-6), AxisKalman(1e-6)
    kx.initialize(0.0, 0.05, 1e-6, 1e-3)
    for k in range(200):
        for d in (lr.delay, ref.delay):
            d.predicted(0.005, 0.02 * math.sin(0.1 * k), 0.0, 0.05, 0.0)
        y = 2e-4 * math.cos(0.1 * k)
        ref.delay.updated(kx, ky, y, 0.0, True, False, True)
        got = lr.delay_updated(kx, ky, y, 0.0, ((0.0, 1e-6), None), True)
        assert got == ref.delay.applied == lr.delay.applied
        assert (lr.delay.d, lr.delay.updates) == (ref.delay.d, ref.delay.updates)
    assert lr.delay.updates > 0 and lr.delay.d != 0.0
