"""Kick recovery: crossing times, the kick's speed into the estimator, the return move."""

import math

import pytest

from balancer_daemon import recovery as R
from balancer_daemon.config import load_config
from balancer_daemon.estimator.kalman import AxisKalman
from balancer_daemon.planner import MoveLimits, plan_axis
from balancer_daemon.simulation import run_lockstep, score

P = 0.0025          # pitch, m
SCAN = 0.005        # scan period, s
LIM = MoveLimits(0.6, 8.0)


class Est:
    """The two filters and the ``state`` view the recovery reads (a ball at rest at 0)."""

    R = 6.1e-7          # the reference rig's: pitch^2/12 + (0.3 mm)^2, m^2

    def __init__(self, vx=0.0, vy=0.0, x=0.0):
        self.kx, self.ky = AxisKalman(self.R), AxisKalman(self.R)
        self.kx.initialize(x, vx, 1e-7, 1e-6)
        self.ky.initialize(0.0, vy, 1e-7, 1e-6)

    @property
    def state(self):
        return (self.kx.pos, self.kx.vel, self.ky.pos, self.ky.vel)


def feed(rec, est, readings):
    for t, zx in readings:
        rec.observe(est, t, zx, -0.00125)


def test_crossing_speed_variance_is_the_timing_error_through_pitch_over_span():
    # (pitch / T^2)^2 * scan^2 / 6 = (0.0025 / 0.025^2)^2 * 0.005^2 / 6
    assert R.crossing_speed_var(P, 0.025, SCAN) == pytest.approx(16.0 * 25e-6 / 6.0, rel=1e-12)


def test_tracker_reports_the_boundary_crossed_and_half_a_scan_earlier():
    c = R.CrossingTracker(P)
    assert c.observe(1.0, 0.00125, SCAN) == 0                # first reading: nothing to compare
    assert c.observe(1.005, 0.00125, SCAN) == 0
    assert c.observe(1.010, 0.00375, SCAN) == 1
    assert (c.t_c, c.x_c) == (pytest.approx(1.0075), pytest.approx(0.0025))
    assert c.observe(1.015, 0.00125, SCAN) == -1
    assert c.x_c == pytest.approx(0.0025)
    assert c.observe(1.020, -0.00125, SCAN) == -1              # across the beam at 0
    assert c.x_c == pytest.approx(0.0)
    assert c.observe(1.025, 0.0, SCAN) == 1                    # onto the beam itself
    assert c.x_c == pytest.approx(0.0)


def test_two_crossings_one_pitch_25_ms_apart_set_the_estimator_to_0_1_m_s():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.010, 0.00375), (2.015, 0.00375),
                    (2.020, 0.00375), (2.025, 0.00375), (2.030, 0.00625)])
    # crossings of 2.5 mm at 2.0025 and of 5 mm at 2.0275: (0.005 - 0.0025) / 0.025
    assert est.kx.vel == pytest.approx(0.1, rel=1e-9)
    assert est.kx.P11 == pytest.approx(max(1e-6, R.crossing_speed_var(P, 0.025, SCAN)))
    assert est.ky.vel == 0.0
    assert (rec.kicks, rec.braces) == (1, 1)
    assert rec.active


def test_a_second_crossing_after_the_brace_window_is_a_drift():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    late = 2.005 + R.BRACE_S + 0.01
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (late, 0.00625)])
    assert rec.kicks == 0 and est.kx.vel == 0.0
    assert not rec.active


def test_no_kick_from_a_moving_ball_or_a_crossing_back():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est(vx=2 * R.REST_SPEED_M_S)
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    assert rec.braces == 0 and rec.kicks == 0
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.015, 0.00125), (2.030, -0.00125)])
    assert rec.kicks == 0 and est.kx.vel == 0.0


def test_the_brace_brakes_against_the_crossing_until_the_window_ends():
    rec, est = R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375)])
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert rec.command(0.1, 0.02, (0.003, 0.0, 0.0, 0.0), ref) == (0.0, 0.0, 0.0, 0.0, -0.3, 0.0,
                                                                    0.0, 0.0)
    feed(rec, est, [(2.005 + R.BRACE_S + 0.001, 0.00375)])
    assert rec.command(0.1, 0.02, (0.003, 0.0, 0.0, 0.0), ref) is None


