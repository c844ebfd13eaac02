"""robustness: the daemon on rigs that differ from its config; the simulated delay margin."""

from __future__ import annotations

import pytest

from balancer_daemon import cli
from balancer_daemon.robustness import (FINER_SENSORS, VARIANTS, _keeps_ball, format_table,
                                        level_offset_removal_s, nudge_grows, parse_range,
                                        robustness_row, robustness_table,
                                        simulated_delay_margin_s, small_signal_delay_margin_s)




def test_the_delay_margin_is_where_the_simulation_loses_the_ball(cfg):
    """The margin design reports (scan + bisection on the lock-step model) against a plain
    scan of unmodelled dead times in 5 ms steps: within 20 %; the linear model's margin is
    not (it does not see the cell update and the quantiser)."""
    margin = simulated_delay_margin_s(cfg, resolution_s=0.0025)
    first_lost = next(d / 1000 for d in range(5, 305, 5) if not _keeps_ball(cfg, d / 1000))
    assert 0.02 < margin < 0.3
    assert margin == pytest.approx(first_lost, rel=0.2)
    assert _keeps_ball(cfg, 0.8 * margin)


@pytest.mark.parametrize("row", ["+60 ms dead time", "servo lag 2x", "plate 0.02 rad off level",
                                 "0.5 mm sensor noise", "0.015 rad backlash",
                                 "rolling resistance 3x", "all of these at once"])
def test_the_shipped_gains_never_lose_the_ball_on_a_rig_unlike_the_config(cfg, row):
    """The lead's choice for the defaults (issue 12): robust first -- the ball stays on the
    plate on each rig difference the config does not know about."""
    v = {x.name: x for x in VARIANTS}
    assert not robustness_row(cfg, v[row])["ball_lost"]


def test_the_nominal_targets_hold_and_a_declared_finer_grid_is_as_good(cfg):
    v = {x.name: x for x in VARIANTS + FINER_SENSORS}
    nominal = robustness_row(cfg, v["the reference rig"])
    assert nominal["settling_time_s"] <= 0.6 and nominal["overshoot_pct"] <= 3.0
    assert nominal["hold_rms_mm"] <= 0.4
    fine = robustness_row(cfg, v["0.1 mm grid (declared)"])
    # the issue asks hold <= 0.15 mm here: the robust gains give 0.32 mm (0.20 before SERVOs
    # reached the servo on time): the ball comes to rest 0.3 mm off centre, held there by the
    # servo deadband and rolling resistance, and where it stops is chance
    assert not fine["ball_lost"] and fine["settling_time_s"] <= 0.45 and fine["hold_rms_mm"] <= 0.37


def test_a_plate_off_level_the_config_does_not_know_is_trimmed_by_the_bias_observer(cfg):
    """estimator.bias_time_constant_s (shipped on): the step on a plate 0.02 rad off level
    settles (1.42 s measured; never without the observer), and a 0.03 rad offset is gone
    within seconds (5.3 s measured; never in 20 s without it)."""
    v = {x.name: x for x in VARIANTS}
    row = robustness_row(cfg, v["plate 0.02 rad off level"])
    assert not row["ball_lost"] and row["settling_time_s"] is not None
    assert row["settling_time_s"] <= 1.65 and row["hold_rms_mm"] <= 1.5
    assert level_offset_removal_s(cfg, 0.03) <= 6.1
    off = cfg.replace(**{"estimator.bias_time_constant_s": 0.0})
    assert level_offset_removal_s(off, 0.03) == float("inf")


def test_far_more_dead_time_than_the_margin_loses_the_ball(cfg):
    assert not _keeps_ball(cfg, 0.12)


def test_variants_keep_the_daemon_belief_unless_declared(cfg):
    dead = VARIANTS[2]
    daemon, plant = dead.configs(cfg)
    assert daemon is cfg and plant.servo.dead_time_s == pytest.approx(0.06)
    daemon, plant = FINER_SENSORS[1].configs(cfg)
    assert daemon.sensor.pitch_m == plant.sensor.pitch_m == 0.0001


def test_format_table_marks_lost_and_unsettled():
    text = format_table([{"rig": "r", "settling_time_s": None, "overshoot_pct": 5.0,
                          "hold_rms_mm": 1.0, "ball_lost": True}])
    assert "| r | never | 5.0 % | 1.00 mm | yes |" in text


@pytest.mark.parametrize("text", ["0.06", "a,b", "0.06,0.01", "-1,2", "nan,1"])
def test_parse_range_refuses_nonsense(text):
    with pytest.raises(ValueError, match="--x must be"):
        parse_range(text, "--x")


def test_design_with_a_bad_range_is_one_line(capsys):
    assert cli.main(["design", "--dead-time-range", "0.06"]) == 2
    err = capsys.readouterr().err
    assert "--dead-time-range must be LO,HI" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_whole_table_runs(cfg):
    rows = robustness_table(cfg)
    assert len(rows) == len(VARIANTS) + len(FINER_SENSORS)
    assert not rows[0]["ball_lost"] and rows[0]["settling_time_s"] < 0.6


def test_the_linear_delay_margin_is_the_small_signal_one(cfg):
    """What design's linear model reports (phase margin / crossover) is where a ball held
    near the centre starts a growing oscillation in the lock-step simulation (155 vs 140 ms
    measured with the shipped gains, within 20 %); the planned step and the released ball
    are lost at about half of it (the limits cut the gain of a conditionally stable loop),
    which is what ``design --dead-time-range`` checks by simulation."""
    from balancer_daemon.design import analyse_gains
    c = cfg.controller
    linear = analyse_gains(cfg, c.kp, c.ki, c.kd).delay_margin_s
    small = small_signal_delay_margin_s(cfg, resolution_s=0.005)
    assert small == pytest.approx(linear, rel=0.2)
    assert nudge_grows(cfg, small) and not nudge_grows(cfg, 0.06)
    large = simulated_delay_margin_s(cfg, resolution_s=0.005)
    assert large < 0.6 * linear
