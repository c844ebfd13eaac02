"""Measurement strategies: the cell update is the truncated prior, the registry builds a
strategy by name, and the steady-state gain the design uses is the filter's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from balancer_daemon.estimator import AxisKalman, BallEstimator, measurement_variance
from balancer_daemon.estimator import measurement as M
from balancer_daemon.estimator.measurement import (CellMeasurement, GaussianMeasurement,
                                                   MeasurementModel, cell_pseudo_measurement,
                                                   make_measurement_model, steady_state_gain,
                                                   truncated_normal_moments)


@pytest.fixture(scope="module")
def pitch(cfg):
    """The IR grid's beam pitch, m."""
    return cfg.sensor.pitch_m


@pytest.fixture(scope="module")
def scan(cfg):
    """The sensor's scan period, s."""
    return 1.0 / cfg.sensor.scan_rate_hz


def test_cell_update_is_the_truncated_prior(pitch):
    """The pseudo-measurement reproduces the truncated-Gaussian moments exactly, and the
    velocity moves by the prior's regression P01/P00."""
    kf = AxisKalman(measurement_variance(pitch))
    kf.initialize(0.0101, 0.05, 4e-7, 0.02, P01=2e-5)
    m, v = truncated_normal_moments(kf.pos, kf.P00, 0.01, 0.0125)
    pos0, vel0, P00, P01 = kf.pos, kf.vel, kf.P00, kf.P01
    z, R = cell_pseudo_measurement(kf.pos, kf.P00, 0.01125, 0.00125)
    kf.update(z, R)
    assert kf.pos == pytest.approx(m, rel=1e-12)
    assert kf.P00 == pytest.approx(v, rel=1e-9)
    assert kf.vel == pytest.approx(vel0 + P01 / P00 * (m - pos0), rel=1e-12)
    # a prior well inside a wide cell learns nothing
    kf.initialize(0.0, 0.0, 1e-8, 1e-3)
    assert cell_pseudo_measurement(kf.pos, kf.P00, 0.0, 0.00125) is None


@pytest.mark.parametrize("mu,var,a,b", [
    (0.0, 1.0, -1.0, 1.0), (0.3, 0.5, 0.0, 2.0), (0.0, 1.0, 2.0, 3.0), (0.0, 1.0, -6.0, -3.5),
    (0.0, 1e-8, 1e-3, 2e-3),                      # cell 10 sigma away: the tail formula
    (0.0, 1e-8, -2e-3, -1e-3), (0.01, 4e-7, 0.0075, 0.01),
])
def test_truncated_normal_moments_against_quadrature(mu, var, a, b):
    s = math.sqrt(var)
    # integrate on a fine grid in the region where the mass is (near the nearest edge)
    lo, hi = max(a, mu - 12 * s), min(b, mu + 12 * s)
    if lo >= hi:       # all the mass at an edge: integrate next to it
        lo, hi = (a, a + 40 * s * s / max(abs(a - mu), s)) if a > mu else (b - 40 * s * s / max(abs(b - mu), s), b)
    x = np.linspace(lo, hi, 400001)
    w = np.exp(-0.5 * ((x - mu) / s) ** 2 - 0.5 * ((max(a - mu, mu - b, 0.0) / s) ** 2) * 0)
    # shift the exponent for numerical range
    logw = -0.5 * ((x - mu) / s) ** 2
    w = np.exp(logw - logw.max())
    m_ref = np.trapezoid(w * x, x) / np.trapezoid(w, x)
    v_ref = np.trapezoid(w * (x - m_ref) ** 2, x) / np.trapezoid(w, x)
    m, v = truncated_normal_moments(mu, var, a, b)
    assert m == pytest.approx(m_ref, rel=1e-6, abs=1e-6 * (b - a))
    assert v == pytest.approx(v_ref, rel=2e-3)
    # a caller that has sqrt(var) already passes it: the very same result
    assert truncated_normal_moments(mu, var, a, b, math.sqrt(var)) == (m, v)


