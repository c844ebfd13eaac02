"""ServoCommandModel: its integrals against quadrature of the servo angle, committing or not,
and how commands are planned."""

from __future__ import annotations

import math

import numpy as np
import pytest

from balancer_daemon.estimator.servo_model import MAX_PLANNED_COMMANDS, ServoCommandModel

TAU = 0.02


def phi_of(t, p0, c0, plan, tau=TAU):
    """Reference angle at time t (from 0): first-order lag through the planned commands."""
    p, c, t0 = p0, c0, 0.0
    for te, cx in plan:
        if te >= t:
            break
        p = c + (p - c) * math.exp(-(te - t0) / tau)
        c, t0 = cx, te
    return c + (p - c) * math.exp(-(t - t0) / tau)


@pytest.mark.parametrize("tau", [TAU, 0.0])
def test_integrals_equal_quadrature_through_planned_commands(tau):
    s = ServoCommandModel(tau)
    s.assume(0.01, -0.02)
    plan = [(0.004, 0.03), (0.009, -0.01), (0.013, 0.02)]
    for te, cx in plan:
        assert not s.plan(te, cx, -cx)
    t1 = 0.016
    i1x, i1y, i2x, i2y, px, py, cx, cy = s.integrate(0.0, t1)
    t = np.linspace(0.0, t1, 160001)
    if tau > 0.0:
        ph = np.array([phi_of(v, 0.01, 0.01, plan, tau) for v in t])
        assert px == pytest.approx(phi_of(t1, 0.01, 0.01, plan, tau), rel=1e-12)
        assert i1x == pytest.approx(np.trapezoid(ph, t), rel=1e-6)
        assert i2x == pytest.approx(np.trapezoid((t1 - t) * ph, t), rel=1e-6)
    else:
        # piecewise constant: int phi and int (t1 - s) phi in closed form
        edges = [(0.0, 0.004, 0.01), (0.004, 0.009, 0.03), (0.009, 0.013, -0.01), (0.013, t1, 0.02)]
        assert i1x == pytest.approx(sum(c * (b - a) for a, b, c in edges), rel=1e-12)
        assert i2x == pytest.approx(sum(c * ((t1 - a) ** 2 - (t1 - b) ** 2) / 2 for a, b, c in edges),
                                    rel=1e-12)
        assert px == 0.02
    assert (cx, cy) == (0.02, -0.02)
    # not committed: the model did not move
    assert (s.t, s.px, s.cx) == (0.0, 0.01, 0.01)


def test_advance_commits_and_returns_the_mean_angle():
    s = ServoCommandModel(TAU)
    s.plan(0.002, 0.05, 0.0)
    full = s.integrate(0.0, 0.005)
    mx, my = s.advance(0.005)
    assert mx == pytest.approx(full[0] / 0.005, rel=1e-12) and my == 0.0
    assert s.t == 0.005 and s.cx == 0.05 and s.px == pytest.approx(full[4], rel=1e-12)
    assert s.integrate(0.005, 0.006)[6] == 0.05          # the command was consumed
    assert s.advance(0.004) == (s.px, s.py)              # not forward: nothing moves


def test_planning_rules():
    s = ServoCommandModel(TAU)
    s.t = 1.0
    assert s.plan(0.9, 0.1, 0.2) and (s.cx, s.cy) == (0.1, 0.2)      # in effect at once
    assert not s.plan(1.01, 0.3, 0.3)
    assert not s.plan(1.005, 0.4, 0.4)    # earlier than the last planned: clock step, replan
    assert s.integrate(1.0, 1.02)[6] == 0.4
    for k in range(MAX_PLANNED_COMMANDS + 5):
        s.plan(2.0 + k * 0.005, 0.001 * k, 0.0)
    assert s.cx == pytest.approx(0.004)                   # the oldest were taken as in effect
    s.clear_plan()
    assert s.integrate(s.t, s.t + 10.0)[6] == s.cx


@pytest.mark.parametrize("tau", [TAU, 0.0])
def test_advance_runs_the_same_floats_as_integrate(tau):
    """advance (the filter's step, committing) and integrate (the predictor's horizon, read
    only) give the same mean angle and end state to the last bit, with
    a command planned before the start, one inside, one at the end and one beyond."""
    s = ServoCommandModel(tau)
    s.assume(0.01, -0.02)
    s.t = 0.001
    s._sched.append((0.0005, 0.02, 0.01))          # planned before the model's time
    for te, c in ((0.003, -0.03), (0.006, 0.05), (0.0061, 0.07)):
        assert not s.plan(te, c, -c)
    i1x, i1y, _i2x, _i2y, px, py, cx, cy = s.integrate(0.001, 0.006)
    mx, my = s.advance(0.006)
    T = 0.006 - 0.001
    assert (mx, my) == (i1x / T, i1y / T)
    assert (s.t, s.px, s.py, s.cx, s.cy) == (0.006, px, py, cx, cy)
    assert [e[0] for e in s._sched] == [0.006, 0.0061]
