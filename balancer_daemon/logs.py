"""Log set-up for every command: the journal's format under systemd, local time elsewhere.

Under systemd (``$JOURNAL_STREAM`` or ``$INVOCATION_ID`` set) each line starts with the
syslog priority ``<N>`` that journald reads (so ``journalctl -p warning`` finds a lost
device) and carries no timestamp (journald adds its own).  In a terminal each line starts
with the local time.  The level comes from ``daemon.log_level`` unless ``-v``, ``-q`` or
``--log-level`` say otherwise.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Mapping

__all__ = ["LOG_LEVELS", "under_systemd", "JournalFormatter", "setup_logging", "apply_config_level",
           "level_from_args"]

LOG_LEVELS = ("debug", "info", "warning", "error")
#: Python level -> syslog priority (sd-daemon.h: SD_DEBUG 7 ... SD_CRIT 2).
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
             logging.CRITICAL: 2}
_ROOT = "balancer"
_state: dict[str, int | None] = {"override": None}


def under_systemd(env: Mapping[str, str] | None = None) -> bool:
    """Whether stderr goes to the journal (systemd sets these for a service)."""
    env = os.environ if env is None else env
    return bool(env.get("JOURNAL_STREAM") or env.get("INVOCATION_ID"))


def _priority(levelno: int) -> int:
    for level in sorted(_PRIORITY, reverse=True):
        if levelno >= level:
            return _PRIORITY[level]
    return 7


class JournalFormatter(logging.Formatter):
    """``<N>name: message``, every line of a multi-line message prefixed."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{_priority(record.levelno)}>"
        text = f"{record.name}: {super().format(record)}"
        return "\n".join(prefix + line for line in text.splitlines() or [""])


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it)."""

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass  # always the current sys.stderr


def level_from_args(verbose: int = 0, quiet: int = 0, log_level: str | None = None) -> int | None:
    """The level the command line asks for, or None (then the config decides)."""
    if log_level:
        return getattr(logging, log_level.upper())
    if verbose:
        return logging.DEBUG
    if quiet:
        return logging.WARNING if quiet == 1 else logging.ERROR
    return None


def setup_logging(override: int | None = None, env: Mapping[str, str] | None = None) -> logging.Logger:
    """Configure the ``balancer`` loggers once per command (idempotent).

    ``override`` (from :func:`level_from_args`) wins over what :func:`apply_config_level`
    sets later; until then the level is INFO.
    """
    logger = logging.getLogger(_ROOT)
    for h in list(logger.handlers):
        if isinstance(h, _StderrHandler):
            logger.removeHandler(h)
    handler = _StderrHandler()
    if under_systemd(env):
        handler.setFormatter(JournalFormatter("%(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s",
                                               datefmt="%Y-%m-%d %H:%M:%S"))
    logger.addHandler(handler)
    _state["override"] = override
    logger.setLevel(override if override is not None else logging.INFO)
    return logger


def apply_config_level(name: str) -> None:
    """``daemon.log_level`` from the config, unless the command line overrode it."""
    if _state["override"] is None:
        logging.getLogger(_ROOT).setLevel(getattr(logging, name.upper()))
