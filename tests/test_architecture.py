"""Import directions, checked on the source (AST), so a wrong dependency fails here first.

* ``model`` imports numpy and the standard library only;
* ``estimator`` and ``controller`` build on ``model`` (and nothing above them);
* the per-tick modules import no numpy at all (plain floats on the hot path);
* ``loop`` never imports ``serial`` or ``balancer_daemon.sim``;
* ``firmware_protocol`` imports nothing of ``balancer_daemon``;
* only ``clock`` reads time on the daemon's side (``sim/``, the hardware's stand-in, keeps
  its own);
* the link's parts stay below it: ``reconnect``, ``link_counters``, ``link_events`` are
  plain Python, ``handshake`` adds the protocol, ``link_port`` and ``link_connection``
  pyserial, ``link_tx`` (frames out) and ``link_session`` (the state machine) build on
  those; the scenario registry (``sim/scenarios``) is plain data;
* the control socket's parts (``control_clients``, ``_subscribe``, ``_recording``,
  ``_requests``) stay below the server: none imports ``control`` or the runner.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "balancer_daemon"
STDLIB = set(sys.stdlib_module_names) | {"__future__"}


def imports_of(path: Path) -> set[str]:
    """Absolute module names imported by a file (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    pkg_parts = path.relative_to(ROOT).with_suffix("").parts[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(pkg_parts[: len(pkg_parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
                out.add(mod)
                if not node.module:
                    out.update(f"{base}.{a.name}" for a in node.names)
            else:
                out.add(node.module or "")
    return out


def top(name: str) -> str:
    return name.split(".")[0]


def test_model_imports_numpy_and_stdlib_only():
    bad = {m for m in imports_of(PKG / "model.py") if top(m) not in STDLIB | {"numpy"}}
    assert not bad, bad


def module_imports(name: str) -> set[str]:
    """Imports of a module, or of every file of a package (``estimator`` is a package)."""
    if (PKG / name).is_dir():
        return set().union(*(imports_of(f) for f in sorted((PKG / name).glob("*.py"))))
    return imports_of(PKG / f"{name}.py")


#: The estimator package's modules (one concern each, see its ``__init__``).
ESTIMATOR_MODULES = {"ball", "sensor_clock", "servo_model", "kalman", "measurement", "track",
                     "predictor", "rolling", "timing", "plate_rate", "maneuver",
                     "process_model", "bias", "noise", "delay", "filters", "learners"}


def test_the_estimator_package_holds_its_modules():
    files = {f.stem for f in (PKG / "estimator").glob("*.py")} - {"__init__"}
    assert files == ESTIMATOR_MODULES


@pytest.mark.parametrize("name", ["estimator", "controller"])
def test_estimator_and_controller_build_on_the_model_only(name):
    mods = module_imports(name)
    assert "balancer_daemon.model" in mods
    ours = {m for m in mods if top(m) == "balancer_daemon"}
    allowed = {"balancer_daemon.model", "balancer_daemon.estimator"} | {
        f"balancer_daemon.estimator.{m}" for m in ESTIMATOR_MODULES}
    assert ours <= allowed, ours - allowed
    third = {m for m in mods if top(m) not in STDLIB | {"balancer_daemon"}}
    assert not third, third


@pytest.mark.parametrize("name", ["estimator", "controller", "trajectories", "supervisor",
                                  "loop", "reference", "clock", "runner", "link", "link_port", "link_counters",
                                  "reconnect", "link_connection", "link_events", "handshake",
                                  "link_tx", "link_session"])
def test_no_numpy_on_the_per_tick_path(name):
    mods = module_imports(name)
    assert not {m for m in mods if top(m) in ("numpy", "scipy", "filterpy", "control")}


def test_loop_never_imports_serial_or_the_simulator():
    mods = imports_of(PKG / "loop.py")
    assert not {m for m in mods if top(m) == "serial" or m.startswith("balancer_daemon.sim")}
    assert not {m for m in mods if m in ("balancer_daemon.design", "balancer_daemon.runner")}


def test_firmware_protocol_imports_nothing_of_balancer_daemon():
    files = sorted((ROOT / "firmware_protocol").rglob("*.py"))
    if not files:
        pytest.skip("firmware_protocol not present")
    for f in files:
        bad = {m for m in imports_of(f) if top(m) == "balancer_daemon"}
        assert not bad, (f.name, bad)


def test_the_checker_sees_relative_imports():
    mods = imports_of(PKG / "loop.py")
    assert {"balancer_daemon.estimator", "balancer_daemon.controller", "firmware_protocol"} <= mods


SIM_MAY_IMPORT = {"balancer_daemon.model", "balancer_daemon.sim", "balancer_daemon.errors",
                  "firmware_protocol"}


@pytest.mark.parametrize("path", sorted((PKG / "sim").glob("*.py")), ids=lambda p: p.name)
def test_the_simulator_depends_on_the_model_and_the_protocol_only(path):
    """The simulated rig must not know the controller side: it is the hardware."""
    ours = {m for m in imports_of(path) if top(m) in ("balancer_daemon", "firmware_protocol")}
    bad = {m for m in ours if not any(m == a or m.startswith(a + ".") for a in SIM_MAY_IMPORT)}
    assert not bad, bad


@pytest.mark.parametrize("path", sorted(PKG.glob("*.py")), ids=lambda p: p.name)
def test_only_the_clock_reads_time(path):
    if path.name == "clock.py":
        return
    assert "time" not in imports_of(path), f"{path.name} reads time: take a clock instead"


@pytest.mark.parametrize("name,allowed", [
    ("reconnect", set()),
    ("link_counters", set()),
    ("link_port", {"serial", "balancer_daemon.link_counters"}),
    ("link_events", set()),
    ("handshake", {"firmware_protocol"}),
    ("link_connection", {"serial", "balancer_daemon.link_counters", "balancer_daemon.link_events",
                         "balancer_daemon.link_port", "balancer_daemon.reconnect"}),
    ("link_tx", {"firmware_protocol", "balancer_daemon.link_connection",
                 "balancer_daemon.link_counters", "balancer_daemon.link_port"}),
    ("link_session", {"firmware_protocol", "balancer_daemon.handshake",
                      "balancer_daemon.link_connection", "balancer_daemon.link_counters",
                      "balancer_daemon.link_events", "balancer_daemon.link_tx",
                      "balancer_daemon.reconnect"}),
    ("sim/scenarios", set()),
    ("reference", {"balancer_daemon.model", "balancer_daemon.trajectories"}),
    ("control_clients", set()),
    ("control_recording", {"balancer_daemon.tuning", "balancer_daemon.loop",
                           "balancer_daemon.telemetry"}),
    ("control_subscribe", {"balancer_daemon.control_clients", "balancer_daemon.control_recording",
                           "balancer_daemon.tuning"}),
    ("control_requests", {"balancer_daemon.control_clients", "balancer_daemon.control_subscribe",
                          "balancer_daemon.tuning"}),
])
def test_the_small_parts_stay_small(name, allowed):
    mods = {m for m in imports_of(PKG / f"{name}.py") if top(m) not in STDLIB}
    assert mods <= allowed, mods - allowed
