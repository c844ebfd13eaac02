"""The plate's rotation in the process model (estimator/plate_rate.py)."""

from __future__ import annotations

import pytest

from balancer_daemon.estimator.plate_rate import PLATE_RATE_WINDOW_S, PlateRateModel
from balancer_daemon.model import RigParams, plate_rate_accel


@pytest.fixture
def params(cfg):
    return RigParams.from_config(cfg)


def test_a_still_plate_flings_nothing(params):
    m = PlateRateModel(params)
    for k in range(5):
        assert m.accel(0.005 * k, 0.05, -0.02, 0.01, 0.0) == (0.0, 0.0)


def test_the_rate_is_the_secant_over_the_window(params):
    """Angles on a ramp of 2 rad/s (x) and 1 rad/s (y): the fling is plate_rate_accel at the
    present angles with exactly those rates once the window is full."""
    m = PlateRateModel(params)
    got = None
    for k in range(10):
        t = 0.001 * k
        got = m.accel(t, 2.0 * t, 1.0 * t, 0.02, -0.01)
    t = 0.009
    want = plate_rate_accel(0.02, -0.01, 2.0 * t, t, 2.0, 1.0, params)
    assert got == pytest.approx(want, rel=1e-12)
    assert got[0] < 0.0 and got[1] < 0.0    # flung away from the hinges at +L/2


def test_old_angles_leave_the_window_and_reset_forgets(params):
    m = PlateRateModel(params)
    m.accel(0.0, 0.0, 0.0, 0.0, 0.0)
    m.accel(0.001, 0.3, 0.0, 0.0, 0.0)          # a jump, then the servo holds still
    t = 0.001 + PLATE_RATE_WINDOW_S + 0.002
    m.accel(t - 0.001, 0.3, 0.0, 0.0, 0.0)
    assert m.accel(t, 0.3, 0.0, 0.0, 0.0) == (0.0, 0.0)   # the jump is out of the window
    m.reset()
    assert m.accel(1.0, 0.3, 0.0, 0.0, 0.0) == (0.0, 0.0)  # no history: no rate


def test_the_window_cannot_be_negative(params):
    with pytest.raises(ValueError, match="window"):
        PlateRateModel(params, window_s=-0.001)
    m = PlateRateModel(params, window_s=0.0)       # no window: the rate is never known
    m.accel(0.0, 0.0, 0.0, 0.0, 0.0)
    assert m.accel(0.005, 0.3, 0.0, 0.0, 0.0) == (0.0, 0.0)