def _braced(rec, est, ref_x, t_ref=10.0):
    """The acceleration a crossing of the 2.5 mm beam upward adds to a resting reference at
    ``ref_x`` (None: no brace)."""
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375)])
    out = rec.command(t_ref, 0.02, (0.003, 0.0, 0.0, 0.0), (ref_x, 0.0, 0.0, 0.0, 0.0, 0.0))
    return None if out is None else out[4]


def test_only_a_ball_leaving_its_reference_is_braced_for():
    est = Est
    assert _braced(R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), est(), 0.0) == -0.3
    # the beam under the reference, crossed either way
    assert _braced(R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), est(), 0.0025) == -0.3
    # towards the reference (a beam behind it): the loop's own doing
    assert _braced(R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), est(), 0.005) is None
    # away from it, but farther than a pitch: not a ball at rest at its reference
    assert _braced(R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), est(), -0.0026) is None


def test_no_brace_soon_after_the_reference_moved_or_jumped():
    rec = R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3)
    rec.reference(9.0, 0.0, 0.0, True)                 # moving until 9.0 s
    rec.reference(9.2, 0.0, 0.0, False)
    assert _braced(rec, Est(), 0.0, t_ref=9.0 + R.BRACE_AFTER_MOVE_S - 0.01) is None
    rec = R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3)
    rec.reference(9.0, 0.0, 0.0, False)
    assert _braced(rec, Est(), 0.0, t_ref=9.0 + R.BRACE_AFTER_MOVE_S) == -0.3
    rec.reference(9.0 + R.BRACE_AFTER_MOVE_S, 0.001, 0.0, False)     # a jump (a hard step)
    assert _braced(rec, Est(), 0.001, t_ref=9.5 + R.BRACE_AFTER_MOVE_S) is None


def test_no_brace_on_a_crossing_after_missing_readings():
    rec, est = R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), Est()
    # the reading at 2.005 is missing: when the ball crossed is not known to half a scan
    feed(rec, est, [(2.000, 0.00125), (2.010, 0.00375)])
    assert rec.command(10.0, 0.02, (0.003, 0.0, 0.0, 0.0), (0.0,) * 6) is None


def test_no_brace_on_a_grid_too_fine_to_confirm_a_kick():
    # a kick of KICK_SPEED_M_S crosses 0.1 mm in less than MIN_SPAN_SCANS scans
    assert R.KickRecovery(0.0001, SCAN, LIM, brace_accel_m_s2=0.3).brace_accel == 0.0
    assert R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3).brace_accel == 0.3


def test_the_turned_ball_follows_the_planned_return_to_the_resting_reference():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # still fast along the kick: braking on the corrected state, the reference unchanged
    assert rec.command(1.0, 0.02, (0.006, 0.05, 0.0, 0.0), ref) is None
    # nearly stopped but not turned: still braking
    assert rec.command(1.05, 0.02, (0.009, 0.002, 0.0, 0.0), ref) is None
    # turned: the fastest way back, from that state (no acceleration given: from a = 0)
    out = rec.command(1.1, 0.02, (0.009, -0.001, 0.0, 0.0), ref)
    prof = plan_axis(0.009, -0.001, 0.0, 0.0, LIM)
    assert out[0] == prof.x0 and out[2] == prof.v0
    assert out[4] == pytest.approx(prof.at(0.02)[2], abs=0) and out[6] == prof.jerk_at(0.02)
    later = rec.command(1.2, 0.02, (0.0, 0.0, 0.0, 0.0), ref)
    x, v, _a = prof.at(1.2 - 1.1)
    assert (later[0], later[2]) == (x, v) and later[1] == 0.0
    assert rec.returns == 1
    # a moving reference ends it: the trajectory's own loop takes over
    assert rec.command(1.25, 0.02, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)) is None
    assert not rec.active


