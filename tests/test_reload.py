"""SIGHUP's config diff: hot keys applied to the controller, the rest named for a restart."""

from __future__ import annotations

import logging

from balancer_daemon.controller import Controller
from balancer_daemon.reload import HOT_KEYS, apply_reload, config_changes


def test_changes_are_listed_per_key(cfg):
    a = cfg
    b = a.replace(**{"controller.kp": 50.0, "serial.baudrate": 9600})
    assert config_changes(a, b) == [("controller.kp", a.controller.kp, 50.0),
                                    ("serial.baudrate", 115200, 9600)]
    assert config_changes(a, a) == []


def test_hot_keys_apply_and_cold_ones_keep_their_running_values(cfg, caplog):
    running = cfg
    c = Controller(running)
    c.set_angle_limit(0.22)                            # the firmware's limit stays in force
    new = running.replace(**{"controller.kd": 10.0, "controller.feedforward": False,
                             "limits.phi_max": 0.24, "limits.phidot_max": 4.0,
                             "sensor.pitch_m": 0.003})
    with caplog.at_level(logging.INFO, logger="t"):
        now = apply_reload(c, running, new, logging.getLogger("t"))
    assert c.gains[2] == 10.0 and c.feedforward is False
    assert c.phi_max == 0.22 and c.phidot_max == 4.0   # min(0.24, firmware 0.22)
    assert now.controller.kd == 10.0 and now.sensor.pitch_m == running.sensor.pitch_m
    warn = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warn) == 1 and "sensor.pitch_m" in warn[0].getMessage()
    c.set_angle_limit(None)
    assert c.phi_max == 0.24
    assert "limits.phi_max" in HOT_KEYS and "serial.url" not in HOT_KEYS


def test_unchanged_file_says_so(cfg, caplog):
    with caplog.at_level(logging.INFO, logger="t"):
        assert apply_reload(Controller(cfg), cfg, cfg, logging.getLogger("t")) is cfg
    assert "unchanged" in caplog.records[-1].getMessage()
