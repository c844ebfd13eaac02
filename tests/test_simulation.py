"""The daemon's very loop against the simulated rig: lock-step scenarios and a real-time pty run.

Lock-step runs are deterministic (virtual time, seeded noise), so their figures are bounded
close to what they measure: each bound is the measured figure plus about 15 %
(``benchmarks/bench_closed_loop.py`` prints the figures themselves).  The margin is not for
noise -- there is none -- but for harmless changes that move a figure by rounding or by a
few control ticks (an estimator refactor reordering float sums, a dependency's libm); a
regression of the loop fails it: without the dead-time prediction, step settling goes up
threefold, circle tracking too, and hold's steady state by 17 %.  The real-time run over a
pty shares the machine with everything else and keeps loose bounds.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from balancer_daemon import cli
from balancer_daemon.simulation import SCENARIOS, run_lockstep, run_realtime, score


@pytest.fixture(scope="module")
def runs(cfg):
    out = {}
    for name in ("step", "hold", "circle", "disturbance"):
        result = run_lockstep(cfg, name)
        out[name] = (result, score(cfg, name, result))
    return out


@pytest.mark.parametrize("name", ["step", "hold", "circle", "disturbance"])
def test_ball_stays_on_the_plate_and_commands_stay_in_limits(cfg, runs, name):
    result, m = runs[name]
    assert result.fell_off_at is None and not m["ball_lost"]
    assert m["max_abs_phi_rad"] <= cfg.limits.phi_max + 1e-12
    balancing = [r for r in result.records if r.state == "BALANCING"]
    assert len(balancing) > 0.9 * len(result.records)
    assert all(math.isfinite(r.phi_x) and math.isfinite(r.phi_y) for r in balancing)
    # one tick per BALL frame (the scan rate), plus the start and the handshake's timeouts
    frames = SCENARIOS[name].duration_s * cfg.sensor.scan_rate_hz
    assert abs(m["ticks"] - frames) <= 3 and m["timeout_ticks"] <= 3
    # the supervisor went through the handshake to balancing, and stayed there
    states = [str(tr[2]) for tr in result.transitions]
    assert states[-1].endswith("BALANCING") or "balancing" in states[-1].lower()


def test_step_reaches_the_target(runs):
    result, m = runs["step"]
    t, x, y = result.truth[-1]
    assert math.hypot(x - 0.030, y) < 0.002
    # a planned (time-optimal) 30 mm step since issue 14; bounds ~15 % above the figures
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.41   # measures 0.35 s
    assert m["overshoot_pct"] < 1.14                                          # 0.99 %
    # the bias observer (estimator.bias_time_constant_s) learns a little at the target
    assert m["steady_state_rms_mm"] < 0.134                                   # 0.116 mm


def test_hold_brings_the_released_ball_to_the_centre(runs):
    result, m = runs["hold"]
    assert m["max_deviation_mm"] >= 24.0           # it started 25 mm out
    assert m["steady_state_rms_mm"] < 0.126                                   # 0.109 mm
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 1.67   # 1.45 s (1 mm)


def test_circle_is_tracked(runs):
    _, m = runs["circle"]
    # the robust gains (bringup, issue 12) gave up circle tracking (0.29 -> 0.70 mm); the
    # servo deadband compensation (deadband.py) brought it back
    assert m["tracking_rms_mm"] < 0.30                                        # 0.260 mm


def test_disturbance_kicks_are_rejected(runs):
    result, m = runs["disturbance"]
    assert 3.0 < m["max_deviation_mm"]             # the kicks really moved the ball
    # with the kick recovery (recovery.py); without: 14.5 mm, 0.44 / 0.63 s
    assert m["max_deviation_mm"] < 12.9                                       # 11.3 mm
    assert all(v is not None and v < 0.45 for v in m["kick_resettle_s"])     # 0.37, 0.37 s


def test_lockstep_is_deterministic(cfg):
    a = score(cfg, "hold", run_lockstep(cfg, "hold", duration_s=1.0, seed=3))
    b = score(cfg, "hold", run_lockstep(cfg, "hold", duration_s=1.0, seed=3))
    for key in ("steady_state_rms_mm", "max_deviation_mm", "max_abs_phi_rad"):
        assert a[key] == b[key]


def test_noisy_sensor_with_dropouts_still_balances(cfg):
    noisy = cfg.replace(**{"sensor.noise_m": 0.0005, "sensor.dropout_prob": 0.1,
                           "estimator.measurement_std_m": 0.0005})
    result = run_lockstep(noisy, "hold", duration_s=5.0, seed=7)
    m = score(noisy, "hold", result)
    assert result.fell_off_at is None
    # 0.222 mm with the bias observer (0.152 without); seeds 1-8 give 0.16-0.49, mean 0.26
    # (without: 0.15-0.63, mean 0.27)
    assert m["steady_state_rms_mm"] < 0.26


def test_sim_command_writes_json_csv_and_plot(tmp_path, capsys):
    js, cs, png = tmp_path / "m.json", tmp_path / "t.csv", tmp_path / "p.png"
    code = cli.main(["sim", "--scenario", "hold", "--duration", "1", "--seed", "2",
                     "--json", str(js), "--csv", str(cs), "--plot", str(png)])
    assert code == 0
    out = capsys.readouterr().out
    assert out.startswith("scenario hold:")
    metrics = json.loads(js.read_text())
    for key in ("scenario", "settling_time_s", "overshoot_pct", "steady_state_rms_mm",
                "tracking_rms_mm", "max_deviation_mm", "max_abs_phi_rad", "ball_lost", "ticks",
                "deadline_misses", "wall_s", "realtime_factor"):
        assert key in metrics
    assert metrics["ticks"] == 200
    header = cs.read_text().splitlines()[0].split(",")
    assert "x_true" in header and "phi_x" in header and len(cs.read_text().splitlines()) == 201
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_sim_command_rejects_a_bad_duration(capsys):
    assert cli.main(["sim", "--duration", "-1"]) == 2
    assert "--duration must be > 0" in capsys.readouterr().err


def test_realtime_over_a_pty(cfg):
    """One short real-time run: simrig in a child process, the daemon over the pty path."""
    result = run_realtime(cfg, "hold", duration_s=1.5, lead_s=0.5)
    m = score(cfg, "hold", result)
    assert result.fell_off_at is None and not m["ball_lost"]
    # a tick per frame (the host's run can outlast its 1.5 s by a frame or two on a loaded
    # machine: 302 was seen), plus at most one timeout tick per 1.5 periods without one (load)
    assert 250 <= m["frame_ticks"] <= 1.5 * cfg.sensor.scan_rate_hz + 3
    assert m["timeout_ticks"] <= 1.5 * cfg.controller.rate_hz / 1.5 + 1
    # the ball released 25 mm out was caught and brought in
    t, x, y = result.truth[-1]
    assert math.hypot(x, y) < 0.010
    assert m["deadline_misses"] < 0.2 * m["ticks"]   # loose: CI machines are shared


def test_simrig_prints_its_pty_and_symlink(tmp_path):
    link = tmp_path / "rig"
    proc = subprocess.run([sys.executable, "-m", "balancer_daemon.cli", "simrig", "--link", str(link),
                           "--duration", "0.3"], capture_output=True, text=True, timeout=30,
                          cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout.splitlines()[0]
    assert first.startswith("simulated rig on /dev/pts/") and str(link) in first
    assert not link.exists()            # cleaned up on exit


def test_long_lockstep_runs_report_progress(cfg):
    seen = []
    run_lockstep(cfg, "hold", duration_s=25.0, progress=lambda t, d: seen.append((round(t), d)))
    assert seen == [(10, 25.0), (20, 25.0)]


# --------------------------------------------------------------------------- the registry

def _choices(parser, command):
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return tuple(next(a for a in sub._actions if a.dest == "scenario").choices)


def test_the_cli_offers_exactly_the_registered_scenarios():
    parser = cli.build_parser()
    for command in ("sim", "simrig", "run"):
        assert _choices(parser, command) == tuple(SCENARIOS)


def test_one_registry_entry_is_a_whole_new_scenario(cfg, monkeypatch, capsys):
    """A scenario added to the registry alone is offered by the CLI, runs and is scored."""
    from balancer_daemon.sim import scenarios as reg

    name, entry = reg._entry(reg.World("test-orbit", 1.0, initial=(0.01, 0.0, 0.0, 0.0)),
                             "Circle", "tracking", radius_m=0.01, period_s=0.5)
    monkeypatch.setitem(reg.SCENARIOS, name, entry)
    for command in ("sim", "simrig", "run"):
        assert name in _choices(cli.build_parser(), command)
    assert cli.main(["sim", "--scenario", name, "--json", "-"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["scenario"] == name and m["ticks"] == int(cfg.controller.rate_hz)
    assert m["tracking_rms_mm"] is not None and m["settling_time_s"] is None


# --------------------------------------------------------------------------- a rig unlike its config

def _write_cfg(path, cfg_path, **changes):
    """A copy of the YAML at ``cfg_path`` with ``section.key`` values changed."""
    import yaml

    data = yaml.safe_load(open(cfg_path))
    for dotted, v in changes.items():
        sec, key = dotted.split(".")
        data[sec][key] = v
    path.write_text(yaml.safe_dump(data))
    return path


def test_plant_config_simulates_another_rig(cfg):
    """The daemon believes cfg; the simulated rig has its sensor axes swapped and inverted:
    the unaware daemon loses the ball, the same daemon told the truth balances it."""
    plant = cfg.replace(**{"sensor.axes": "y,-x"})
    unaware = score(cfg, "step", run_lockstep(cfg, "step", plant_cfg=plant))
    aware = score(plant, "step", run_lockstep(plant, "step", plant_cfg=plant))
    same = score(cfg, "step", run_lockstep(cfg, "step"))
    assert unaware["ball_lost"]
    assert not aware["ball_lost"] and aware["settling_time_s"] == pytest.approx(same["settling_time_s"])


def test_sim_command_takes_a_plant_config(tmp_path, capsys):
    from balancer_daemon.config import default_config_path

    plant = _write_cfg(tmp_path / "plant.yaml", default_config_path(),
                       **{"servo.zero_offset_rad": [0.03, 0.0]})
    js = tmp_path / "m.json"
    assert cli.main(["sim", "--scenario", "hold", "--plant-config", str(plant),
                     "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert f"simulated rig: {plant}" in out
    tilted = json.loads(js.read_text())
    assert cli.main(["sim", "--scenario", "hold", "--json", str(js)]) == 0
    level = json.loads(js.read_text())
    # the daemon does not know the plate is 30 mrad off level: it holds the ball off centre
    assert tilted["steady_state_rms_mm"] > 3.0 * level["steady_state_rms_mm"]


def test_a_bad_plant_config_is_one_line(tmp_path, capsys):
    assert cli.main(["sim", "--plant-config", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml: no such file" in err and len(err.strip().splitlines()) == 1


def test_sensor_outliers_exercise_the_gate(cfg):
    """A rig whose grid reports 2 % spurious positions: the estimator gates them out (the
    daemon is not told) and the ball is held."""
    plant = cfg.replace(**{"sensor.outlier_prob": 0.02})
    result = run_lockstep(cfg, "hold", plant_cfg=plant)
    m = score(cfg, "hold", result)
    assert not m["ball_lost"] and m["steady_state_rms_mm"] < 1.0
    assert result.records[-1].outliers > 0.01 * len(result.records)
