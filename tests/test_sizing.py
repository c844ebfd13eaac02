"""Scenario sizing: sizes that fit are applied, sizes that do not are refused in one line."""

from __future__ import annotations

import argparse
import math

import pytest

from balancer_daemon import cli, trajectories as tr
from balancer_daemon.errors import UsageError
from balancer_daemon.planner import min_move_time_s
from balancer_daemon.sizing import (parse_point_mm, parse_points_mm, reach_m, size_scenario,
                                    waypoint_trajectory)


def test_reach_is_x_max_less_the_ball_radius(cfg):
    assert reach_m(cfg) == pytest.approx(0.040)


def test_a_sized_step_is_a_planned_move_centred_on_the_plate(cfg):
    sc, notes = size_scenario("step", cfg, amplitude_m=0.080)
    a = sc.trajectory.args
    assert (a["x0"], a["x1"], a["limits"]) == (-0.040, 0.040, "rig")
    assert sc.world.initial == (-0.040, 0.0, 0.0, 0.0) and sc.scoring == "step"
    traj = tr.build(sc.trajectory.kind, a, cfg)
    T = min_move_time_s(0.080, tr.planning_limits(cfg))
    assert traj.planned and traj.shape_s == pytest.approx(T, rel=1e-9)
    assert sc.duration_s >= a["t_step_s"] + T + 2.0
    assert "-40 -> 40 mm" in notes[0]


def test_no_size_leaves_the_entry_alone(cfg):
    from balancer_daemon.sim.scenarios import SCENARIOS

    assert size_scenario("circle", cfg) == (SCENARIOS["circle"], [])


@pytest.mark.parametrize("name, kwargs, message", [
    ("step", {"amplitude_m": 0.081}, "does not fit on the plate"),
    ("step", {"amplitude_m": -0.01}, "must be a number > 0"),
    ("circle", {"radius_m": 0.041}, "does not fit on the plate"),
    ("square", {"side_m": 0.09}, "does not fit on the plate"),
    ("figure8", {"size_m": 0.045}, "does not fit on the plate"),
    ("hold", {"radius_m": 0.01}, "does not apply to the hold scenario"),
    ("step", {"period_s": 2.0}, "does not apply to the step scenario"),
    ("circle", {"radius_m": 0.03, "period_s": 0.5}, "period must be at least"),
    ("square", {"side_m": 0.06, "period_s": 1.0}, "period must be at least"),
    ("figure8", {"size_m": 0.03, "period_s": 0.5}, "period must be at least"),
])
def test_bad_sizes_are_refused_with_a_clear_message(cfg, name, kwargs, message):
    with pytest.raises(UsageError, match=message):
        size_scenario(name, cfg, **kwargs)


def test_the_shortest_circle_period_is_where_a_limit_is_reached(cfg):
    lim = tr.planning_limits(cfg)
    R = 0.03
    with pytest.raises(UsageError, match=r"at least (\d\.\d+) s") as err:
        size_scenario("circle", cfg, radius_m=R, period_s=0.1)
    p_min = float(err.value.args[0].split("at least ")[1].split(" s")[0])
    w = 2 * math.pi / p_min
    # at the shortest period one of R w^2 <= A, R w^3 <= J is met with equality
    assert max(R * w * w / lim.accel_m_s2, R * w ** 3 / lim.jerk_m_s3) == pytest.approx(1.0, abs=2e-3)
    sc, _ = size_scenario("circle", cfg, radius_m=R, period_s=p_min + 1e-3)
    assert sc.trajectory.args == {"radius_m": R, "period_s": p_min + 1e-3}
    assert sc.period_s == p_min + 1e-3


def test_a_sized_square_is_planned_and_builds(cfg):
    sc, _ = size_scenario("square", cfg, side_m=0.06, period_s=3.0)
    sq = tr.build(sc.trajectory.kind, sc.trajectory.args, cfg)
    assert sq.at(0.75).x == pytest.approx(0.03, abs=1e-12)     # first corner after an edge


def test_points_parse_in_mm():
    assert parse_point_mm("20,-10") == pytest.approx((0.02, -0.01))
    assert parse_points_mm("0,0; 20,0 20,20") == [(0.0, 0.0), (0.02, 0.0), (0.02, 0.02)]
    for bad in ("20", "a,b", "1,2,3", "nan,0"):
        with pytest.raises(UsageError, match="--target"):
            parse_point_mm(bad)
    with pytest.raises(UsageError, match="nothing"):
        parse_points_mm(" ; ")


def test_waypoints_are_planned_and_checked_on_the_plate(cfg):
    w = waypoint_trajectory(cfg, [(0.02, 0.0), (0.02, 0.02)], dwell_s=0.5)
    assert w.at(w.duration_s + 1.0).x == pytest.approx(0.02)
    assert w.at(0.0) == tr.Reference(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # catch it at the centre
    with pytest.raises(UsageError, match="does not fit"):
        waypoint_trajectory(cfg, [(0.045, 0.0)])
    with pytest.raises(UsageError, match="--dwell-s"):
        waypoint_trajectory(cfg, [(0.0, 0.0)], dwell_s=-1.0)


def test_run_builds_the_target_move(cfg):
    from balancer_daemon.daemon import _trajectory

    args = argparse.Namespace(target="20,-10", waypoints=None, dwell_s=None, loop=False,
                              scenario="hold", amplitude_mm=None, radius_mm=None, side_mm=None,
                              size_mm=None, period_s=None)
    traj = _trajectory(cfg, args)
    end = traj.at(100.0)
    assert (end.x, end.y) == pytest.approx((0.02, -0.01))
    args.waypoints = "0,0"
    with pytest.raises(UsageError, match="not both"):
        _trajectory(cfg, args)
    args.waypoints = None
    # options that would be silently ignored are refused instead
    for change, why in (({"scenario": "circle"}, "drop --scenario"),
                        ({"amplitude_mm": 30.0}, "drop --scenario"),
                        ({"dwell_s": 0.5}, "with --waypoints, not --target"),
                        ({"loop": True}, "with --waypoints, not --target")):
        bad = argparse.Namespace(**{**vars(args), **change})
        with pytest.raises(UsageError, match=why):
            _trajectory(cfg, bad)
    args.target = None
    with pytest.raises(UsageError, match="go with --waypoints"):
        _trajectory(cfg, argparse.Namespace(**{**vars(args), "loop": True}))
    args.scenario, args.radius_mm, args.period_s = "circle", 20.0, 2.0
    circ = _trajectory(cfg, args)
    assert isinstance(circ, tr.Circle) and circ.radius_m == pytest.approx(0.02)


def test_sim_cli_refuses_a_bad_size_in_one_line(capsys):
    assert cli.main(["sim", "--scenario", "step", "--amplitude-mm", "120"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not fit on the plate" in err


def test_sim_cli_runs_a_sized_circle(capsys):
    assert cli.main(["sim", "--scenario", "circle", "--radius-mm", "15", "--period-s", "2",
                     "--duration", "3"]) == 0
    out = capsys.readouterr().out
    assert "radius_m 0.015" in out and "scenario circle:" in out
