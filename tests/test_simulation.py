"""The daemon's very loop against the simulated rig: lock-step scenarios and a real-time pty run.

Bounds here are loose on purpose (they guard against breakage on a noisy shared machine);
the targets themselves are measured by ``benchmarks/bench_closed_loop.py``.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from balancer_daemon import cli
from balancer_daemon.config import load_config
from balancer_daemon.simulation import SCENARIOS, run_lockstep, run_realtime, score


@pytest.fixture(scope="module")
def cfg():
    return load_config("config/balancer.yaml")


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
    assert m["ticks"] == int(round(SCENARIOS[name].duration_s * cfg.controller.rate_hz))
    # the supervisor went through the handshake to balancing, and stayed there
    states = [str(tr[2]) for tr in result.transitions]
    assert states[-1].endswith("BALANCING") or "balancing" in states[-1].lower()


def test_step_reaches_the_target(runs):
    result, m = runs["step"]
    t, x, y = result.truth[-1]
    assert math.hypot(x - 0.030, y) < 0.002
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 2.0
    assert m["overshoot_pct"] < 15.0


def test_hold_brings_the_released_ball_to_the_centre(runs):
    result, m = runs["hold"]
    assert m["max_deviation_mm"] >= 24.0           # it started 25 mm out
    assert m["steady_state_rms_mm"] < 1.5


def test_circle_is_tracked(runs):
    _, m = runs["circle"]
    assert m["tracking_rms_mm"] < 3.0


def test_disturbance_kicks_are_rejected(runs):
    result, m = runs["disturbance"]
    assert 3.0 < m["max_deviation_mm"] < 30.0      # the kicks really moved the ball
    assert all(v is not None and v < 2.0 for v in m["kick_resettle_s"])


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
    assert result.fell_off_at is None and m["steady_state_rms_mm"] < 3.0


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
    assert 250 <= m["ticks"] <= 301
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
