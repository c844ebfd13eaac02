"""Firmware in the loop: the daemon balances the ball with the C firmware core in the rig.

The C core (``firmware_protocol/c``, the code an ATmega328P runs) takes the place of the
Python emulator: lock-step through the in-process cable, and in real time behind the pty of
``balancer simrig --firmware native``.  The plant supplies the beam states, the C core's servo
outputs drive the simulated servos.
"""

from __future__ import annotations

import math
import shutil

import pytest

from balancer_daemon import cli
from balancer_daemon.sim.native_firmware import NATIVE_FIRMWARE_BUILD, NativeFirmware, make_firmware
from balancer_daemon.sim.rig import SimulatedRig
from balancer_daemon.simulation import run_lockstep, run_realtime, score

pytestmark = pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")),
                                reason="no C compiler (gcc or cc): the C core cannot be built")

NATIVE_READY = f"firmware build 0x{NATIVE_FIRMWARE_BUILD:08X}"


def _answered_by_the_c_core(result) -> bool:
    return any("ready" in str(e[1]) and NATIVE_READY in str(e[1]) for e in result.events)


def test_make_firmware_builds_the_c_core_for_native(cfg):
    rig = SimulatedRig(cfg)
    assert isinstance(make_firmware("native", cfg, rig, send=lambda b: None), NativeFirmware)
    with pytest.raises(ValueError, match="unknown firmware"):
        make_firmware("verilog", cfg, rig, send=lambda b: None)


def test_lockstep_step_balances_with_the_c_core(cfg):
    result = run_lockstep(cfg, "step", firmware_kind="native")
    m = score(cfg, "step", result)
    assert _answered_by_the_c_core(result)
    assert result.fell_off_at is None and not m["ball_lost"]
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.6
    assert m["overshoot_pct"] < 5.0 and m["steady_state_rms_mm"] < 0.5


def test_c_core_and_emulator_balance_alike(cfg):
    """Same bytes (the cross-check), servo outputs within a micro-radian: the same run."""
    native = score(cfg, "disturbance", run_lockstep(cfg, "disturbance", firmware_kind="native"))
    python = score(cfg, "disturbance", run_lockstep(cfg, "disturbance", firmware_kind="python"))
    assert not native["ball_lost"]
    assert native["max_deviation_mm"] == pytest.approx(python["max_deviation_mm"], abs=0.05)
    assert native["steady_state_rms_mm"] == pytest.approx(python["steady_state_rms_mm"], abs=0.05)


def test_realtime_over_the_pty_with_the_c_core(cfg):
    """``balancer simrig --firmware native`` in a child process, the daemon over the pty."""
    result = run_realtime(cfg, "hold", duration_s=1.5, lead_s=0.5, firmware_kind="native")
    m = score(cfg, "hold", result)
    assert _answered_by_the_c_core(result)
    assert result.fell_off_at is None and not m["ball_lost"]
    t, x, y = result.truth[-1]
    assert math.hypot(x, y) < 0.010        # released 25 mm out, caught and brought in


def test_sim_command_takes_the_firmware_option(capsys):
    assert cli.main(["sim", "--scenario", "hold", "--duration", "0.5", "--firmware", "native"]) == 0
    assert "scenario hold" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["simrig", "--firmware", "fpga"])