def test_the_registry_builds_each_strategy_by_name(pitch):
    R = measurement_variance(pitch)
    assert set(M.MEASUREMENT_MODELS) == {"cell", "gaussian"}
    for name, cls in M.MEASUREMENT_MODELS.items():
        m = make_measurement_model(name, R, 0.5 * pitch)
        assert type(m) is cls and m.name == name and m.R == R and m.half_width_m == 0.5 * pitch
    with pytest.raises(ValueError, match="measurement_model must be one of 'cell', 'gaussian'"):
        make_measurement_model("kalman2", R, 0.5 * pitch)


def test_a_third_strategy_is_one_registered_class(cfg, pitch, scan, monkeypatch):
    """What the estimator runs comes from the registry: a new class registered under a name
    is what BallEstimator uses for that name (the config's choices are config.py's)."""
    seen = []

    class Halved(GaussianMeasurement):
        name = "halved"

        def update(self, kx, ky, zx, zy):
            seen.append((zx, zy))
            kx.update(zx, 4.0 * self.R)
            ky.update(zy, 4.0 * self.R)
            return (zx, 4.0 * self.R), (zy, 4.0 * self.R)

    monkeypatch.setitem(M.MEASUREMENT_MODELS, "halved", Halved)
    cfg = cfg.replace(**{"estimator.measurement_model": "gaussian"})
    est = BallEstimator(cfg)
    est.measurement = make_measurement_model("halved", est.R, 0.5 * pitch)
    from firmware_protocol import Ball
    for k in range(4):
        est.process(k * scan, Ball(k * 5000, 0.001, 0.0, True, 16))
    assert len(seen) == 3 and est.measurement_model == "halved"
    assert est.kx.R == est.R and est.kx.S == pytest.approx(est.kx.P_prior[0][0] + 4.0 * est.R)


def test_gaussian_and_cell_updates_report_what_they_used(pitch):
    R = measurement_variance(pitch)
    kx, ky = AxisKalman(R), AxisKalman(R)
    kx.initialize(0.0, 0.0, R, 1.0)
    ky.initialize(0.0, 0.0, R, 1.0)
    mx, my = GaussianMeasurement(R, 0.5 * pitch).update(kx, ky, 0.001, -0.001)
    assert mx == (0.001, R) and my == (-0.001, R)
    assert kx.y == 0.001 and ky.y == -0.001
    # the cell update on a prior well inside the cell: no update, the posterior is the prior
    kx.initialize(0.0, 0.0, 1e-10, 1.0)
    ky.initialize(0.0, 0.0, 1e-10, 1.0)
    mx, my = CellMeasurement(R, 0.5 * pitch).update(kx, ky, 0.0, 0.0)
    assert mx is None and my is None and kx.x_post == kx.x_prior
    assert isinstance(CellMeasurement(R, 1.0), MeasurementModel)


def test_steady_state_gain_of_each_update(cfg, pitch, scan):
    """Gaussian: the Riccati fixed point (filterpy agreement is in test_design.py).  Cell: a
    deterministic mean gain, positive and below the Gaussian one (a reading on a held ball
    tells less than white noise of variance pitch^2/12 would), with the same sign pattern."""
    R, var = measurement_variance(pitch), cfg.estimator.process_accel_std_m_s2 ** 2
    g = steady_state_gain(make_measurement_model("gaussian", R, 0.5 * pitch), scan, var)
    cell = make_measurement_model("cell", R, 0.5 * pitch)
    c = steady_state_gain(cell, scan, var)
    assert c == steady_state_gain(cell, scan, var)                 # deterministic
    assert 0.0 < c[0] < g[0] and 0.0 < c[1] < g[1]
    # the average does not depend on the window once past the warm-up
    c2 = steady_state_gain(cell, scan, var, warmup=6000, steps=16000)
    assert c2 == pytest.approx(c, rel=0.02)
    assert all(math.isfinite(v) for v in c + g)
    assert np.isfinite(np.asarray(c)).all()


