"""The scenario registry: every entry names a world, a trajectory that builds, a scoring."""

from __future__ import annotations

import pytest

from balancer_daemon import trajectories as tr
from balancer_daemon.sim import metrics as M
from balancer_daemon.sim.scenarios import SCENARIOS, get_scenario, scenario_names


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_entry_is_complete(name, cfg):
    sc = SCENARIOS[name]
    assert sc.name == name and sc.duration_s > 0
    assert sc.scoring in M.SCORINGS
    traj = tr.build(sc.trajectory.kind, sc.trajectory.args, cfg)
    assert isinstance(traj, tr.Trajectory) and len(traj.sample(0.5)) == 6
    if sc.scoring == "tracking":
        assert sc.period_s is not None and sc.period_s > 0
    if sc.scoring == "kicks":
        assert sc.kicks


def test_names_and_lookup_follow_the_registry():
    assert scenario_names() == tuple(SCENARIOS)
    assert get_scenario("hold") is SCENARIOS["hold"]
    assert get_scenario(SCENARIOS["step"]) is SCENARIOS["step"]


def test_rig_limits_in_a_spec_are_this_rigs_planning_limits(cfg):
    args = {"t_step_s": 1.0, "x0": 0.0, "y0": 0.0, "x1": 0.03, "y1": 0.0, "limits": "rig"}
    step = tr.build("Step", args, cfg)
    assert step.planned
    assert step.shape_s == pytest.approx(tr.min_move_time_s(cfg, 0.030), rel=1e-9)
    with pytest.raises(ValueError, match="needs the rig's config"):
        tr.build("Step", args)
    assert tr.build("Square", SCENARIOS["square"].trajectory.args, cfg)._edge is not None


def test_an_unknown_trajectory_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown trajectory 'Spiral'.*Circle"):
        tr.build("Spiral", {})
