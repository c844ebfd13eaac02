"""Shared fixtures: the reference config and a virtual clock.

``cfg`` is the reference rig's config (``config/balancer.yaml``), loaded once per session:
a Config is immutable (``cfg.replace(...)`` returns a new one), so sharing it is safe.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from balancer_daemon.clock import VirtualClock
from balancer_daemon.config import load_config

#: The reference rig's config file.
REFERENCE_CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


@pytest.fixture(scope="session")
def cfg():
    """The reference config (``config/balancer.yaml``)."""
    return load_config(REFERENCE_CONFIG)


@pytest.fixture(scope="session")
def reference_config_path():
    """The reference config's path, for tests of what reads the file itself (the loader, the CLI)."""
    return REFERENCE_CONFIG


@pytest.fixture
def clock():
    """A fresh :class:`VirtualClock` at t = 0: time moves only when the test says so."""
    return VirtualClock(0.0)
