"""Trajectories: exact values, analytic derivatives consistent with the positions, edges."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from balancer_daemon.model import RigLimits
from balancer_daemon.planner import MoveLimits, PlanError, min_move_time_s as plan_time
from balancer_daemon.trajectories import (ACCEL_MARGIN, MIN_JERK_PEAK_ACCEL, RATE_MARGIN, reach_m, Circle, Figure8, Hold,
                                          Move, Reference, Square, Step, Waypoints, min_jerk,
                                          min_move_time_s, planning_limits, retarget)

LIM = MoveLimits(1.2, 15.0)

ALL = [
    Hold(0.01, -0.02),
    Step(0.5, 0.0, 0.0, 0.03, -0.01),
    Step(0.5, 0.0, 0.0, 0.03, -0.01, shape_s=0.4),
    Circle(0.025, 3.0, cx=0.005, cy=-0.002),
    Figure8(0.025, 4.0),
    Square(0.04, 4.0),
    Square(0.04, 4.0, limits=LIM),
    Move(0.5, 0.0, 0.0, 0.03, -0.01, LIM),
    Move(0.0, 0.01, 0.0, -0.02, 0.015, LIM, v0=(0.1, -0.05), a0=(0.5, 0.0)),
    Waypoints([(0.02, 0.0), (0.02, 0.02), (-0.01, 0.0)], LIM, t_start_s=0.3, dwell_s=0.2,
              start=(0.0, 0.0), loop=True),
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


# --------------------------------------------------------------------------- planned moves

def test_move_from_rest_is_a_straight_line_at_the_longer_axis_limits():
    m = Move(1.0, 0.0, 0.0, 0.03, -0.01, LIM)
    assert m.duration_s == pytest.approx(plan_time(0.03, LIM), rel=1e-9)
    assert m.at(0.5) == Reference(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert m.at(1.0 + m.duration_s) == Reference(0.03, -0.01, 0.0, 0.0, 0.0, 0.0)
    for k in range(1, 100):
        r = m.at(1.0 + k * m.duration_s / 100)
        assert r.y == pytest.approx(-r.x / 3, abs=1e-15)      # on the line
        assert r.vy == pytest.approx(-r.vx / 3, abs=1e-15)
        assert abs(r.ax) <= LIM.accel_m_s2 * (1 + 1e-9)
    assert m.px.peak_accel_m_s2() == pytest.approx(LIM.accel_m_s2)
    assert m.py.peak_accel_m_s2() == pytest.approx(LIM.accel_m_s2 / 3)
    assert m.py.peak_jerk_m_s3() == pytest.approx(LIM.jerk_m_s3 / 3)
    assert Move(0.0, 0.0, 0.0, 0.0, 0.0, LIM).duration_s == 0.0


def test_move_with_a_duration_and_its_refusal():
    m = Move(0.0, 0.0, 0.0, 0.0, 0.04, LIM, duration_s=1.0)
    assert m.duration_s == pytest.approx(1.0) and m.at(1.0).y == 0.04
    with pytest.raises(PlanError, match="needs at least"):
        Move(0.0, 0.0, 0.0, 0.0, 0.04, LIM, duration_s=0.1)


def test_retarget_continues_the_state_and_lands_on_the_new_target():
    m = Move(0.0, 0.0, 0.0, 0.03, 0.0, LIM)
    t = 0.4 * m.duration_s
    n = retarget(m, t, -0.01, 0.02, LIM)
    a, b = m.at(t), n.at(0.0)
    assert (b.x, b.y, b.vx, b.vy, b.ax, b.ay) == pytest.approx((a.x, a.y, a.vx, a.vy, a.ax, a.ay),
                                                                abs=1e-15)
    end = n.at(n.duration_s)
    assert (end.x, end.y) == (-0.01, 0.02)
    for prof in (n.px, n.py):
        assert max(abs(j) for j in prof.jerks) <= LIM.jerk_m_s3 * (1 + 1e-12)
        assert prof.peak_accel_m_s2() <= LIM.accel_m_s2 * (1 + 1e-9)


def test_waypoints_visit_every_point_and_dwell():
    pts = [(0.02, 0.0), (0.02, 0.02), (-0.01, 0.0)]
    w = Waypoints(pts, LIM, t_start_s=0.5, dwell_s=0.25, start=(0.0, 0.0))
    t = 0.5
    for m, p in zip(w.moves, pts):
        t += m.duration_s
        r = w.at(t)
        assert (r.x, r.y) == pytest.approx(p, abs=1e-12)
        assert w.at(t + 0.2) == Reference(p[0], p[1], 0.0, 0.0, 0.0, 0.0)   # dwelling
        t += 0.25
    assert w.at(100.0) == Reference(-0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Waypoints([], LIM)
    with pytest.raises(ValueError):
        Waypoints(pts, LIM, dwell_s=-1.0)


def test_looped_waypoints_repeat_without_the_lead_in():
    pts = [(0.02, 0.0), (0.0, 0.02)]
    w = Waypoints(pts, LIM, start=(-0.03, 0.0), loop=True)
    lead = w.moves[0].duration_s
    lap = w.duration_s - lead
    for t in (0.05, 0.3, 0.61):
        a, b = w.at(lead + t), w.at(lead + t + 3 * lap)
        assert (a.x, a.y, a.vx, a.vy, a.ax, a.ay) == pytest.approx((b.x, b.y, b.vx, b.vy, b.ax, b.ay),
                                                                    abs=1e-9)


def test_planned_square_edges_take_a_quarter_period_within_the_limits():
    sq = Square(0.04, 4.0, limits=LIM)
    h = 0.02
    for k, (cx, cy) in enumerate([(-h, -h), (h, -h), (h, h), (-h, h)]):
        r = sq.at(k * 1.0)
        assert (r.x, r.y) == pytest.approx((cx, cy), abs=1e-15)
    peak = max(max(abs(sq.at(k * 1e-3).ax), abs(sq.at(k * 1e-3).ay)) for k in range(4000))
    assert peak <= LIM.accel_m_s2
    with pytest.raises(PlanError):
        Square(0.04, 0.8, limits=LIM)      # 0.2 s per 40 mm edge: faster than the limits


def test_planning_limits_leave_the_margins_by_construction(cfg):
    from balancer_daemon.model import RigParams, plate_rate_accel

    rl = RigLimits.from_config(cfg)
    lim = planning_limits(cfg)
    budget = ACCEL_MARGIN * rl.accel_max_m_s2
    # the feedforward's servo rate alpha J + (gamma + 2 eta v_ref) A (A <= budget) is the
    # margin of the followable rate, exactly
    rate = rl.alpha * lim.jerk_m_s3 + rl.friction_rate_per_accel * budget
    assert rate == pytest.approx(RATE_MARGIN * rl.follow_rate_rad_s, rel=1e-12)
    assert lim.accel_m_s2 < budget and lim.jerk_m_s3 < rl.jerk_max_m_s3
    # what the feedforward adds against the plate's rotation at that jerk, ball as far from
    # the hinge as a reference may take it (x = -reach), fills the budget exactly
    p = RigParams.from_config(cfg)
    phid = rl.alpha * lim.jerk_m_s3
    fling = -plate_rate_accel(-reach_m(cfg), 0.0, 0.0, 0.0, phid, 0.0, p)[0]
    assert lim.accel_m_s2 + fling == pytest.approx(budget, rel=1e-12)
    # and anywhere on the plate, at any tilt, less than that
    for x in (-0.04, 0.0, 0.04):
        for phi in (0.0, 0.2):
            assert -plate_rate_accel(x, 0.0, phi, 0.0, phid, 0.0, p)[0] <= fling * (1 + 1e-12)
    # at margin 1 the move is the rig's least time and is faster than the planned one
    assert min_move_time_s(cfg, 0.03, 1.0, 1.0) < min_move_time_s(cfg, 0.03)


@pytest.mark.parametrize("D", [0.005, 0.03, 0.08])
def test_planned_moves_ask_the_servo_for_a_rate_it_can_follow(cfg, D):
    """Along a planned move the feedforward angle is phi = alpha a + gamma v + eta |v| v (+
    the rolling-resistance sign term, a bounded step): its rate alpha j + (gamma + 2 eta |v|) a
    is bounded segment by segment by the peak |j|, |a|, |v| (exact extremes)."""
    from balancer_daemon.model import InverseModel, RigParams

    rl = RigLimits.from_config(cfg)
    im = InverseModel.from_params(RigParams.from_config(cfg))
    m = Move(0.0, -D / 2, 0.0, D / 2, 0.0, planning_limits(cfg))
    p = m.px
    v_peak = p.peak_speed_m_s()
    assert v_peak <= math.sqrt(4 * rl.accel_max_m_s2 * cfg.limits.x_max)
    bound = im.alpha * p.peak_jerk_m_s3() + (im.gamma + 2 * im.eta * v_peak) * p.peak_accel_m_s2()
    assert bound <= RATE_MARGIN * rl.follow_rate_rad_s * (1 + 1e-12)
    assert im.alpha * p.peak_accel_m_s2() + im.friction_phi(v_peak) < cfg.limits.phi_max


@pytest.mark.parametrize("traj", ALL[2:], ids=lambda t: type(t).__name__)
def test_jerk_is_the_derivative_of_the_acceleration(traj):
    """Away from the instants where the jerk jumps, the jerk matches a central difference."""
    h = 1e-6
    for k in range(1, 400):
        t = k * 0.0137
        ja, jb = traj.jerk(t + 2 * h), traj.jerk(t - 2 * h)
        if ja != jb and isinstance(traj, (Move, Waypoints)):
            continue                # a jerk switch inside the difference
        jx, jy = traj.jerk(t)
        a, b = traj.at(t + h), traj.at(t - h)
        fx, fy = (a.ax - b.ax) / (2 * h), (a.ay - b.ay) / (2 * h)
        assert jx == pytest.approx(fx, abs=2e-2 + 1e-4 * abs(fx))
        assert jy == pytest.approx(fy, abs=2e-2 + 1e-4 * abs(fy))
    assert Hold(0.0, 0.0).jerk(1.0) == (0.0, 0.0)


def test_a_diagonal_move_keeps_room_for_the_cross_rotation_term(cfg):
    """Both axes turning at full jerk add the cross term 5/7 tx' ty' cos(ty) v (as large as
    the direct fling): the long axis of a straight move plans with A - k cross_accel, so the
    demand with both flings stays in the budget; an axis-aligned move is unchanged."""
    from balancer_daemon.model import RigParams, plate_rate_accel

    rl = RigLimits.from_config(cfg)
    lim = planning_limits(cfg)
    budget = ACCEL_MARGIN * rl.accel_max_m_s2
    p = RigParams.from_config(cfg)
    phid = rl.alpha * lim.jerk_m_s3
    reach = reach_m(cfg)
    # worst place for both terms: the corner farthest from both hinges
    fling = -plate_rate_accel(-reach, -reach, 0.0, 0.0, phid, phid, p)[0]
    for k in (1.0, 0.5):
        m = Move(0.0, 0.0, 0.0, 0.03, 0.03 * k, lim)
        A_long = m.px.peak_accel_m_s2()
        assert A_long == pytest.approx(lim.accel_m_s2 - k * lim.cross_accel_m_s2, rel=1e-12)
        both = -plate_rate_accel(-reach, -reach, 0.0, 0.0, phid, k * phid, p)[0]
        assert A_long + both <= budget * (1 + 1e-12)
    assert lim.accel_m_s2 + fling <= budget + lim.cross_accel_m_s2 * (1 + 1e-12)
    assert Move(0.0, 0.0, 0.0, 0.03, 0.0, lim).px.peak_accel_m_s2() == pytest.approx(lim.accel_m_s2)


def test_circle_ahead_is_sample_and_jerk_in_one_call():
    c = Circle(0.02, 3.0, cx=0.001, cy=-0.002)
    for t in (-1.0, 0.0, 0.37, 1.5, 2.99, 10.0, math.nan):
        x, y, _vx, _vy, ax, ay = c.sample(t)
        assert c.ahead(t) == (x, y, ax, ay) + c.jerk(t)
