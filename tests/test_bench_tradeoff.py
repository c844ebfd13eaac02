"""The trade-off bench (benchmarks/bench_tradeoff.py): its knobs, its verdicts, its table,
and one tiny lock-step measurement (the full sweep is ``make tradeoff``)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from balancer_daemon.config import load_config
from balancer_daemon.model import estimator_dead_time_s

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("bench_tradeoff",
                                                  ROOT / "benchmarks" / "bench_tradeoff.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_tradeoff"] = mod   # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "config" / "balancer.yaml")


def _rig(step=0.35, over=1.0, hold=0.09, within=4, lost=0, hold_median=0.1):
    return {"step_s": step, "overshoot_pct": over, "hold_mm": hold, "step_median_s": step,
            "step_worst_s": step, "overshoot_worst_pct": over, "steps_within": within,
            "steps": 4, "nominal_within": within, "hold_median_mm": hold_median, "hold_max_mm": hold_median,
            "lost": lost, "runs": 8}


def _rows(bench, **robust):
    rows = {"the reference rig": _rig()}
    rows.update({n: _rig() for n in bench.ROBUST_ROWS})
    rows.update(robust)
    return rows


def test_speed_knob_scales_the_gains_like_the_bandwidth(bench, cfg):
    c = cfg.controller
    over = bench.KNOBS["speed"].overrides(cfg, 0.5)
    assert over["controller.kp"] == pytest.approx(c.kp * 0.25)
    assert over["controller.kd"] == pytest.approx(c.kd * 0.5)
    assert over["controller.ki"] == pytest.approx(c.ki * 0.125)
    assert bench.KNOBS["speed"].overrides(cfg, 1.0)["controller.kp"] == pytest.approx(c.kp)


def test_every_knob_starts_at_the_shipped_setting(bench, cfg):
    e = cfg.estimator
    assert bench.KNOBS["process"].values[0] == e.process_accel_std_m_s2
    assert bench.KNOBS["observer"].values[0] is e.dead_time_adapt
    h = bench.KNOBS["horizon"].overrides(cfg, 0.02)["estimator.dead_time_s"]
    assert h == pytest.approx(estimator_dead_time_s(cfg) + 0.02)
    assert bench.KNOBS["combined"].overrides(cfg, "shipped") == {}
    # the knob's settings are accepted by the config (declared keys, in bounds)
    for knob in bench.KNOBS.values():
        cfg.replace(**knob.overrides(cfg, knob.values[-1]))


def test_verdicts_follow_the_targets(bench):
    assert bench.nominal_met(_rig())
    assert not bench.nominal_met(_rig(hold=0.41))
    assert not bench.nominal_met(_rig(over=3.5))
    assert not bench.nominal_met(_rig(step=math.inf))
    assert not bench.nominal_met(_rig(lost=1))
    assert bench.robust_met(_rows(bench))
    assert not bench.robust_met(_rows(bench, **{"servo lag 2x": _rig(lost=1)}))
    assert not bench.robust_met(_rows(bench, **{"+60 ms dead time": _rig(within=3)}))
    assert not bench.robust_met(_rows(bench, **{"0.015 rad backlash": _rig(hold_median=1.2)}))


def test_table_has_a_line_per_value_and_says_never(bench):
    knob = bench.KNOBS["speed"]
    rows = _rows(bench, **{"+60 ms dead time": _rig(step=math.inf, within=0, lost=2)})
    text = bench.format_knob(knob, [(1.0, _rows(bench)), (0.8, rows)])
    lines = text.splitlines()
    assert len(lines) == 4
    assert all(line.count("|") == lines[0].count("|") for line in lines)
    assert lines[2].startswith("| x1 |") and lines[2].endswith("| yes | yes |")
    assert "never (0/4) / 0.10 mm / 2" in lines[3] and lines[3].endswith("| yes | no |")


def test_a_tiny_measurement_on_the_reference_rig(bench, cfg):
    m = bench.measure_rig(cfg, cfg, n_targets=1, n_releases=1)
    assert m["runs"] == 2 and m["lost"] == 0
    assert m["step_s"] <= bench.NOMINAL_STEP_S and m["hold_mm"] <= bench.NOMINAL_HOLD_MM
    # a loop at half the bandwidth holds the released ball worse (the planned step's
    # settling is the plan's, so it is the hold that shows the slower loop)
    slow = cfg.replace(**bench.KNOBS["speed"].overrides(cfg, 0.5))
    assert bench.measure_rig(slow, cfg, 1, 1)["hold_mm"] > 2.0 * m["hold_mm"]


def test_a_saved_run_replays_to_tables_and_a_plot(bench, tmp_path, capsys):
    import json
    saved = {"observer": [[False, _rows(bench)],
                          [True, _rows(bench, **{"servo lag 2x": _rig(lost=1)})]]}
    (tmp_path / "t.json").write_text(json.dumps(saved))
    png = tmp_path / "t.png"
    assert bench.main(["--from-json", str(tmp_path / "t.json"), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "| off |" in out and "| on |" in out
    assert "at once: observer off" in out          # the verdict names the point meeting both
    assert png.stat().st_size > 10_000