def test_the_return_starts_from_the_acceleration_last_commanded():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # the plate still brakes the ball at -0.4 m/s^2 when it turns: the move continues that
    out = rec.command(1.1, 0.02, (0.009, -0.001, 0.0, 0.0), ref, (-0.4, 0.1))
    prof = plan_axis(0.009, -0.001, -0.4, 0.0, LIM)
    assert prof.at(0.0)[2] == pytest.approx(-0.4)
    assert (out[0], out[2], out[4]) == (prof.x0, prof.v0, prof.at(0.02)[2])
    assert out[4] != plan_axis(0.009, -0.001, 0.0, 0.0, LIM).at(0.02)[2]
    assert out[1] == 0.0 and out[5] == 0.0          # the y axis was not kicked: untouched


def test_a_kick_puts_the_estimate_past_the_boundary_at_the_kick_speed():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.010, 0.00375), (2.015, 0.00375),
                    (2.020, 0.00375), (2.025, 0.00375), (2.030, 0.00625)])
    # the 5 mm boundary was crossed at 2.0275 (half a scan before the reading at 2.030):
    # 2.5 ms later at 0.1 m/s the ball is 0.25 mm past it
    assert est.kx.pos == pytest.approx(0.005 + 0.1 * 0.0025, rel=1e-9)
    # known to the crossing time within a scan and to the sensor noise beyond the grid
    assert est.kx.P00 == pytest.approx((0.1 * SCAN) ** 2 / 12.0 + Est.R - P * P / 12.0, rel=1e-9)
    assert est.kx.P01 == 0.0
    assert est.ky.pos == 0.0


def test_the_return_ends_with_its_move():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rec.command(1.0, 0.02, (0.009, 0.0, 0.0, 0.0), ref)
    T = plan_axis(0.009, 0.0, 0.0, 0.0, LIM).duration_s
    assert rec.command(1.0 + T - 1e-3, 0.02, (0.0, 0.0, 0.0, 0.0), ref) is not None
    assert rec.command(1.0 + T, 0.02, (0.0, 0.0, 0.0, 0.0), ref) is None
    assert not rec.active


def _peak_and_kicks(cfg):
    from balancer_daemon.loop import ControlLoop

    loops = []

    def factory(c, tr_, t0=0.0):
        loops.append(ControlLoop(c, tr_, t0))
        return loops[-1]

    m = score(cfg, "disturbance", run_lockstep(cfg, "disturbance", loop_factory=factory))
    rec = loops[0].recovery
    return m, (rec.kicks, rec.returns) if rec is not None else (0, 0)


def test_on_the_reference_rig_both_kicks_are_met_and_the_ball_comes_back_sooner():
    cfg = load_config()
    on, (kicks, returns) = _peak_and_kicks(cfg)
    off, _ = _peak_and_kicks(cfg.replace(**{"controller.kick_recovery": False}))
    assert (kicks, returns) == (2, 2)
    assert not on["ball_lost"]
    # lock-step figures (recovery on / off): peak 11.26 / 14.52 mm, worst resettle
    # 0.372 / 0.63 s; bounds ~15 % above the figures with it (the peak moves by up to
    # ~2 mm with where in its cell the ball rests when kicked: docs/MOTION.md §7)
    assert on["max_deviation_mm"] < 12.9 and off["max_deviation_mm"] > 14.0
    assert max(on["kick_resettle_s"]) < 0.45 < 0.55 < max(off["kick_resettle_s"])
    assert math.isfinite(on["max_deviation_mm"])


def test_a_move_the_ball_follows_is_never_replanned():
    rp = R.Replanner(LIM)
    # the ball 4 mm behind a reference moving at 0.2 m/s along +x: within REPLAN_LAG_M
    ref = (0.010, 0.0, 0.2, 0.0, 0.5, 0.0)
    assert rp.command(1.0, 0.02, (0.006, 0.2, 0.0, 0.0), ref, (0.04, 0.0)) is None
    # ahead of it, however far: not a lag
    assert rp.command(1.0, 0.02, (0.030, 0.2, 0.0, 0.0), ref, (0.04, 0.0)) is None
    assert rp.replans == 0 and not rp.active