def test_the_config_offers_exactly_the_registered_strategies():
    """config.py (a leaf module: it imports nothing of the estimator) lists the choices of
    estimator.measurement_model itself; this keeps that list and the registry one set, so a
    third strategy that is registered but not offered (or the reverse) fails here."""
    import dataclasses

    from balancer_daemon.config import EstimatorConfig

    field = {f.name: f for f in dataclasses.fields(EstimatorConfig)}["measurement_model"]
    assert set(field.metadata["choices"]) == set(M.MEASUREMENT_MODELS)


@pytest.mark.parametrize("mu,P00,z,noise_var", [
    (0.0101, 4e-7, 0.01125, 2.5e-7), (0.0128, 1e-7, 0.01125, 1e-8), (0.0, 1e-6, 0.00375, 4e-7)])
def test_soft_cell_update_is_the_prior_times_the_soft_cell(mu, P00, z, noise_var):
    """The soft cell's pseudo-measurement reproduces the moments of the prior times
    ``Phi((z + h - x)/s) - Phi((z - h - x)/s)`` (quadrature); no noise is the hard cell."""
    h = 0.00125
    x = np.linspace(mu - 10 * math.sqrt(P00), mu + 10 * math.sqrt(P00), 200001)
    sd = math.sqrt(noise_var)
    erf = np.vectorize(math.erf)
    like = 0.5 * (erf((z + h - x) / (sd * math.sqrt(2))) - erf((z - h - x) / (sd * math.sqrt(2))))
    w = np.exp(-0.5 * (x - mu) ** 2 / P00) * like
    m = float(np.sum(w * x) / np.sum(w))
    v = float(np.sum(w * (x - m) ** 2) / np.sum(w))
    kf = AxisKalman(1e-6)
    kf.initialize(mu, 0.0, P00, 0.02, P01=1e-5)
    z_eff, R_eff = M.soft_cell_pseudo_measurement(mu, P00, z, h, noise_var)
    kf.update(z_eff, R_eff)
    assert kf.pos == pytest.approx(m, rel=1e-6, abs=1e-10)
    assert kf.P00 == pytest.approx(v, rel=1e-4)
    assert M.soft_cell_pseudo_measurement(mu, P00, z, h, 0.0) == pytest.approx(
        cell_pseudo_measurement(mu, P00, z, h), rel=1e-12)


def test_the_cell_strategy_softens_its_edges_when_retuned(pitch):
    cell = CellMeasurement(measurement_variance(pitch), 0.5 * pitch)
    kx, ky = AxisKalman(cell.R), AxisKalman(cell.R)
    for k in (kx, ky):
        k.initialize(0.0128, 0.0, 1e-7, 0.02)
    hard = cell.update(kx, ky, 0.01125, 0.01125)
    cell.retune(2 * cell.R, 0.5 * pitch + 1e-4, 1e-8)
    assert (cell.R, cell.half_width_m, cell.noise_var) == (2 * measurement_variance(pitch),
                                                           0.5 * pitch + 1e-4, 1e-8)
    for k in (kx, ky):
        k.initialize(0.0128, 0.0, 1e-7, 0.02)
    soft = cell.update(kx, ky, 0.01125, 0.01125)
    assert soft[0] == M.soft_cell_pseudo_measurement(0.0128, 1e-7, 0.01125, 0.5 * pitch + 1e-4,
                                                     1e-8)
    # a reading whose cell edge sits 1.6 sigma inside the prior pins it less when soft
    assert soft[0][1] > hard[0][1]


def test_the_cell_is_half_a_pitch_widened_by_two_declared_sigmas(cfg):
    """One home for the cell's width: the estimator's strategy, the design's gain and the
    noise observer's widened cell all start from it."""
    assert M.cell_half_width(0.01, 0.0) == 0.005
    assert M.cell_half_width(0.01, 0.0003) == 0.005 + 0.0006
    strategy = M.measurement_from_config(cfg, 1e-6)
    assert strategy.half_width_m == M.cell_half_width(cfg.sensor.pitch_m,
                                                      cfg.estimator.measurement_std_m)
