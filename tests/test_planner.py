"""Planner: closed forms against hand values, limits checked exactly at segment boundaries."""

from __future__ import annotations

import math
import random

import pytest

from balancer_daemon.planner import (AxisProfile, MoveLimits, PlanError, min_move_time_s,
                                     plan_axis, rest_to_rest, time_to_band_s)

LIM = MoveLimits(1.0, 10.0)


def _within_limits(p: AxisProfile, lim: MoveLimits) -> None:
    """Exact: jerk is constant per segment, a is piecewise linear (extremes at boundaries)."""
    assert all(abs(j) <= lim.jerk_m_s3 * (1 + 1e-12) for j in p.jerks)
    assert all(d >= 0.0 for d in p.durations)
    for _t, _x, _v, a in p.boundaries():
        assert abs(a) <= lim.accel_m_s2 * (1 + 1e-9)


def test_min_move_time_against_hand_values():
    # A = 1, J = 10, D = 0.5 >= 2 A^3/J^2 = 0.02: tj = 0.1, ta = (-0.3 + sqrt(0.01 + 2)) / 2
    ta = (-0.3 + math.sqrt(2.01)) / 2
    assert min_move_time_s(0.5, LIM) == pytest.approx(0.4 + 2 * ta, rel=1e-14)
    assert min_move_time_s(0.5, LIM) == pytest.approx(1.517745, abs=1e-6)
    # D = 0.01 < 0.02: the acceleration never saturates, T = 4 (D / 2J)^(1/3)
    assert min_move_time_s(0.01, LIM) == pytest.approx(4 * (0.01 / 20) ** (1 / 3), rel=1e-14)
    # the two forms meet at D = 2 A^3 / J^2 (T = 4 A / J)
    assert min_move_time_s(0.02, LIM) == pytest.approx(0.4, rel=1e-12)
    assert min_move_time_s(-0.5, LIM) == min_move_time_s(0.5, LIM)
    assert min_move_time_s(0.0, LIM) == 0.0


@pytest.mark.parametrize("D", [0.003, 0.02, 0.03, 0.08, 0.5, -0.04])
def test_rest_to_rest_is_the_closed_form_and_lands_exactly(D):
    p = plan_axis(0.01, 0.0, 0.0, 0.01 + D, LIM)
    assert p.duration_s == pytest.approx(min_move_time_s(D, LIM), rel=1e-9)
    x, v, a = p.end_state
    assert x == pytest.approx(0.01 + D, abs=1e-12) and abs(v) < 1e-12 and abs(a) < 1e-12
    _within_limits(p, LIM)
    # the profile is J, (0), -J, (0), J: symmetric, peak speed at mid-move
    assert p.at(p.duration_s / 2)[0] == pytest.approx(0.01 + D / 2, abs=1e-12)
    assert p.at(p.duration_s) == (0.01 + D, 0.0, 0.0)
    assert p.at(-1.0) == (0.01, 0.0, 0.0) and p.at(math.nan) == (0.01, 0.0, 0.0)


def test_states_are_continuous_across_segment_boundaries():
    p = plan_axis(0.0, 0.2, -0.5, 0.03, LIM)
    for t, x, v, a in p.boundaries()[1:-1]:
        before, after = p.at(t - 1e-12), p.at(t + 1e-12)
        for u, w in zip(before, after):
            assert u == pytest.approx(w, abs=1e-9)
        assert p.at(t)[0] == pytest.approx(x, abs=1e-15)


def test_random_states_reach_rest_at_the_target_within_the_limits():
    rng = random.Random(14)
    for _ in range(300):
        lim = MoveLimits(rng.uniform(0.3, 3.0), rng.uniform(3.0, 60.0))
        x0, x1 = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)
        v0 = rng.uniform(-0.4, 0.4)
        a0 = rng.uniform(-lim.accel_m_s2, lim.accel_m_s2)
        p = plan_axis(x0, v0, a0, x1, lim)
        _within_limits(p, lim)
        x, v, a = p.end_state
        assert x == pytest.approx(x1, abs=1e-10)
        assert abs(v) < 1e-10 and abs(a) < 1e-10


