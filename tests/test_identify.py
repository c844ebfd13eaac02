"""balancer identify: the experiment against simulated rigs that differ from the config.

Each rig hides differences the config does not know (dead time, lag, zero offsets, sensor
axes swapped or inverted, play, noise); the experiment runs in lock-step over the same Link
and Runner as the daemon and must find them within the issue's accuracy: dead time within
10 ms, lag within 25 %, zero offsets within 3 mrad, the axis mapping always, in under 60 s of
rig time.
"""

from __future__ import annotations

import json

import pytest
import yaml

from balancer_daemon import cli
from balancer_daemon.config import load_config
from balancer_daemon.identify import (IdentifyLoop, IdentifySettings, RandomMoves, analyse,
                                      config_changes, write_config)
from balancer_daemon.model import per_axis
from balancer_daemon.simulation import identify_lockstep, run_lockstep, score



#: (name, the rig's hidden differences)
RIGS = [
    ("slow-servo-swapped-axes", {"servo.dead_time_s": 0.06, "servo.time_constant_s": 0.04,
                                 "sensor.axes": "y,-x", "servo.zero_offset_rad": [0.02, -0.015]}),
    ("play-noise-inverted", {"sensor.axes": "-y,x", "servo.zero_offset_rad": [-0.02, 0.02],
                             "servo.backlash_rad": 0.015, "sensor.noise_m": 0.0005}),
    ("uneven-servos", {"servo.time_constant_s": [0.015, 0.035], "servo.dead_time_s": 0.03,
                       "sensor.axes": "-x,-y", "servo.zero_offset_rad": [0.01, 0.0]}),
]


def _identify(cfg, over, seed=0):
    plant = cfg.replace(**over)
    loop, rig = identify_lockstep(cfg, plant, seed=seed)
    assert loop.phase == "done", loop.failure
    assert rig.fell_off_at is None
    return plant, loop, analyse(loop)


def _check_accuracy(cfg, plant, loop, res):
    changes = config_changes(cfg, res)
    ident = cfg.replace(**{k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()})
    assert ident.sensor.axes == plant.sensor.axes.replace(" ", "")
    true_lag = per_axis(plant.servo.time_constant_s)
    for k, fit in enumerate((res.x, res.y)):
        assert fit.lag_s == pytest.approx(true_lag[k], rel=0.25)
        assert fit.zero_offset_rad == pytest.approx(plant.servo.zero_offset_rad[k], abs=0.003)
    assert ident.servo.dead_time_s == pytest.approx(plant.servo.dead_time_s,
                                                     abs=0.010)
    assert res.rig_time_s < 60.0


@pytest.mark.parametrize("name,over", RIGS[:2], ids=[r[0] for r in RIGS[:2]])
def test_identify_finds_what_the_rig_hides(cfg, name, over):
    plant, loop, res = _identify(cfg, over)
    _check_accuracy(cfg, plant, loop, res)


def test_identify_measures_play_and_noise(cfg):
    plant, loop, res = _identify(cfg, RIGS[1][1])
    assert res.noise_m == pytest.approx(0.0005, rel=0.2)
    # the play is seen (the grid search is coarse: 4 mrad steps; the servo deadband adds)
    assert 0.004 <= 0.5 * (res.x.backlash_rad + res.y.backlash_rad) <= 0.02


_SWEEP = [pytest.param(name, over, seed, id=f"{name}-{seed}")
          for name, over in RIGS + [("reference", {})] for seed in (0, 1, 2)]


@pytest.mark.slow
@pytest.mark.parametrize("name,over,seed", _SWEEP)
def test_identify_accuracy_sweep(cfg, name, over, seed):
    plant, loop, res = _identify(cfg, over, seed)
    _check_accuracy(cfg, plant, loop, res)


def test_identify_then_balance_on_the_rig_it_measured(cfg, tmp_path):
    """Done when: identify a rig with hidden differences, write the config, and the daemon with
    that config meets the nominal step targets (settling <= 0.6 s, overshoot <= 3 %) there."""
    over = {"servo.dead_time_s": 0.012, "servo.time_constant_s": 0.03, "sensor.axes": "y,-x",
            "servo.zero_offset_rad": [0.015, -0.01]}
    plant, loop, res = _identify(cfg, over)
    out = tmp_path / "identified.yaml"
    lines = write_config(cfg.source, str(out), config_changes(cfg, res))
    assert any(line.startswith("sensor.axes: x,y -> y,-x") for line in lines)
    ident = load_config(out)
    unaware = score(cfg, "step", run_lockstep(cfg, "step", plant_cfg=plant))
    aware = score(ident, "step", run_lockstep(ident, "step", plant_cfg=plant))
    assert unaware["ball_lost"]
    assert not aware["ball_lost"]
    assert aware["settling_time_s"] <= 0.6 and aware["overshoot_pct"] <= 3.0


