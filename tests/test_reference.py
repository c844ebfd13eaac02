"""The trajectory as the loop reads it: a Hold fixed, the feedforward read one lead later
through the large-angle inverse, a move the ball does not follow re-planned."""

import math

import pytest

from balancer_daemon.model import InverseModel, RigParams, feedforward_accel
from balancer_daemon.recovery import Replanner
from balancer_daemon.reference import LoopReference
from balancer_daemon.trajectories import Circle, Hold, Move, Reference, planning_limits

LEAD = 0.03


@pytest.fixture
def parts(cfg):
    params = RigParams.from_config(cfg)
    return params, InverseModel.from_params(params), Replanner(planning_limits(cfg))


def test_a_hold_is_fixed_at_rest_and_a_subclass_is_sampled(parts):
    ref = LoopReference(Hold(0.01, -0.02), LEAD, *parts)
    assert ref.fixed == (0.01, -0.02, 0.0, 0.0, 0.0, 0.0)
    assert ref.at(3.0, (0.0,) * 4, (0.0, 0.0)) == ref.fixed
    assert ref.position(123.0) == (0.01, -0.02)

    class Parked(Hold):
        pass

    sub = LoopReference(Parked(0.01, 0.0), LEAD, *parts)
    assert sub.fixed is None                       # sampled per tick, still at rest
    assert sub.at(3.0, (0.0,) * 4, (0.0, 0.0)) == (0.01, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_a_circle_feeds_forward_the_acceleration_one_lead_later_through_the_inverse(parts):
    params, model, _rp = parts
    c = Circle(0.02, 3.0)
    ref = LoopReference(c, LEAD, *parts)
    assert ref.fixed is None
    out = ref.at(1.0, (0.0,) * 4, (0.0, 0.0))
    now, later = c.sample(1.0), c.sample(1.0 + LEAD)
    assert out[:4] == now[:4]                      # position and velocity at t_ref
    jx, jy = c.jerk(1.0 + LEAD)
    assert out[4:] == feedforward_accel(later[0], later[1], later[4], later[5], jx, jy,
                                        params, model)
    assert out[4] != later[4]                      # the correction is there
    assert ref.position(1.0) == (now[0], now[1])


def test_a_duck_typed_trajectory_is_read_through_its_at(parts):
    class Drift:
        def at(self, t):
            return Reference(0.001 * t, 0.0, 0.001, 0.0, 0.0, 0.0)

    ref = LoopReference(Drift(), LEAD, *parts)
    assert ref.sample(2.0) == (0.002, 0.0, 0.001, 0.0, 0.0, 0.0)
    # no jerk, no planned end: the feedforward acceleration is the one read a lead later
    assert ref.at(2.0, (0.0,) * 4, (0.0, 0.0)) == (0.002, 0.0, 0.001, 0.0, 0.0, 0.0)


def test_a_broken_trajectory_does_not_stop_the_telemetry(parts):
    class Broken:
        def sample(self, t):
            raise RuntimeError("bug")

    assert all(math.isnan(v) for v in LoopReference(Broken(), LEAD, *parts).position(1.0))


def test_a_move_the_ball_lags_is_replanned_from_the_ball(cfg, parts):
    move = Move(0.0, 0.0, 0.0, 0.03, 0.0, planning_limits(cfg))
    rp = parts[2]
    ref = LoopReference(move, LEAD, *parts)
    t = 0.5 * move.duration_s
    ahead = ref.at(t, (move.sample(t)[0], 0.0, 0.0, 0.0), (0.0, 0.0))
    assert rp.replans == 0 and ahead[0] == move.sample(t)[0]
    # the ball 1 cm behind the move: re-planned from it (from rest), not chased
    lagging = ref.at(t, (move.sample(t)[0] - 0.01, 0.0, 0.0, 0.0), (0.0, 0.0))
    assert rp.replans == 1
    assert lagging[0] == pytest.approx(move.sample(t)[0] - 0.01, abs=1e-12)
