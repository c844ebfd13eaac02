"""Live tuning: validation of a whole change, and saving it back into the YAML file."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from balancer_daemon.config import load_config
from balancer_daemon.loop import ControlLoop
from balancer_daemon.tuning import RequestError, Tuning, YamlSaver, setpoint


@pytest.fixture
def copy(tmp_path, reference_config_path) -> Path:
    path = tmp_path / "balancer.yaml"
    shutil.copy(reference_config_path, path)
    return path


def test_prepare_validates_everything_before_applying(cfg):
    loop = ControlLoop(cfg)
    tuning = Tuning(cfg)
    with pytest.raises(RequestError, match="controller.ki: must be >= 0"):
        tuning.prepare({"kp": 45, "ki": -1}, loop, 0.0)
    with pytest.raises(RequestError, match="either setpoint or trajectory"):
        tuning.prepare({"setpoint": [0, 0], "trajectory": {"kind": "Hold"}}, loop, 0.0)
    with pytest.raises(RequestError, match="start_in_s"):
        tuning.prepare({"trajectory": {"kind": "Hold", "start_in_s": -1}}, loop, 0.0)
    kp0 = cfg.controller.kp
    assert tuning.values()["kp"] == kp0 and loop.controller.gains[0] == kp0
    apply = tuning.prepare({"kp": 45, "setpoint": [0.01, 0.0]}, loop, 2.0)
    assert loop.controller.gains[0] == kp0                   # nothing until applied
    assert apply() == {"t0": 2.0}
    assert loop.controller.gains[0] == 45.0 and tuning.cfg.controller.kp == 45.0
    assert setpoint(loop, 2.0) == [0.01, 0.0]
    assert loop.trajectory.shape_s > 0                          # a move, not a jump


def test_saver_adds_a_key_the_file_lacked_into_its_section(copy):
    text, n = re.subn(r"(?m)^  integral_zone_m: .*\n", "", copy.read_text())
    assert n == 1
    copy.write_text(text)
    saver = YamlSaver(copy)
    kp = load_config(copy).controller.kp
    out = saver.save({"controller.integral_zone_m": 0.004, "controller.kp": kp})
    assert out["changed"] == ["controller.integral_zone_m"]
    assert load_config(copy).controller.integral_zone_m == 0.004
    lines = copy.read_text().splitlines()
    assert len(lines) == len(text.splitlines()) + 1 and "# m/s^2  clamp" in copy.read_text()
    assert saver.save({"controller.integral_zone_m": 0.005})["changed"] == [
        "controller.integral_zone_m"]                            # present now: rewritten


def test_saver_refuses_a_changed_file_and_leaves_it(copy):
    saver = YamlSaver(copy)
    kp = load_config(copy).controller.kp
    copy.write_text(re.sub(r"(?m)^  kd: [0-9.]+ ", "  kd: 13.0 ", copy.read_text()))
    with pytest.raises(RequestError, match="changed on disk"):
        saver.save({"controller.kp": kp + 1})
    assert load_config(copy).controller.kp == kp and load_config(copy).controller.kd == 13.0


def test_saver_never_writes_a_file_that_would_not_load(copy):
    saver = YamlSaver(copy)
    before = copy.read_text()
    with pytest.raises(RequestError, match="would not load"):
        saver.save({"limits.x_max": 0.2})                        # beyond rig.L / 2
    assert copy.read_text() == before and not list(copy.parent.glob(".*tmp"))


def test_saver_says_what_to_do_when_the_directory_is_read_only(copy, monkeypatch):
    import errno
    import os

    saver = YamlSaver(copy)
    before = copy.read_text()

    def read_only(*_args):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "replace", read_only)     # what ProtectSystem=strict does
    with pytest.raises(RequestError, match="Read-only file system .*ReadWritePaths="):
        saver.save({"controller.kp": 41.0})
    assert copy.read_text() == before and not list(copy.parent.glob(".*tmp"))
