"""Trajectories: exact values, analytic derivatives consistent with the positions, edges."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from balancer_daemon.trajectories import (MIN_JERK_PEAK_ACCEL, Circle, Figure8, Hold, Reference,
                                          Square, Step, min_jerk)

ALL = [
    Hold(0.01, -0.02),
    Step(0.5, 0.0, 0.0, 0.03, -0.01),
    Step(0.5, 0.0, 0.0, 0.03, -0.01, shape_s=0.4),
    Circle(0.025, 3.0, cx=0.005, cy=-0.002),
    Figure8(0.025, 4.0),
    Square(0.04, 4.0),
]


def test_reference_is_frozen():
    r = Reference(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    with pytest.raises(AttributeError):
        r.x = 0.0  # type: ignore[misc]


def test_hold_is_constant_and_shared():
    h = Hold(0.01, -0.02)
    assert h.at(0.0) == Reference(0.01, -0.02, 0.0, 0.0, 0.0, 0.0)
    assert h.at(123.0) is h.at(-5.0)          # one cached object: Hold is on the tick path


def test_hard_step_exact():
    s = Step(1.0, 0.0, 0.0, 0.03, 0.01)
    assert s.at(0.999) == Reference(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert s.at(1.0) == Reference(0.03, 0.01, 0.0, 0.0, 0.0, 0.0)
    assert s.peak_accel_m_s2 == math.inf


def test_min_jerk_step_exact_values():
    T, D = 0.4, 0.03
    s = Step(1.0, 0.0, 0.0, D, 0.0, shape_s=T)
    mid = s.at(1.2)
    assert mid.x == pytest.approx(D / 2, rel=1e-15)
    assert mid.vx == pytest.approx(1.875 * D / T, rel=1e-15)     # s'(1/2) = 30/16
    assert mid.ax == pytest.approx(0.0, abs=1e-12)
    assert s.at(1.0) == s.at(0.5)                                  # at rest before the move
    end = s.at(1.41)
    assert (end.x, end.vx, end.ax) == (D, 0.0, 0.0)
    # peak acceleration at u = 1/2 - sqrt(3)/6
    u = 0.5 - math.sqrt(3) / 6
    assert s.at(1.0 + u * T).ax == pytest.approx(MIN_JERK_PEAK_ACCEL * D / T ** 2, rel=1e-12)
    assert s.peak_accel_m_s2 == pytest.approx(MIN_JERK_PEAK_ACCEL * D / T ** 2)


def test_min_jerk_profile():
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    assert min_jerk(math.nan) == (0.0, 0.0, 0.0)
    s, ds, dds = min_jerk(0.25)
    assert s == pytest.approx(10 / 64 - 15 / 256 + 6 / 1024, rel=1e-15)
    assert ds == pytest.approx(30 * 0.0625 * 0.5625, rel=1e-15)


def test_circle_geometry():
    c = Circle(0.025, 3.0, cx=0.01, cy=-0.01)
    w = 2 * math.pi / 3.0
    r0 = c.at(0.0)
    assert (r0.x, r0.y, r0.vx) == pytest.approx((0.035, -0.01, 0.0))
    assert r0.vy == pytest.approx(0.025 * w)
    for t in (0.1, 0.7, 1.9, 2.99):
        r = c.at(t)
        assert math.hypot(r.x - 0.01, r.y + 0.01) == pytest.approx(0.025, rel=1e-12)
        assert math.hypot(r.vx, r.vy) == pytest.approx(0.025 * w, rel=1e-12)
        assert math.hypot(r.ax, r.ay) == pytest.approx(0.025 * w * w, rel=1e-12)
    assert c.at(3.0).x == pytest.approx(r0.x, abs=1e-15)


def test_figure8_extent():
    f = Figure8(0.02, 4.0)
    assert f.at(0.0).x == 0.0 and f.at(0.0).y == 0.0
    xs = [f.at(k * 0.01).x for k in range(400)]
    ys = [f.at(k * 0.01).y for k in range(400)]
    assert max(xs) == pytest.approx(0.02, rel=1e-4) and min(xs) == pytest.approx(-0.02, rel=1e-4)
    assert max(ys) == pytest.approx(0.01, rel=1e-3) and min(ys) == pytest.approx(-0.01, rel=1e-3)


def test_square_corners_edges_and_bounded_acceleration():
    side, period = 0.04, 4.0
    sq = Square(side, period)
    h = side / 2
    corners = [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)]
    for k, (cx, cy) in enumerate(corners):
        r = sq.at(k * period / 4)
        assert (r.x, r.y) == pytest.approx((cx, cy), abs=1e-15)
        assert (r.vx, r.vy, r.ax, r.ay) == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-15)
    amax = MIN_JERK_PEAK_ACCEL * side / (period / 4) ** 2
    for k in range(1, 800):
        r = sq.at(k * 0.005)
        # always on the square's outline
        assert min(abs(abs(r.x) - h), abs(abs(r.y) - h)) < 1e-12
        assert abs(r.x) <= h + 1e-15 and abs(r.y) <= h + 1e-15
        assert math.hypot(r.ax, r.ay) <= amax * (1 + 1e-9)


@pytest.mark.parametrize("traj", ALL, ids=lambda t: type(t).__name__)
def test_before_start_and_garbage_times_give_the_start(traj):
    r0 = traj.at(0.0)
    for t in (-1.0, -1e9, math.nan, math.inf, -math.inf):
        assert traj.at(t) == r0


@pytest.mark.parametrize("traj", ALL[2:], ids=lambda t: type(t).__name__)
@settings(max_examples=60, derandomize=True, deadline=None)
@given(t=st.floats(min_value=0.01, max_value=20.0))
def test_derivatives_match_finite_differences(traj, t):
    """r' and r'' are the derivatives of r (central differences; at the start and end of a
    minimum-jerk move the jerk jumps, an O(h jerk) difference error the tolerance covers)."""
    h = 1e-6
    a, b, c = traj.at(t - h), traj.at(t), traj.at(t + h)
    for p, v, acc, pm, pp, vm, vp in ((b.x, b.vx, b.ax, a.x, c.x, a.vx, c.vx),
                                      (b.y, b.vy, b.ay, a.y, c.y, a.vy, c.vy)):
        assert (pp - pm) / (2 * h) == pytest.approx(v, abs=2e-7)
        assert (vp - vm) / (2 * h) == pytest.approx(acc, abs=5e-5)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError):
        Step(0.0, 0, 0, 1, 1, shape_s=-0.1)
    with pytest.raises(ValueError):
        Circle(0.02, 0.0)
    with pytest.raises(ValueError):
        Figure8(0.02, -1.0)
    with pytest.raises(ValueError):
        Square(0.02, math.inf)
    with pytest.raises(ValueError):
        Hold(math.nan, 0.0)
