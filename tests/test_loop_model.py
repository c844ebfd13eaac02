"""loop_model: the per-axis model of the loop against the lock-step simulation it stands for,
and the margin search."""

from __future__ import annotations

import math

import numpy as np
import pytest

from balancer_daemon import loop_model as LM
from balancer_daemon.simulation import run_lockstep, trajectory_of


def _lockstep_step(cfg):
    res = run_lockstep(cfg, "step")
    t = np.array([a[0] for a in res.truth])
    x = np.array([a[1] for a in res.truth])
    cmds = [(r.t, r.phi_x) for r in res.records if math.isfinite(r.phi_x)]
    return t, x, cmds


def test_the_rig_fed_the_lock_steps_commands_moves_the_ball_as_the_simulator_does(cfg):
    """Firmware slew and event grid, PWM hold, deadband, servo lag and slew, plant: the
    model's rig driven open-loop by the commands the daemon sent in a lock-step step run
    puts the ball where the simulator did (it integrates its own errors: 30 mm move)."""
    t, x, cmds = _lockstep_step(cfg)
    m = LM.AxisLoop(cfg)
    rig = LM._Rig(m, 0.0, 0.0, 0.0, m.timing.scan_period_s / LM.FINE_STEPS_PER_SCAN)
    scan = m.timing.scan_period_s
    # the host ticks one BALL frame after the scan: the tick's index on the scan grid
    by_tick = {int(round((tc - m.host_lag_s) / scan)): c for tc, c in cmds}
    xs = []
    for k in range(int(round(2.0 / scan))):
        rig.firmware(k * scan)
        if k in by_tick:
            rig.servo_frame(k * scan + m.wire_s, by_tick[k])
        for _ in range(LM.FINE_STEPS_PER_SCAN):
            xs.append(rig.step())
    tm = np.arange(1, len(xs) + 1) * rig.h
    sel = (t > 0.9) & (t < 1.6)
    err = np.interp(t[sel], tm, xs) - x[sel]
    assert np.max(np.abs(x[sel])) > 0.029
    assert np.sqrt(np.mean(err ** 2)) < 0.0001


def test_the_closed_loop_model_follows_the_lock_step_step(cfg):
    """The whole model (estimator with the cell update, predictor, controller, re-planner)
    on the reference rig: the planned 30 mm step as the lock-step simulation runs it."""
    t, x, _cmds = _lockstep_step(cfg)
    run = LM.AxisLoop(cfg).run(0.0, trajectory=trajectory_of("step", cfg))
    assert run.lost_at_s is None
    err = np.interp(t, run.t, run.x) - x
    assert np.sqrt(np.mean(err[t > 0.5] ** 2)) < 0.0003
    assert run.peak_m == pytest.approx(np.max(np.abs(x)), abs=0.0003)


def test_unmodelled_dead_time_loses_the_moved_ball_far_below_the_linear_margin(cfg):
    run = LM.AxisLoop(cfg).run(0.15, trajectory=trajectory_of("step", cfg))
    assert run.lost_at_s is not None and 1.0 < run.lost_at_s < 2.5
    assert LM.AxisLoop(cfg).run(0.0, 0.02, 0.02).lost_at_s is None


def test_first_loss_finds_the_first_failure_not_a_later_one():
    # lost on [0.045, 0.05) and from 0.08 on: the 10 ms scan steps over the narrow window
    # (a window between two scan points is invisible to it) and bisects below 0.08
    lost = lambda d: 0.045 <= d < 0.05 or d >= 0.08          # noqa: E731
    assert LM.first_loss_s(lost, resolution_s=0.001) == pytest.approx(0.08, abs=0.001)
    # lost on [0.03, 0.05) and from 0.08 on: the first failing scan point is 0.03
    lost = lambda d: 0.03 <= d < 0.05 or d >= 0.08           # noqa: E731
    assert LM.first_loss_s(lost, resolution_s=0.001) == pytest.approx(0.03, abs=0.001)
    assert LM.first_loss_s(lambda d: d >= 0.0371, resolution_s=0.0005) == \
        pytest.approx(0.0371, abs=0.0005)
    assert LM.first_loss_s(lambda d: True) == 0.0
    assert LM.first_loss_s(lambda d: False, hi_s=0.1) == 0.1


def test_step_phases_span_one_pwm_frame(cfg):
    ph = LM.step_phases_s(cfg, 5)
    assert ph[0] == 0.0 and len(ph) == 5
    assert max(ph) < 1.0 / cfg.servo.pwm_rate_hz
    sc = LM.step_scenario_at(0.008)
    assert sc.trajectory.args["t_step_s"] == pytest.approx(1.008)


def test_lifting_the_slew_limit_moves_the_step_margin(cfg):
    """The slew limit is part of what loses the moved ball: without it the model's step
    survives more dead time (one phase, coarse)."""
    base = LM.moved_delay_margins_s(cfg, phases=1, resolution_s=0.005)["step_s"]
    free = LM.moved_delay_margins_s(cfg, limits=LM.Limits(slew=False), phases=1,
                                    resolution_s=0.005)["step_s"]
    assert free > base
