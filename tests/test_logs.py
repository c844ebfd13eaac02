"""Logging: the journal's <N> priority and no timestamp under systemd, local time elsewhere."""

from __future__ import annotations

import logging
import re

import pytest

from balancer_daemon import cli
from balancer_daemon.logs import (JournalFormatter, apply_config_level, level_from_args,
                                  setup_logging, under_systemd)


@pytest.fixture(autouse=True)
def _not_under_systemd(monkeypatch):
    """These tests set the systemd environment themselves where they need it."""
    for name in ("INVOCATION_ID", "JOURNAL_STREAM", "NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        monkeypatch.delenv(name, raising=False)


def test_under_systemd_from_the_environment():
    assert under_systemd({"JOURNAL_STREAM": "8:123"})
    assert under_systemd({"INVOCATION_ID": "abc"})
    assert not under_systemd({})


def _record(level, msg):
    return logging.LogRecord("balancer.daemon", level, __file__, 1, msg, None, None)


def test_journal_lines_carry_the_syslog_priority_on_every_line():
    f = JournalFormatter("%(message)s")
    assert f.format(_record(logging.WARNING, "device lost")) == "<4>balancer.daemon: device lost"
    assert f.format(_record(logging.ERROR, "x")).startswith("<3>")
    assert f.format(_record(logging.INFO, "x")).startswith("<6>")
    assert f.format(_record(logging.DEBUG, "x")).startswith("<7>")
    assert f.format(_record(logging.INFO, "a\nb")) == "<6>balancer.daemon: a\n<6>b"


def test_terminal_lines_start_with_local_time(capsys):
    setup_logging(None, env={})
    logging.getLogger("balancer.test").info("hello")
    err = capsys.readouterr().err
    assert re.match(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d INFO balancer.test: hello$", err.strip())


def test_journal_handler_under_systemd(capsys):
    setup_logging(None, env={"INVOCATION_ID": "x"})
    logging.getLogger("balancer.test").warning("lost")
    assert capsys.readouterr().err == "<4>balancer.test: lost\n"
    setup_logging(None, env={})


def test_command_line_overrides_the_config_level():
    assert level_from_args() is None
    assert level_from_args(verbose=1) == logging.DEBUG
    assert level_from_args(quiet=1) == logging.WARNING
    assert level_from_args(quiet=2) == logging.ERROR
    assert level_from_args(verbose=1, log_level="error") == logging.ERROR
    logger = logging.getLogger("balancer")
    setup_logging(logging.WARNING, env={})
    apply_config_level("debug")
    assert logger.level == logging.WARNING            # -q wins over daemon.log_level
    setup_logging(None, env={})
    apply_config_level("debug")
    assert logger.level == logging.DEBUG
    setup_logging(None, env={})


def test_global_options_before_or_after_the_command(capsys, tmp_path):
    from pathlib import Path

    ref = str(Path(__file__).resolve().parents[1] / "config" / "balancer.yaml")
    assert cli.main(["--config", ref, "model"]) == 0
    assert f"(config: {ref}; --config)" in capsys.readouterr().out
    assert cli.main(["model", "--config", ref]) == 0
    assert f"(config: {ref}; --config)" in capsys.readouterr().out
    assert cli.main(["--config", str(tmp_path / "none.yaml"), "model"]) == 2
    assert "none.yaml: no such file" in capsys.readouterr().err
    assert cli.main(["-q", "--log-level", "debug", "model", "--config", ref]) == 0
    assert logging.getLogger("balancer").level == logging.DEBUG
    setup_logging(None, env={})


def test_a_usage_error_under_systemd_carries_the_error_priority(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("INVOCATION_ID", "x")
    assert cli.main(["model", "--config", str(tmp_path / "none.yaml")]) == 2
    assert capsys.readouterr().err.startswith("<3>balancer: config error: ")
    setup_logging(None, env={})
