"""Config loading: the reference rig loads; every kind of bad input is one clear line, exit 2."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from balancer_daemon import cli
from balancer_daemon.config import (Config, ConfigError, default_config_path, load_config,
                                    parse_config)

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "config" / "balancer.yaml"


@pytest.fixture(scope="module")
def reference_data() -> dict:
    return yaml.safe_load(REFERENCE.read_text())


def test_reference_rig_loads_with_issue_values():
    cfg = load_config(REFERENCE)
    assert isinstance(cfg, Config)
    r, f, lim = cfg.rig, cfg.friction, cfg.limits
    assert (r.L, r.OS, r.r_p, r.r_ball) == (0.10, 0.01, 0.08, 0.01)
    assert (r.m_ball, r.m_platform, r.m_rack, r.m_pinion, r.g) == (0.033, 0.10, 0.01, 0.005, 9.81)
    assert (f.b, f.mu_r, f.rho, f.C_d, f.epsilon) == (0.005, 0.003, 1.2, 0.47, 0.001)
    assert (lim.phi_max, lim.phidot_max, lim.x_max) == (0.25, 5.0, 0.05)
    assert cfg.source == str(REFERENCE)


def test_every_key_in_the_file_carries_a_unit_comment():
    for lineno, line in enumerate(REFERENCE.read_text().splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#") or stripped.endswith(":") or ":" not in stripped:
            continue
        assert "#" in stripped, f"line {lineno} has no comment: {line!r}"


def test_optional_sections_default_when_absent(reference_data):
    data = {k: reference_data[k] for k in ("rig", "friction", "limits")}
    cfg = parse_config(data, "mini.yaml")
    assert cfg.servo.time_constant_s == 0.02
    assert cfg.sensor.pitch_m == 0.0025
    assert cfg.serial.url == "/dev/balancer"  # the udev rule's name


def test_g_defaults_to_9_81(reference_data):
    data = copy.deepcopy(reference_data)
    del data["rig"]["g"]
    assert parse_config(data).rig.g == 9.81


def test_integers_are_accepted_for_floats(reference_data):
    data = copy.deepcopy(reference_data)
    data["limits"]["phidot_max"] = 5
    cfg = parse_config(data)
    assert cfg.limits.phidot_max == 5.0 and isinstance(cfg.limits.phidot_max, float)


def _mutate(data: dict, path: str, value, delete: bool = False) -> dict:
    out = copy.deepcopy(data)
    *parents, last = path.split(".")
    node = out
    for p in parents:
        node = node[p]
    if delete:
        del node[last]
    else:
        node[last] = value
    return out


# (key path to change, new value or DELETE, expected key path in the message, expected words)
DELETE = object()
BAD_CASES = [
    ("rig.m_bal", 0.033, "rig.m_bal", "unknown key (a typo?); did you mean 'm_ball'"),
    ("rig.m_ball", DELETE, "rig.m_ball", "missing required key"),
    ("rig.m_ball", -0.033, "rig.m_ball", "must be > 0"),
    ("rig.m_ball", 0, "rig.m_ball", "must be > 0"),
    ("rig.m_ball", "heavy", "rig.m_ball", "must be a number"),
    ("rig.m_ball", True, "rig.m_ball", "must be a number"),
    ("rig.m_ball", [1, 2], "rig.m_ball", "must be a number"),
    ("rig.L", 0.0, "rig.L", "must be > 0"),
    ("rig.r_p", -0.08, "rig.r_p", "must be > 0"),
    ("rig.OS", 0.10, "rig.OS", "must be smaller than rig.L"),
    ("rig.OS", 0.2, "rig.OS", "must be smaller than rig.L"),
    ("rig.m_rack", -1.0, "rig.m_rack", "must be >= 0"),
    ("friction.b", -0.1, "friction.b", "must be >= 0"),
    ("friction.epsilon", 0.0, "friction.epsilon", "must be > 0"),
    ("friction.mu", 0.2, "friction.mu", "unknown key"),
    ("limits.phi_max", 0.0, "limits.phi_max", "must be > 0"),
    ("limits.phidot_max", -5.0, "limits.phidot_max", "must be > 0"),
    ("limits.x_max", 0.0, "limits.x_max", "must be > 0"),
    ("limits.x_max", 0.2, "limits.x_max", "plate edge"),
    ("limits.phi_max", float("nan"), "limits.phi_max", "must be finite"),
    ("limits", DELETE, "limits", "missing section"),
    ("limits", [1, 2], "limits", "must be a mapping"),
    ("rigg", {"L": 1}, "rigg", "unknown section (a typo?); did you mean 'rig'"),
    ("sensor.latency_scans", 1.5, "sensor.latency_scans", "whole number"),
    ("sensor.dropout_prob", 1.5, "sensor.dropout_prob", "must be <= 1"),
    ("controller.feedforward", "yes", "controller.feedforward", "true or false"),
    ("daemon.log_level", "loud", "daemon.log_level", "must be one of"),
    ("serial.url", 5, "serial.url", "must be a string"),
    ("serial.reconnect_max_s", 0.01, "serial.reconnect_max_s", "reconnect_min_s"),
    ("sim.plant_rate_hz", 500.0, "sim.plant_rate_hz", "whole multiple of controller.rate_hz"),
    ("sim.plant_rate_hz", 100.0, "sim.plant_rate_hz", "whole multiple of controller.rate_hz"),
    ("servo.time_constant_s", [0.02], "servo.time_constant_s", "a number or [x, y]"),
    ("servo.time_constant_s", [0.02, -0.01], "servo.time_constant_s[1]", "must be >= 0"),
    ("servo.time_constant_s", [0.02, "slow"], "servo.time_constant_s[1]", "must be a number"),
    ("servo.zero_offset_rad", [0.01, 0.5], "servo.zero_offset_rad[1]", "must be <= 0.2"),
    ("servo.dead_time_s", -0.01, "servo.dead_time_s", "must be >= 0"),
    ("servo.backlash_rad", 0.5, "servo.backlash_rad", "must be <= 0.1"),
    ("sensor.axes", "x,x", "sensor.axes", "x and y once each"),
    ("sensor.axes", "up,left", "sensor.axes", "is not like 'x,y'"),
    ("sensor.axes", 3, "sensor.axes", "must be a string"),
    ("sensor.outlier_prob", 2, "sensor.outlier_prob", "must be <= 1"),
    ("estimator.dead_time_s", 0.9, "estimator.dead_time_s", "must be <= 0.5"),
]


@pytest.mark.parametrize("path,value,key,words", BAD_CASES, ids=[c[0] + "=" + repr(c[1])[:12]
                                                                 for c in BAD_CASES])
def test_bad_values_name_the_key(reference_data, path, value, key, words):
    data = _mutate(reference_data, path, None, delete=True) if value is DELETE \
        else _mutate(reference_data, path, value)
    with pytest.raises(ConfigError) as info:
        parse_config(data, "bad.yaml")
    err = info.value
    assert err.key_path == key
    assert words in str(err)
    assert str(err).startswith(f"bad.yaml: {key}: ")
    assert "\n" not in str(err)


@pytest.mark.parametrize("path,value,key,words", BAD_CASES[:8] + BAD_CASES[10:12])
def test_cli_exits_2_with_one_line(tmp_path, reference_data, capsys, path, value, key, words):
    data = _mutate(reference_data, path, None, delete=True) if value is DELETE \
        else _mutate(reference_data, path, value)
    f = tmp_path / "rig.yaml"
    f.write_text(yaml.safe_dump(data))
    code = cli.main(["model", "--config", str(f)])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert str(f) in lines[0] and key in lines[0] and words in lines[0]


@pytest.mark.parametrize("text,words", [
    ("rig: [unclosed\n", "malformed YAML: line"),
    ("rig:\n  L: 0.1\n bad indent: 3\n", "malformed YAML"),
    ("- just\n- a list\n", "top level must be a mapping"),
    ("", "rig: missing section"),
    ("\tfoo: 1\n", "malformed YAML"),
    ("controller:\n  kp: 20\n  ki: 2\n  kp: 30\n",
     "line 4, column 3: key 'kp' is given twice (first on line 2)"),
])
def test_malformed_yaml_is_one_line(tmp_path, capsys, text, words):
    f = tmp_path / "broken.yaml"
    f.write_text(text)
    assert cli.main(["model", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and str(f) in err


def test_missing_file_and_directory(tmp_path, capsys):
    assert cli.main(["model", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli.main(["model", "--config", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_binary_garbage_file(tmp_path, capsys):
    f = tmp_path / "garbage.yaml"
    f.write_bytes(bytes(range(256)))
    assert cli.main(["model", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err


def test_default_path_prefers_env(monkeypatch, tmp_path):
    monkeypatch.setenv("BALANCER_CONFIG", str(tmp_path / "x.yaml"))
    assert default_config_path() == tmp_path / "x.yaml"
    monkeypatch.delenv("BALANCER_CONFIG")
    assert default_config_path().name == "balancer.yaml"


def test_replace_validates(reference_data):
    cfg = parse_config(reference_data)
    assert cfg.replace(**{"controller.kp": 55.0}).controller.kp == 55.0
    with pytest.raises(ConfigError, match="controller.kp: must be >= 0"):
        cfg.replace(**{"controller.kp": -1.0})


def test_no_traceback_from_the_installed_command(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("rig: {L: 0.1}\n")
    proc = subprocess.run([sys.executable, "-m", "balancer_daemon.cli", "model", "--config", str(f)],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "rig.OS: missing required key" in proc.stderr


def test_per_axis_keys_take_a_number_or_a_pair(reference_data):
    data = _mutate(reference_data, "servo.time_constant_s", [0.02, 0.035])
    data = _mutate(data, "servo.zero_offset_rad", 0.01)
    cfg = parse_config(data)
    assert cfg.servo.time_constant_s == (0.02, 0.035)
    assert cfg.servo.zero_offset_rad == (0.01, 0.01)
    assert parse_config(reference_data).servo.time_constant_s == 0.02      # a number stays one
    assert cfg.replace(**{"servo.zero_offset_rad": [0, -0.02]}).servo.zero_offset_rad == (0.0, -0.02)
    with pytest.raises(ConfigError, match=r"servo.zero_offset_rad\[0\]"):
        cfg.replace(**{"servo.zero_offset_rad": [0.9, 0.0]})


def test_the_estimator_dead_time_is_derived_from_what_each_part_declares(reference_data):
    from balancer_daemon.model import estimator_dead_time_s

    cfg = parse_config(reference_data)
    assert cfg.estimator.dead_time_s is None
    # sensor latency 1 scan at 200 Hz + half a 50 Hz PWM frame + no servo dead time
    assert estimator_dead_time_s(cfg) == pytest.approx(0.005 + 0.010)
    assert estimator_dead_time_s(cfg.replace(**{"servo.dead_time_s": 0.06})) == pytest.approx(0.075)
    assert estimator_dead_time_s(cfg.replace(**{"estimator.dead_time_s": 0.04})) == 0.04


@pytest.mark.parametrize("spec,mapping", [("x,y", ((0, 1.0), (1, 1.0))), ("-x,y", ((0, -1.0), (1, 1.0))),
                                          ("y,x", ((1, 1.0), (0, 1.0))), (" y , -x ", ((1, 1.0), (0, -1.0)))])
def test_sensor_axes_round_trip(spec, mapping):
    from balancer_daemon.model import (format_axes, parse_axes, plate_to_sensor,
                                       sensor_to_plate)

    assert parse_axes(spec) == mapping
    assert parse_axes(format_axes(mapping)) == mapping
    a, b = plate_to_sensor(mapping, 0.01, -0.02)
    assert sensor_to_plate(mapping, a, b) == (0.01, -0.02)


def test_override_validates_like_a_file_and_keeps_the_source(reference_data):
    from balancer_daemon.config import override

    cfg = parse_config(reference_data, "rig.yaml")
    new = override(cfg, {"controller.kp": 45, "limits.phi_max": 0.2})
    assert new.controller.kp == 45.0 and isinstance(new.controller.kp, float)
    assert new.limits.phi_max == 0.2 and new.source == "rig.yaml"
    assert cfg.controller.kp == reference_data["controller"]["kp"]      # the original stays
    for changes, words in (({"controller.kpp": 1}, "did you mean 'kp'"),
                           ({"control.kp": 1}, "unknown section"),
                           ({"controller.kp": True}, "must be a number"),
                           ({"controller.feedforward": "no"}, "must be true or false"),
                           ({"controller.kp": -1}, "must be >= 0"),
                           ({"limits.x_max": 0.2}, "must be <= rig.L/2")):
        with pytest.raises(ConfigError, match=words) as err:
            override(cfg, {"controller.kd": 10, **changes}, source="request")
        assert str(err.value).startswith("request: ")