def test_a_lagging_ball_gets_the_rest_of_the_move_from_where_it_is_slower():
    rp = R.Replanner(LIM)
    ref = (0.010, 0.0, 0.2, 0.0, 0.5, 0.0)
    pred = (0.004, 0.05, 0.001, 0.0)            # 6 mm behind
    out = rp.command(1.0, 0.02, pred, ref, (0.04, 0.0))
    # from rest at the ball: its estimated velocity is not carried into the new move
    px = plan_axis(0.004, 0.0, 0.0, 0.04, LIM.scaled(R.REPLAN_SHRINK))
    py = plan_axis(0.001, 0.0, 0.0, 0.0, LIM.scaled(R.REPLAN_SHRINK))
    # (the velocity asked is the plan's 0, within REPLAN_VELOCITY_ERROR_M_S of the estimate)
    assert out == (px.x0, py.x0, 0.05 - R.REPLAN_VELOCITY_ERROR_M_S, py.v0, px.at(0.02)[2],
                   py.at(0.02)[2], px.jerk_at(0.02), py.jerk_at(0.02))
    assert (rp.replans, rp.scale) == (1, R.REPLAN_SHRINK)
    # followed from then on (the original reference no longer matters)
    later = rp.command(1.1, 0.02, (px.at(0.1)[0], px.at(0.1)[1], 0.0, 0.0), ref, (0.04, 0.0))
    assert later[0] == px.at(1.1 - 1.0)[0]
    # the velocity error it leaves the feedback is bounded (the estimate is suspect here)
    fast = rp.command(1.1, 0.02, (px.at(0.1)[0], 0.3, 0.0, 0.0), ref, (0.04, 0.0))
    assert fast[2] == pytest.approx(0.3 - R.REPLAN_VELOCITY_ERROR_M_S)
    # ends with its move
    T = max(px.duration_s, py.duration_s)
    assert rp.command(1.0 + T, 0.02, (0.04, 0.0, 0.0, 0.0), (0.04, 0.0, 0.0, 0.0, 0.0, 0.0),
                      (0.04, 0.0)) is None
    assert not rp.active


def test_a_smaller_lag_is_replanned_when_the_feedback_already_pushes_hard():
    ref = (0.010, 0.0, 0.2, 0.0, 0.5, 0.0)
    pred = (0.007, 0.05, 0.0, 0.0)              # 3 mm behind: between the two lags
    hard = (0.0, -1.1 * R.REPLAN_FEEDBACK_M_S2)
    soft = (0.9 * R.REPLAN_FEEDBACK_M_S2, 0.0)
    assert R.REPLAN_EARLY_LAG_M < 0.003 < R.REPLAN_LAG_M
    rp = R.Replanner(LIM)
    assert rp.command(1.0, 0.02, pred, ref, (0.04, 0.0), soft) is None
    assert rp.command(1.0, 0.02, (0.008, 0.05, 0.0, 0.0), ref, (0.04, 0.0), hard) is None
    out = rp.command(1.0, 0.02, pred, ref, (0.04, 0.0), hard)
    assert out[0] == 0.007 and rp.replans == 1
    # on the re-planned move only the full lag re-plans again (its feedback is the brake)
    px = rp.profiles[0]
    assert rp.command(1.05, 0.02, (px.at(0.05)[0] - 0.003, 0.0, 0.0, 0.0), ref, (0.04, 0.0),
                      hard) is not None
    assert rp.replans == 1


@pytest.mark.parametrize("end", [(-0.03, 0.0), (0.0, -0.03)])
def test_a_planned_move_from_the_centre_keeps_the_ball_with_60_ms_more_dead_time(end):
    from balancer_daemon.sim.scenarios import Scenario, TrajectorySpec, World

    # the ball at rest on a cell boundary; the lag reached REPLAN_LAG_M only after the
    # saturated feedback had sent the tilt that threw it off the plate's edge
    cfg = load_config()
    plant = cfg.replace(**{"servo.dead_time_s": cfg.servo.dead_time_s + 0.06})
    sc = Scenario(World("step", 3.0, initial=(0.0, 0.0, 0.0, 0.0)),
                  TrajectorySpec("Step", dict(t_step_s=1.0, x0=0.0, y0=0.0, x1=end[0], y1=end[1],
                                              limits="rig")), "step")
    res = run_lockstep(cfg, sc, plant_cfg=plant)
    assert not score(cfg, sc, res)["ball_lost"]
    # ... and it gets there (slower)
    t, x, y = res.truth[-1]
    assert math.hypot(x - end[0], y - end[1]) < 0.005


