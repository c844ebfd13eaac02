"""The process model: the rolling centre's acceleration over a step (estimator/process_model.py)."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.estimator.plate_rate import PlateRateModel
from balancer_daemon.estimator.process_model import ProcessModel
from balancer_daemon.model import InverseModel, RigParams, forward_model


@pytest.fixture
def rig(cfg):
    p = RigParams.from_config(cfg)
    return p, InverseModel.from_params(p), cfg.servo.time_constant_s


def test_a_held_servo_gives_the_still_plate_forward_model(rig):
    """Servo at its command (no rate: ``xi' = x'``), ball moving along x only: u is the
    forward model at that angle and velocity on each axis."""
    p, m, tau = rig
    pm = ProcessModel.for_rig(p, m, tau, plate_rate=False)
    pm.command(None, 0.05, -0.03)
    assert pm.oxd == 0.0 and pm.oyd == 0.0
    ux, uy = pm.accel(0.0, 0.005, 0.01, 0.2, 0.0, 0.0)
    assert ux == pytest.approx(forward_model(0.05, 0.2, m), rel=1e-12)
    assert uy == pytest.approx(forward_model(-0.03, 0.0, m), rel=1e-12)
    assert pm.servo.t == 0.005


def test_the_offsets_follow_the_servo_state(rig):
    p, m, tau = rig
    pm = ProcessModel.for_rig(p, m, tau)
    assert (pm.ox, pm.oxd, pm.oy, pm.oyd) == (0.0, 0.0, 0.0, 0.0)
    pm.command(0.0, 0.1, -0.05)              # in effect at once: the servo starts turning
    assert pm.oxd > 0.0 > pm.oyd and pm.ox == 0.0
    mx, my = pm.advance(0.01)
    s = pm.servo
    assert s.t == 0.01 and 0.0 < mx < s.px < 0.1 and -0.05 < s.py < my < 0.0
    assert (pm.ox, pm.oxd, pm.oy, pm.oyd) == pm.rolling.offsets(s.px, s.py, s.cx, s.cy)
    assert pm.advance(0.01) == (s.px, s.py)  # no time: the present angles, nothing moves


def test_without_rolling_the_offsets_stay_zero(rig):
    p, m, tau = rig
    pm = ProcessModel.for_rig(p, m, tau, rolling=False)
    pm.command(0.0, 0.1, 0.1)
    pm.advance(0.02)
    assert (pm.ox, pm.oxd, pm.oy, pm.oyd) == (0.0, 0.0, 0.0, 0.0)


def test_the_plate_rate_term_is_added_when_modelled(rig):
    """A turning plate: u with the fling less u without is the fling of a plate-rate model
    fed the same angles."""
    p, m, tau = rig
    on, off = (ProcessModel.for_rig(p, m, tau, plate_rate=b) for b in (True, False))
    ref = PlateRateModel(p)
    assert off.plate is None
    for k in range(8):
        t0, t1 = 0.005 * k, 0.005 * (k + 1)
        for pm in (on, off):
            pm.command(t0, 0.02 * k, -0.01 * k)
        s = on.servo
        want = ref.accel(t0, s.px, s.py, 0.03 - on.ox, -0.02 - on.oy)
        u_on = on.accel(t0, t1, 0.03, 0.0, -0.02, 0.0)
        u_off = off.accel(t0, t1, 0.03, 0.0, -0.02, 0.0)
        assert u_on[0] - u_off[0] == pytest.approx(want[0], rel=1e-9, abs=1e-15)
        assert u_on[1] - u_off[1] == pytest.approx(want[1], rel=1e-9, abs=1e-15)
    assert want[0] != 0.0


def test_a_clock_restart_voids_the_planned_commands(rig):
    p, m, tau = rig
    pm = ProcessModel.for_rig(p, m, tau)
    pm.command(1.0, 0.1, 0.1)                # planned for later
    pm.clock_restarted(0.5, first=True)
    assert pm.servo.t == 0.5
    pm.advance(2.0)
    assert (pm.servo.px, pm.servo.py) == (0.0, 0.0)
    pm.command(2.0, 0.1, 0.0)
    pm.clock_restarted(3.0, first=False)     # a later restart keeps the model's time
    assert pm.servo.t == 2.0 and pm.servo.cx == 0.1


def test_catch_up_only_moves_forward_and_reset_levels(rig):
    p, m, tau = rig
    pm = ProcessModel.for_rig(p, m, tau)
    pm.command(0.0, 0.1, 0.0)
    pm.catch_up(0.02)
    px = pm.servo.px
    pm.catch_up(0.01)
    assert pm.servo.t == 0.02 and pm.servo.px == px
    pm.reset()
    s = pm.servo
    assert (s.t, s.px, s.cx, pm.ox, pm.oxd) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert math.isfinite(pm.accel(0.0, 0.005, 0.0, 0.0, 0.0, 0.0)[0])


def test_friction_is_kept_for_the_next_predict_step_only_at_its_velocity(rig, monkeypatch):
    """friction() is model.friction_phi_2d on x' = xi' - r theta'; the next accel from that
    very velocity takes it from there (no second evaluation) and gives the same floats as a
    model that never asked; another velocity, new offsets or a zero component evaluate
    afresh."""
    import balancer_daemon.estimator.process_model as pm_mod
    from balancer_daemon.model import friction_phi_2d

    p, m, tau = rig
    twins = [ProcessModel.for_rig(p, m, tau) for _ in range(2)]
    for pm in twins:
        pm.command(0.0, 0.05, -0.03)          # turning: theta' != 0
        pm.advance(0.005)
    asked, fresh = twins
    calls = []
    monkeypatch.setattr(pm_mod, "friction_phi_2d", lambda vx, vy, mm: calls.append(1)
                        or friction_phi_2d(vx, vy, mm))

    def step(t0, vx, vy):
        n = len(calls)
        u = asked.accel(t0, t0 + 0.005, 0.01, vx, -0.02, vy)
        assert u == fresh.accel(t0, t0 + 0.005, 0.01, vx, -0.02, vy)
        return len(calls) - n - 1                 # evaluations by `asked` (fresh: one)

    f = asked.friction(0.12, -0.07)
    assert f == friction_phi_2d(0.12 - asked.oxd, -0.07 - asked.oyd, m)
    assert step(0.005, 0.12, -0.07) == 0         # kept
    asked.friction(0.12, -0.07)
    assert step(0.010, 0.11, -0.07) == 1         # another velocity
    asked.friction(0.12, -0.07)
    for pm in twins:
        pm.command(0.0, -0.04, 0.02)           # in effect at once: new offsets
    assert step(0.015, 0.12, -0.07) == 1
    asked.friction(asked.oxd, -0.07)            # x' = 0 exactly: not kept
    assert step(0.020, fresh.oxd, -0.07) == 1
    asked.friction(0.12, -0.07)
    vx, vy = 0.12 - asked.oxd, -0.07 - asked.oyd     # the velocity it was asked at
    asked.reset()
    fresh.reset()
    assert (asked.oxd, asked.oyd) == (0.0, 0.0)
    assert step(0.0, vx, vy) == 1                # reset forgets it
