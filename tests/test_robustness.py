"""robustness: the daemon on rigs that differ from its config; the simulated delay margin."""

from __future__ import annotations

import pytest

from balancer_daemon import cli
from balancer_daemon.robustness import (DEAD_TIME_ADAPT, DECLARED_BACKLASH, FINER_SENSORS, VARIANTS,
                                        _keeps_ball,
                                        format_table, level_offset_removal_s, nudge_grows,
                                        parse_range, robustness_row, robustness_table,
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
    # hold 0.11 mm with the deadband dither (controller.deadband_dither auto); 0.32 mm
    # without: the ball came to rest up to 0.5 mm off centre, in the servo deadband's zone
    assert not fine["ball_lost"] and fine["settling_time_s"] <= 0.40 and fine["hold_rms_mm"] <= 0.13
    never = cfg.replace(**{"controller.deadband_dither": "never"})
    assert robustness_row(never, v["0.1 mm grid (declared)"])["hold_rms_mm"] > 0.2


def test_a_declared_backlash_is_compensated(cfg):
    """controller.backlash_compensation 1 with the true 0.015 rad play declared: the step
    settles in 2.88 s (never undeclared), hold 0.83 mm (4.7 mm)."""
    row = robustness_row(cfg, DECLARED_BACKLASH)
    assert not row["ball_lost"] and row["settling_time_s"] is not None
    assert row["settling_time_s"] <= 3.3 and row["hold_rms_mm"] <= 0.95


def test_a_plate_off_level_the_config_does_not_know_is_trimmed_by_the_bias_observer(cfg):
    """estimator.bias_time_constant_s (shipped on): the step on a plate 0.02 rad off level
    settles (0.69 s / hold 0.44 mm measured; never / 12.6 mm without the observer), and a
    0.03 rad offset is gone within seconds (8.8 s; never in 20 s without it)."""
    v = {x.name: x for x in VARIANTS}
    row = robustness_row(cfg, v["plate 0.02 rad off level"])
    assert not row["ball_lost"] and row["settling_time_s"] is not None
    assert row["settling_time_s"] <= 0.80 and row["hold_rms_mm"] <= 0.51
    assert level_offset_removal_s(cfg, 0.03) <= 10.1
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


def test_an_observer_row_changes_the_daemon_only(cfg):
    v = {x.name: x for x in DEAD_TIME_ADAPT}["+60 ms dead time, observer on"]
    daemon, plant = v.configs(cfg)
    assert daemon.estimator.dead_time_adapt and not plant.estimator.dead_time_adapt
    assert daemon.servo.dead_time_s == cfg.servo.dead_time_s
    assert plant.servo.dead_time_s == pytest.approx(cfg.servo.dead_time_s + 0.06)


def test_the_dead_time_observer_calms_the_hold_at_plus_60_ms(cfg):
    """The released ball on a rig with 60 ms the daemon does not know: without the observer
    it oscillates (several mm RMS); with it, the learnt delay brings it to about 0.5 mm."""
    off = robustness_row(cfg, VARIANTS[2])
    on = robustness_row(cfg, {x.name: x for x in DEAD_TIME_ADAPT}["+60 ms dead time, observer on"])
    assert not on["ball_lost"]
    assert on["hold_rms_mm"] < 1.0 < 2.0 < off["hold_rms_mm"]


@pytest.mark.slow
def test_the_whole_table_runs(cfg):
    rows = robustness_table(cfg)
    assert len(rows) == len(VARIANTS) + len(FINER_SENSORS) + 1 + len(DEAD_TIME_ADAPT)
    assert not rows[0]["ball_lost"] and rows[0]["settling_time_s"] < 0.6


def test_the_linear_delay_margin_sits_between_the_held_and_the_moved_ball(cfg):
    """design's linear delay margin (phase margin / crossover; 155 ms with the shipped
    gains) against the lock-step simulation: a ball held near the centre is lost somewhat
    beyond it (195 ms: the quantised loop's oscillation grows with the dead time instead of
    diverging), the planned step and the released ball at about half (75 ms: what
    ``design --dead-time-range`` simulates)."""
    from balancer_daemon.design import analyse_gains
    c = cfg.controller
    linear = analyse_gains(cfg, c.kp, c.ki, c.kd).delay_margin_s
    held = small_signal_delay_margin_s(cfg, resolution_s=0.005)
    assert 0.7 * linear < held < 1.45 * linear
    assert nudge_grows(cfg, held) and not nudge_grows(cfg, 0.06)
    moved = simulated_delay_margin_s(cfg, resolution_s=0.005)
    assert 0.35 * linear < moved < 0.6 * linear