def test_write_keeps_comments_and_layout(cfg, tmp_path):
    out = tmp_path / "w.yaml"
    lines = write_config(cfg.source, str(out), {"servo.zero_offset_rad": [0.01, -0.002],
                                                "servo.dead_time_s": 0.0, "estimator.dead_time_s": None})
    text = out.read_text()
    assert lines == ["servo.zero_offset_rad: [0.0, 0.0] -> [0.01, -0.002]"]  # unchanged keys are not listed
    assert "# balancer configuration: the REFERENCE RIG." in text
    assert "zero_offset_rad: [0.01, -0.002]" in text
    assert load_config(out).servo.zero_offset_rad == (0.01, -0.002)
    original = open(cfg.source).read().splitlines()
    assert len(text.splitlines()) == len(original)


def test_cli_identify_against_a_simulated_rig(cfg, tmp_path, capsys):
    data = yaml.safe_load(open(cfg.source))
    data["sensor"]["axes"] = "-x,y"
    plant = tmp_path / "plant.yaml"
    plant.write_text(yaml.safe_dump(data))
    out = tmp_path / "out.yaml"
    png = tmp_path / "fit.png"
    assert cli.main(["identify", "--plant-config", str(plant), "--write", str(out), "--json",
                     "--plot", str(png)]) == 0
    cap = capsys.readouterr()
    assert png.read_bytes()[:4] == b"\x89PNG"
    doc = json.loads(cap.out)
    assert doc["changes"]["sensor.axes"] == "-x,y"
    assert "sensor.axes: x,y -> -x,y" in cap.err
    assert load_config(out).sensor.axes == "-x,y"


def test_no_ball_stops_with_one_line(cfg):
    loop = IdentifyLoop(cfg, IdentifySettings(wait_s=0.5))
    loop.link_up(0.0)
    for k in range(200):
        cmd, _ = loop.step(k * 0.005, None)
    assert loop.phase == "failed" and "no ball on the plate" in loop.failure
    with pytest.raises(RuntimeError, match="no ball"):
        analyse(loop)


def test_a_rig_beyond_the_gentle_loop_is_stopped_safely(cfg):
    # a plate 0.1 rad off level: the ball runs off during the tilt test or is caught too late
    plant = cfg.replace(**{"servo.zero_offset_rad": [0.1, 0.1], "servo.dead_time_s": 0.15})
    loop, rig = identify_lockstep(cfg, plant, max_s=20.0)
    assert loop.phase == "failed"
    assert loop.failure and "\n" not in loop.failure


def test_random_moves_stay_inside_their_span_and_alternate():
    tr = RandomMoves(20.0, 0.35, 0.02, seed=4)
    moving = [0, 0]
    for i in range(4000):
        x, y, vx, vy, ax, ay = tr.sample(i * 0.005)
        assert abs(x) <= 0.02 + 1e-9 and abs(y) <= 0.02 + 1e-9
        assert abs(ax) in (0.0, 0.35) and abs(ay) in (0.0, 0.35)
        assert not (ax and ay)                       # one axis at a time
        moving[0] += ax != 0
        moving[1] += ay != 0
    assert min(moving) > 500


def test_identify_over_a_pty_in_real_time(cfg, tmp_path):
    """The same experiment over a pty against `balancer simrig` (a shortened one: the full
    run is ~40 s): it finishes and finds the swapped axes and the offset."""
    import subprocess
    import sys

    from balancer_daemon.clock import MonotonicClock
    from balancer_daemon.link import Link
    from balancer_daemon.runner import Runner

    data = yaml.safe_load(open(cfg.source))
    data["sensor"]["axes"] = "y,x"
    data["servo"]["zero_offset_rad"] = [0.01, 0.0]
    plant = tmp_path / "plant.yaml"
    plant.write_text(yaml.safe_dump(data))
    clock = MonotonicClock()

    def run_once(link_path):
        child = subprocess.Popen([sys.executable, "-m", "balancer_daemon.cli", "simrig",
                                  "--config", str(plant), "--link", str(link_path),
                                  "--duration", "30"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            t0 = clock.now()
            while not link_path.exists():
                assert child.poll() is None and clock.now() - t0 < 15.0, "simrig did not start"
                clock.sleep_until(clock.now() + 0.01)
            link = Link.from_config(cfg.serial, str(link_path), clock=clock)
            loop = IdentifyLoop(cfg, IdentifySettings(balance_s=1.5, excite_s=4.0))
            Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz).run(20.0, lambda: loop.done)
            link.level_and_close()
        finally:
            child.terminate()
            child.wait(10)
        return loop

    # a host stall of tens of ms during the shortened tilt test (seen once in about ten full
    # runs on this shared VM) leaves the axes undecidable and identify refuses to guess (its
    # safe outcome: a clear message, the plate levelled); one such real-time run is retried
    loop = run_once(tmp_path / "rig")
    if loop.phase != "done" and "cannot tell the sensor axes" in str(loop.failure):
        loop = run_once(tmp_path / "rig2")
    assert loop.phase == "done", loop.failure
    res = analyse(loop)
    assert res.axes == "y,x"
    assert res.x.zero_offset_rad == pytest.approx(0.01, abs=0.004)
