"""Gain design: pole placement algebra, the Kalman gain against filterpy, the loop model
against its nominal closed form, stability and margins of the recommended gains, the
proposal meeting its own specification."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from balancer_daemon import design as D

warnings.filterwarnings("ignore", category=UserWarning, module="control")


@pytest.fixture(scope="module")
def recommended(cfg):
    # the recommended settings (issue #4 report): estimator noise and dead time, gains
    return cfg.replace(**{"estimator.process_accel_std_m_s2": 0.1,
                          "estimator.dead_time_s": 0.015, "controller.kp": 40.0,
                          "controller.ki": 5.0, "controller.kd": 12.0,
                          "controller.setpoint_weight": 1.0})


@pytest.mark.parametrize("wn,zeta", [(5.0, 0.7), (7.0, 0.85), (8.0, 0.9)])
def test_pole_placement_puts_the_dominant_pair_where_asked(cfg, wn, zeta):
    tm = D.loop_timing(cfg)
    tau, kz = tm.servo_tau_s, tm.rolling_k_s2
    kp, ki, kd = D.pole_placement(tau, wn, zeta, kz=kz)
    roots = np.roots([tau - kd * kz, 1.0 - kp * kz, kd, kp])
    target = complex(-zeta * wn, wn * math.sqrt(max(0.0, 1 - zeta * zeta)))
    assert min(abs(r - target) for r in roots) < 1e-6 * wn
    assert all(r.real < 0 for r in roots)
    # the derivative gain stays below the servo lag over the rolling zero
    assert kd < tau / kz
    assert ki == pytest.approx(kp * D.INTEGRAL_FRACTION * wn)


def test_pole_placement_reduces_to_the_textbook_without_lag_or_rolling():
    kp, _ki, kd = D.pole_placement(0.0, 6.0, 0.8, kz=0.0)
    assert (kp, kd) == pytest.approx((36.0, 9.6))
    with pytest.raises(ValueError):
        D.pole_placement(0.02, 60.0, 0.8)


def test_rolling_zero_constant(cfg):
    tm = D.loop_timing(cfg)
    r = cfg.rig
    # 1/z^2 = r_ball (r_p/d) alpha = 7 r_ball / (5 g): the zero at sqrt(5 g / (7 r_ball))
    assert tm.rolling_k_s2 == pytest.approx(7 * r.r_ball / (5 * r.g), rel=1e-12)
    assert 1 / math.sqrt(tm.rolling_k_s2) == pytest.approx(26.47, abs=0.01)


def test_steady_state_kalman_gain_matches_filterpy():
    dt, var, R = 0.005, 0.09, 0.0025 ** 2 / 12
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, dt], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q = Q_discrete_white_noise(2, dt, var)
    kf.R = np.array([[R]])
    kf.P = np.diag([R, 1.0])
    for _ in range(5000):
        kf.predict()
        kf.update(0.0)
    K0, K1 = D.steady_state_kalman_gain(dt, var, R)
    assert (K0, K1) == pytest.approx((kf.K[0, 0], kf.K[1, 0]), rel=1e-9)


def test_loop_model_equals_the_nominal_smith_loop(recommended):
    """With a perfect model the predictor removes the sensor latency and the PWM wait from
    the loop: the reference-to-position response equals the closed form
    G h kp / (1 + (kd s + kp) G h) e^{-s d_m},  G = lag (1/s^2 - kz),  h = e^{-s T/2}
    (the half-period hold stays inside: the predictor starts from the held command; d_m is
    previewed), at frequencies the Pade forms resolve."""
    tm = D.loop_timing(recommended)
    kp, kd = 40.0, 12.0
    sysd = D.build_loop(tm, kp, 0.0, kd, 1.0)
    cl = sysd["closed"][0, 0]
    tau, kz = tm.servo_tau_s, tm.rolling_k_s2
    for w in (0.5, 2.0, 5.0, 10.0):
        s = 1j * w
        lag = 1.0 / (tau * s + 1.0)
        g = lag * (1.0 / s ** 2 - kz) * np.exp(-s * 0.5 * tm.period_s)
        nominal = kp * g / (1.0 + (kd * s + kp) * g) * np.exp(-s * tm.model_delay_s)
        full = complex(np.asarray(cl(s)).reshape(-1)[0])
        assert abs(full - nominal) < 1e-4 * abs(nominal), w


def test_recommended_gains_are_stable_with_margins(recommended, capsys):
    d = D.analyse_gains(recommended, 40.0, 5.0, 12.0)
    with capsys.disabled():
        print(f"\n[design] recommended kp 40 ki 5 kd 12: gain margin {d.gain_margin_db:.1f} dB at "
              f"{d.phase_crossover_rad_s:.1f} rad/s, phase margin {d.phase_margin_deg:.1f} deg at "
              f"{d.crossover_rad_s:.1f} rad/s, delay margin {d.delay_margin_s * 1e3:.0f} ms, "
              f"bandwidth {d.bandwidth_rad_s:.1f} rad/s; hard 30 mm step: settling "
              f"{d.settling_time_s:.3f} s, overshoot {d.overshoot_pct:.2f} %")
        print("[design] closed-loop poles: " + ", ".join(f"{p:.1f}" for p in d.closed_loop_poles))
    assert d.stable
    assert d.gain_margin_db > 4.0
    assert d.phase_margin_deg > 30.0
    assert d.delay_margin_s > 0.03          # > the PWM period: a mistimed frame is survivable
    assert all(p.real < 0 for p in d.closed_loop_poles)


def test_config_default_gains_are_stable_too(cfg, capsys):
    d = D.analyse_gains(cfg, cfg.controller.kp, cfg.controller.ki, cfg.controller.kd)
    with capsys.disabled():
        print(f"\n[design] config defaults kp {cfg.controller.kp:g} ki {cfg.controller.ki:g} "
              f"kd {cfg.controller.kd:g}: GM {d.gain_margin_db:.1f} dB, PM "
              f"{d.phase_margin_deg:.1f} deg, crossover {d.crossover_rad_s:.1f} rad/s")
    assert d.stable and d.gain_margin_db > 3.0 and d.phase_margin_deg > 25.0


def test_propose_gains_meets_its_own_specification(recommended):
    d = D.propose_gains(recommended, 0.6, 3.0)
    assert d.target_settling_time_s == 0.6 and d.target_overshoot_pct == 3.0
    assert d.settling_time_s <= 0.6 * 1.02
    assert d.overshoot_pct <= 3.05
    assert d.stable and d.kp > 0 and d.kd > 0 and d.ki >= 0
    assert d.setpoint_weight == 1.0
    t, y = d.step_response
    assert len(t) == len(y) and y[-1] == pytest.approx(1.0, abs=0.02)
    text = D.format_design(d)
    for needle in ("kp:", "ki:", "kd:", "gain margin", "phase margin", "closed-loop poles",
                   "textbook PD"):
        assert needle in text
    json.dumps(d.to_dict())                 # the CLI's --json


def test_bad_specifications_are_refused(cfg):
    with pytest.raises(ValueError):
        D.propose_gains(cfg, 0.0, 3.0)
    with pytest.raises(ValueError):
        D.propose_gains(cfg, 0.6, 120.0)


def test_the_design_gain_is_the_update_the_estimator_runs(cfg):
    """loop_timing's Kalman gain follows estimator.measurement_model: the Riccati gain for
    'gaussian', the cell update's own mean gain for 'cell' (smaller: a held ball's reading
    tells less), and the observer poles follow the gain."""
    from balancer_daemon.estimator import BallEstimator
    from balancer_daemon.estimator.measurement import steady_state_gain
    gauss = cfg.replace(**{"estimator.measurement_model": "gaussian"})
    cell = cfg.replace(**{"estimator.measurement_model": "cell"})
    tg, tc = D.loop_timing(gauss), D.loop_timing(cell)
    est = BallEstimator(gauss)
    assert (tg.K0, tg.K1) == pytest.approx(
        D.steady_state_kalman_gain(est.scan_period_s, est.accel_var, est.R), rel=1e-12)
    est = BallEstimator(cell)
    assert (tc.K0, tc.K1) == pytest.approx(
        steady_state_gain(est.measurement, est.scan_period_s, est.accel_var), rel=1e-12)
    assert tc.K0 < tg.K0 and tc.K1 < tg.K1
    assert max(p.real for p in tc.observer_poles) > max(p.real for p in tg.observer_poles)


def _gains(cfg, kp, ki, kd):
    return cfg.replace(**{"controller.kp": kp, "controller.ki": ki, "controller.kd": kd})


def _lockstep_lost(cfg, scenario, extra_dead_s):
    from balancer_daemon.simulation import run_lockstep, score
    plant = cfg.replace(**{"servo.dead_time_s": cfg.servo.dead_time_s + extra_dead_s})
    return bool(score(cfg, scenario, run_lockstep(cfg, scenario, plant_cfg=plant))["ball_lost"])


def _lockstep_margins(cfg, resolution_s):
    """The lock-step search of the same figures: the step at each of the model's start
    phases (median) and the released ball (the hold scenario, both axes)."""
    import statistics
    from balancer_daemon.loop_model import first_loss_s, step_phases_s, step_scenario_at
    steps = [first_loss_s(lambda d, sc=step_scenario_at(ph): _lockstep_lost(cfg, sc, d),
                          resolution_s=resolution_s) for ph in step_phases_s(cfg)]
    hold = first_loss_s(lambda d: _lockstep_lost(cfg, "hold", d), resolution_s=resolution_s)
    return {"step_s": statistics.median(steps), "step_first_s": min(steps),
            "step_last_s": max(steps), "step_phase0_s": steps[0], "released_s": hold,
            "moved_s": min(statistics.median(steps), hold)}


@pytest.mark.parametrize("gains", [None, (40.0, 5.0, 12.0)], ids=["shipped", "40-5-12"])
def test_the_reported_delay_margin_agrees_with_the_lock_step_simulation(cfg, gains, capsys):
    """design's delay margin to plan with (the model of the loop as it runs, at the move's
    amplitude) against the same search on the lock-step simulation of the daemon (the
    planned step at the same start phases, the released ball): within 20 %.  The linear
    small-signal margin is far above both."""
    c = cfg.controller
    g = cfg if gains is None else _gains(cfg, *gains)
    d = D.analyse_gains(g, *(gains or (c.kp, c.ki, c.kd)), moved=True)
    sim = _lockstep_margins(g, resolution_s=0.005)
    with capsys.disabled():
        print(f"\n[design] delay margin: linear {d.delay_margin_s * 1e3:.1f} ms, model "
              f"{d.moved_delay_margin_s * 1e3:.1f} ms, lock-step {sim['moved_s'] * 1e3:.1f} ms")
    assert 0.02 < sim["moved_s"] < 0.3
    assert d.moved_delay_margin_s == pytest.approx(sim["moved_s"], rel=0.2)
    assert d.moved_delay_margin_s < 0.8 * d.delay_margin_s
    text = D.format_design(d)
    assert "plan with" in text and "small signal" in text


@pytest.mark.slow
def test_the_model_margins_over_a_sweep_of_gain_sets(cfg, capsys):
    """The model's margins against the lock-step's over gain sets scaled in loop speed
    (robustness.tradeoff's scaling) and one stiffer set; printed as the README's table."""
    from balancer_daemon.robustness import small_signal_delay_margin_s
    c = cfg.controller
    sets = [("shipped", 1.0), ("x1.15", 1.15), ("x0.85", 0.85), ("x0.7", 0.7)]
    rows = [(name, (c.kp * k * k, c.ki * k ** 3, c.kd * k)) for name, k in sets]
    rows.append(("40-5-12", (40.0, 5.0, 12.0)))
    ratios = []
    for name, gains in rows:
        g = _gains(cfg, *gains)
        d = D.analyse_gains(g, *gains, moved=True)
        sim = _lockstep_margins(g, resolution_s=0.0025)
        held = small_signal_delay_margin_s(g)
        mm = d.moved_margins
        ratio = d.moved_delay_margin_s / sim["moved_s"]
        ratios.append(ratio)
        with capsys.disabled():
            print(f"\n[design] {name} kp/ki/kd {gains[0]:.1f}/{gains[1]:.2f}/{gains[2]:.1f}: "
                  f"linear {d.delay_margin_s * 1e3:.1f} | held model "
                  f"{mm['held_s'] * 1e3:.1f} lock-step {held * 1e3:.1f} | step model "
                  f"{mm['step_s'] * 1e3:.1f} ({mm['step_first_s'] * 1e3:.1f}-"
                  f"{mm['step_last_s'] * 1e3:.1f}) lock-step {sim['step_s'] * 1e3:.1f} "
                  f"({sim['step_first_s'] * 1e3:.1f}-{sim['step_last_s'] * 1e3:.1f}, phase 0 "
                  f"{sim['step_phase0_s'] * 1e3:.1f}) | released model "
                  f"{mm['released_s'] * 1e3:.1f} lock-step {sim['released_s'] * 1e3:.1f} | "
                  f"moved model {d.moved_delay_margin_s * 1e3:.1f} lock-step "
                  f"{sim['moved_s'] * 1e3:.1f} ratio {ratio:.2f}")
    assert all(0.8 < r < 1.2 for r in ratios)
