"""identify_fit: the tilt-test mapping and the dynamics fit on data made by a known model."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from balancer_daemon.identify_fit import (Recording, _double_integral, _lag, _play, fit_axes,
                                          fit_axis, sensor_noise)
from balancer_daemon.model import plate_to_sensor

ALPHA = 7 * 0.09 / (5 * 9.81 * 0.08)      # the reference rig's rad per m/s^2
DT = 0.001


def _tilt_recording(mapping, drift=(0.0, 0.0), seed=0):
    """Doublets on servo x then y; the ball (plate frame) from the model, read through
    ``mapping`` on 2.5 mm cells."""
    t = np.arange(0.0, 0.6, DT)
    cmd = np.zeros((t.size, 2))
    for k, t0 in ((0, 0.05), (1, 0.21)):
        cmd[(t >= t0) & (t < t0 + 0.08), k] = 0.1
        cmd[(t >= t0 + 0.08) & (t < t0 + 0.16), k] = -0.1
    delayed = np.vstack([np.zeros((30, 2)), cmd[:-30]])                # 30 ms dead time
    plate = np.column_stack([_double_integral(delayed[:, k] / ALPHA + drift[k], DT)
                             for k in (0, 1)])
    rec = Recording()
    for i in range(0, t.size, 5):
        rec.cmd_t.append(float(t[i]))
        rec.cmd.append(tuple(cmd[i]))
        a, b = plate_to_sensor(mapping, plate[i, 0], plate[i, 1])
        rec.meas_t.append(float(t[i]))
        rec.meas.append((round(a / 0.0025) * 0.0025, round(b / 0.0025) * 0.0025))
    return rec


@pytest.mark.parametrize("mapping", [((0, 1.0), (1, 1.0)), ((0, -1.0), (1, 1.0)),
                                     ((1, 1.0), (0, 1.0)), ((1, -1.0), (0, -1.0)),
                                     ((1, 1.0), (0, -1.0))])
def test_the_tilt_test_finds_the_axis_mapping(mapping):
    fit = fit_axes(_tilt_recording(mapping, drift=(0.05, -0.03)), ALPHA)
    assert fit.mapping == mapping
    assert fit.confidence > 5.0


def test_the_tilt_test_measures_the_drift_in_sensor_axes():
    mapping = ((1, 1.0), (0, -1.0))
    fit = fit_axes(_tilt_recording(mapping, drift=(0.08, -0.04)), ALPHA)
    # reported a = plate y = -0.04, reported b = -plate x = -0.08: a first estimate only (the
    # experiment's closed loop refines the offset), good to ~0.06 m/s^2 (~10 mrad)
    assert fit.drift_m_s2 == pytest.approx([-0.04, -0.08], abs=0.06)
    assert fit.drift_m_s2[1] < -0.04


def test_lag_and_play_helpers():
    u = np.r_[np.zeros(10), np.ones(200)]
    y = _lag(u, 0.02, DT)
    assert y[10 + 20] == pytest.approx(1 - math.exp(-20 * DT / 0.02), rel=1e-9)
    p = _play(np.r_[np.linspace(0, 0.1, 50), np.linspace(0.1, 0.09, 20)], 0.02)
    assert p[49] == pytest.approx(0.09) and p[-1] == pytest.approx(0.09)   # reversal inside the gap


def _axis_data(D=0.04, tau=0.03, phi0=0.01, seed=1, n_s=20.0):
    """Readings of one axis in a closed loop with random tilt steps added:
    x'' = (phi - phi0)/alpha, phi the lagged command delayed by D; 2.5 mm cells (centred)
    read every 5 ms; a gentle PD keeps the ball near the centre (the random steps dominate
    the command, as the feedforward does in the experiment: feedback on quantised readings
    would bias an output-error fit)."""
    rng = random.Random(seed)
    n = int(n_s / DT)
    nd = int(round(D / DT))
    cmds = np.zeros(n)
    x = v = phi = 0.0
    c, extra, t_next = phi0, 0.0, 0.0
    k_lag = -math.expm1(-DT / tau)
    t_read, z_read, cmd_t, cmd = [], [], [], []
    for i in range(n):
        t = i * DT
        if i % 5 == 0:
            z = (math.floor(x / 0.0025) + 0.5) * 0.0025
            t_read.append(t)
            z_read.append(z)
            if t >= t_next:
                extra, t_next = rng.choice((-0.05, 0.05)), t + rng.uniform(0.05, 0.25)
            c = phi0 + extra + ALPHA * (-3.0 * z - 2.5 * v)
            cmd_t.append(t)
            cmd.append(c)
        cmds[i] = c
        u = cmds[i - nd] if i >= nd else phi0
        phi += (u - phi) * k_lag
        a = (phi - phi0) / ALPHA
        x += v * DT + 0.5 * a * DT * DT
        v += a * DT
    return np.asarray(t_read), np.asarray(z_read), np.asarray(cmd_t), np.asarray(cmd)


def test_the_dynamics_fit_recovers_dead_time_lag_and_offset():
    t, z, ct, c = _axis_data(D=0.04, tau=0.03, phi0=0.01)
    f = fit_axis(t, z, ct, c, ALPHA, backlash=False)
    assert f.dead_time_s == pytest.approx(0.04, abs=0.004)
    assert f.lag_s == pytest.approx(0.03, rel=0.15)
    assert f.zero_offset_rad == pytest.approx(0.01, abs=0.001)
    assert f.gain == pytest.approx(1.0, abs=0.03)
    assert 0 < f.dead_time_std_s < 0.01 and 0 < f.lag_std_s < 0.01


def test_too_little_data_is_refused():
    t, z, ct, c = _axis_data(n_s=0.5)
    with pytest.raises(ValueError, match="too few frames"):
        fit_axis(t, z, ct, c, ALPHA)


def test_sensor_noise_beyond_the_cells():
    rng = np.random.default_rng(3)
    still = np.full(400, 0.00125)
    assert sensor_noise(still, 0.0025)[0] == 0.0
    noisy = still + rng.normal(0.0, 0.0005, 400)
    sigma, std = sensor_noise(noisy, 0.0025)
    assert sigma == pytest.approx(0.0005, rel=0.15) and std < 0.0001