def test_replans_stop_at_the_floor():
    rp = R.Replanner(LIM)
    ref = (0.010, 0.0, 0.2, 0.0, 0.5, 0.0)
    x = 0.0
    for k in range(6):
        # always 6 mm behind whatever it follows
        out = rp.command(1.0 + 0.05 * k, 0.02, (x - 0.006, 0.0, 0.0, 0.0), ref, (0.04, 0.0))
        x = out[0]
    # 1 -> 0.3 -> 0.09: below the floor 0.1, no third
    assert rp.scale == pytest.approx(0.09) and rp.replans == 2


def test_the_80_mm_step_keeps_the_ball_on_a_rig_with_60_ms_more_dead_time():
    from balancer_daemon.sizing import size_scenario

    cfg = load_config()
    sc, _ = size_scenario("step", cfg, amplitude_m=0.080)
    plant = cfg.replace(**{"servo.dead_time_s": cfg.servo.dead_time_s + 0.06})
    m = score(cfg, sc, run_lockstep(cfg, sc, plant_cfg=plant))
    assert not m["ball_lost"]
    # and on the rig it was planned for, the re-planner never fires: the figure of the
    # planned move (0.572 s lock-step) stays
    nominal = score(cfg, sc, run_lockstep(cfg, sc))
    assert nominal["settling_time_s"] < 0.65


def test_a_return_the_ball_lags_is_abandoned_to_the_linear_loop():
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rec.command(1.0, 0.02, (0.009, 0.0, 0.0, 0.0), ref)           # the return starts
    prof = plan_axis(0.009, 0.0, 0.0, 0.0, LIM)
    x, v, _a = prof.at(1.1 - 1.0)
    assert v < 0.0
    # 4 mm behind along the motion (ball further from the target): still followed
    assert rec.command(1.1, 0.02, (x + 0.004, v, 0.0, 0.0), ref) is not None
    # 6 mm behind: abandoned
    assert rec.command(1.1, 0.02, (x + 0.006, v, 0.0, 0.0), ref) is None
    assert not rec.active


def test_a_second_crossing_the_estimator_expected_is_no_kick():
    # the filter already has the ball at 4.6 mm (a noisy reading that crossed, say): the
    # 5 mm boundary is 0.5 standard deviations from its prediction, below KICK_SURPRISE_SIGMA
    rec, est = R.KickRecovery(P, SCAN, LIM), Est(x=0.0046)
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375), (2.030, 0.00625)])
    assert rec.kicks == 0 and est.kx.vel == 0.0
    # the same crossings from a filter that had the ball at rest at 0: 5 mm is 6 sigma away
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375)])
    assert R._surprise(est, 0, 0.005) >= R.KICK_SURPRISE_SIGMA
    feed(rec, est, [(2.030, 0.00625)])
    assert rec.kicks == 1


def test_busy_says_when_command_has_anything_to_do():
    # with a brace: a bracing axis is busy (its brake goes into the command)
    rec, est = R.KickRecovery(P, SCAN, LIM, brace_accel_m_s2=0.3), Est()
    assert not rec.busy
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375)])
    assert rec.busy and rec.active
    feed(rec, est, [(2.005 + R.BRACE_S + 0.001, 0.00375)])      # no second crossing: a drift
    assert not rec.busy and not rec.active
    # without one, a bracing axis only waits for its second crossing: command() would
    # return None, so it is not busy (but active); the kick is
    rec, est = R.KickRecovery(P, SCAN, LIM), Est()
    feed(rec, est, [(2.000, 0.00125), (2.005, 0.00375)])
    assert rec.active and not rec.busy
    assert rec.command(10.0, 0.02, (0.003, 0.0, 0.0, 0.0), (0.0,) * 6) is None
    feed(rec, est, [(2.030, 0.00625)])
    assert rec.busy and rec.kicks == 1
    ref = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert rec.command(1.1, 0.02, (0.009, -0.001, 0.0, 0.0), ref) is not None    # returning
    assert rec.busy
    assert rec.command(1.15, 0.02, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)) is None
    assert not rec.busy                                          # the reference moved: over
    feed(rec, est, [(2.035, 0.00375), (2.040, 0.00125)])
    rec.reset()
    assert not rec.busy and not rec.active
