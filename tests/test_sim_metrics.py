"""Scenario metrics, on hand-made trajectories with known answers."""

import math

from balancer_daemon.sim import metrics as M


def _ramp_then_hold():
    # 0..1 s at 0; step at 1 s; ball moves linearly to 30.8 mm at 1.5 s, back to 30 mm at 1.6 s
    t, x = [], []
    for k in range(301):
        ti = k * 0.01
        if ti <= 1.0:
            xi = 0.0
        elif ti <= 1.5:
            xi = 0.0308 * (ti - 1.0) / 0.5
        elif ti <= 1.6:
            xi = 0.0308 - 0.0008 * (ti - 1.5) / 0.1
        else:
            xi = 0.030
        t.append(round(ti, 10))
        x.append(xi)
    return t, x, [0.0] * len(t)


def test_band_is_two_percent_or_one_mm():
    assert M.step_band_m(0.030) == 0.001
    assert M.step_band_m(0.100) == 0.002


def test_settling_time_is_first_sample_after_last_excursion():
    t, x, y = _ramp_then_hold()
    # inside the 1 mm band from x >= 29 mm: 1.0 + 0.5 * 29/30.8 = 1.4708 s -> first sample 1.48 s
    st = M.settling_time(t, x, y, (0.030, 0.0), 1.0, 0.001)
    assert math.isclose(st, 0.48, abs_tol=1e-9)


def test_never_settled_is_inf():
    t = [0.0, 1.0, 2.0]
    assert M.settling_time(t, [0.0, 0.0, 0.0], [0.0] * 3, (0.03, 0.0), 0.0, 0.001) == math.inf


def test_overshoot_along_step_direction():
    t, x, y = _ramp_then_hold()
    assert math.isclose(M.overshoot_pct(t, x, y, (0.0, 0.0), (0.030, 0.0), 1.0), 80 / 30, rel_tol=1e-9)
    # sideways excursions are not overshoot
    assert M.overshoot_pct([0.0, 1.0], [0.0, 0.0], [0.0, 0.005], (0.0, 0.0), (0.03, 0.0), 0.0) == 0.0


def test_rms_and_max_distance_in_mm():
    t = [0.0, 1.0, 2.0, 3.0]
    x = [0.0, 0.003, 0.004, 0.0]
    y = [0.0, 0.004, 0.003, 0.0]
    zeros = [0.0] * 4
    assert math.isclose(M.max_distance_mm(t, x, y, zeros, zeros, 0.0), 5.0)
    assert math.isclose(M.rms_distance_mm(t, x, y, zeros, zeros, 1.0, 2.0), 5.0)
    assert math.isclose(M.rms_distance_mm(t, x, y, zeros, zeros, 0.0), math.sqrt(50 / 4))
    assert math.isnan(M.rms_distance_mm(t, x, y, zeros, zeros, 10.0))
