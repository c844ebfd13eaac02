"""The scenario registry: every entry names a world, a trajectory that builds, a scoring."""

from __future__ import annotations

import pytest

from balancer_daemon import trajectories as tr
from balancer_daemon.sim import metrics as M
from balancer_daemon.sim.scenarios import SCENARIOS, get_scenario, scenario_names


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_entry_is_complete(name):
    sc = SCENARIOS[name]
    assert sc.name == name and sc.duration_s > 0
    assert sc.scoring in M.SCORINGS
    traj = tr.build(sc.trajectory.kind, sc.trajectory.args)
    assert isinstance(traj, tr.Trajectory) and len(traj.sample(0.5)) == 6
    if sc.scoring == "tracking":
        assert sc.period_s is not None and sc.period_s > 0
    if sc.scoring == "kicks":
        assert sc.kicks


def test_names_and_lookup_follow_the_registry():
    assert scenario_names() == tuple(SCENARIOS)
    assert get_scenario("hold") is SCENARIOS["hold"]
    assert get_scenario(SCENARIOS["step"]) is SCENARIOS["step"]


def test_an_unknown_trajectory_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown trajectory 'Spiral'.*Circle"):
        tr.build("Spiral", {})