def test_replanning_from_a_point_of_an_optimal_move_keeps_its_remaining_time():
    """Bellman: the rest of a time-optimal move is time-optimal, so re-planning from any
    state on it (same target) must take exactly the time left, not less and not more."""
    lim = MoveLimits(1.216, 15.6)
    p = plan_axis(0.0, 0.0, 0.0, 0.03, lim)
    for frac in (0.05, 0.2, 0.37, 0.5, 0.63, 0.9):
        t = frac * p.duration_s
        x, v, a = p.at(t)
        q = plan_axis(x, v, a, 0.03, lim)
        # (to 10 us: near the end the root in v_p is a square-root branch point)
        assert q.duration_s == pytest.approx(p.duration_s - t, abs=1e-5)


def test_retargeting_mid_move_is_faster_than_stopping_then_moving():
    lim = MoveLimits(1.216, 15.6)
    p = plan_axis(0.0, 0.0, 0.0, 0.03, lim)
    x, v, a = p.at(0.15)
    back = plan_axis(x, v, a, -0.01, lim)          # the new target is behind
    _within_limits(back, lim)
    assert back.end_state[0] == pytest.approx(-0.01, abs=1e-10)
    stop = plan_axis(x, v, a, x + 0.5 * v * abs(v) / lim.accel_m_s2, lim)
    assert back.duration_s < stop.duration_s + min_move_time_s(0.04, lim)


def test_stretched_move_takes_the_asked_time_within_the_limits():
    fast = rest_to_rest(0.0, 0.04, LIM)
    slow = rest_to_rest(0.0, 0.04, LIM, duration_s=2.5 * fast.duration_s)
    assert slow.duration_s == pytest.approx(2.5 * fast.duration_s, rel=1e-12)
    assert slow.end_state[0] == pytest.approx(0.04, abs=1e-12)
    _within_limits(slow, MoveLimits(LIM.accel_m_s2 / 2.5 ** 2, LIM.jerk_m_s3 / 2.5 ** 3))
    with pytest.raises(PlanError, match="needs at least"):
        rest_to_rest(0.0, 0.04, LIM, duration_s=0.9 * fast.duration_s)


def test_peak_speed_and_extent_are_exact():
    p = plan_axis(0.0, 0.0, 0.0, 0.5, LIM)
    # peak speed of a symmetric move: v at mid-move = A (tj + ta), tj = 0.1
    ta = (-0.3 + math.sqrt(2.01)) / 2
    assert p.peak_speed_m_s() == pytest.approx(1.0 * (0.1 + ta), rel=1e-9)
    assert p.extent_m() == pytest.approx((0.0, 0.5), abs=1e-12)
    # moving away from the target first: the extent includes the turning point
    q = plan_axis(0.0, -0.3, 0.0, 0.01, LIM)
    lo, hi = q.extent_m()
    assert lo < -0.03 and hi == pytest.approx(0.01, abs=1e-12)
    ts = [k * q.duration_s / 4000 for k in range(4001)]
    assert lo == pytest.approx(min(q.at(t)[0] for t in ts), abs=1e-8)


def test_time_to_band():
    p = plan_axis(0.0, 0.0, 0.0, 0.5, LIM)
    # the last 1 mm: by symmetry the first 1 mm, in the first jerk segment x = J t^3 / 6
    tb = time_to_band_s(p, 0.001)
    assert tb == pytest.approx(p.duration_s - (6 * 0.001 / 10.0) ** (1 / 3), abs=1e-9)
    assert time_to_band_s(p, 1.0) == 0.0


def test_bad_input_is_refused():
    with pytest.raises(PlanError):
        MoveLimits(0.0, 1.0)
    with pytest.raises(PlanError):
        MoveLimits(1.0, math.inf)
    with pytest.raises(PlanError):
        plan_axis(0.0, math.nan, 0.0, 0.01, LIM)
    with pytest.raises(PlanError):
        min_move_time_s(math.inf, LIM)
    with pytest.raises(PlanError):
        rest_to_rest(0.0, 0.01, LIM, duration_s=-1.0)
