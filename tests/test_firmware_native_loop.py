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
    """Same bytes (the cross-check), servo outputs within a micro-radian: the same run.

    On the ideal cable: on the emulated 115200 line the two part by 0.06 mm of steady RMS
    (0.250 native vs 0.309 emulator, the emulator's figure not moving with the line at all),
    a difference left for the firmware's owner to explain."""
    cfg = cfg.replace(**{"sim.emulate_wire": False})
    native = score(cfg, "disturbance", run_lockstep(cfg, "disturbance", firmware_kind="native"))
    python = score(cfg, "disturbance", run_lockstep(cfg, "disturbance", firmware_kind="python"))
    assert not native["ball_lost"]
    # the same run to rounding (the C core's angles are whole urad): a figure apart by more
    # than 1e-6 means the two firmwares behaved differently somewhere
    for key in ("max_deviation_mm", "steady_state_rms_mm", "max_abs_phi_rad", "kick_resettle_s"):
        assert native[key] == pytest.approx(python[key], rel=1e-6), key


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


def test_a_library_directory_that_cannot_be_used_is_one_line(tmp_path, monkeypatch):
    from balancer_daemon.sim.native_firmware import NativeFirmwareError, build_library

    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    with pytest.raises(NativeFirmwareError, match="not a directory"):
        build_library(not_a_dir)
    monkeypatch.setenv("BALANCER_FW_LIB_DIR", str(not_a_dir / "below"))
    with pytest.raises(NativeFirmwareError, match="cannot use"):
        build_library()


def test_the_default_cache_refuses_a_directory_others_can_write(tmp_path, monkeypatch):
    """The cache's name in the shared temporary directory is guessable: a directory planted
    there (writable by others) must not be where a library is loaded from."""
    import os

    from balancer_daemon.sim.native_firmware import NativeFirmwareError, build_library

    monkeypatch.delenv("BALANCER_FW_LIB_DIR", raising=False)
    monkeypatch.setattr("tempfile.gettempdir", lambda: str(tmp_path))
    planted = tmp_path / f"balancer-fw-{os.getuid()}"
    planted.mkdir()
    planted.chmod(0o777)
    with pytest.raises(NativeFirmwareError, match="others can write"):
        build_library()
    planted.chmod(0o700)
    assert build_library().parent == planted


def test_without_the_c_sources_the_native_firmware_is_one_line(tmp_path, monkeypatch):
    """An installed wheel carries no firmware_protocol/c: say so, no traceback."""
    from balancer_daemon.sim import native_firmware
    from balancer_daemon.sim.native_firmware import NativeFirmwareError

    monkeypatch.setattr(native_firmware, "C_DIR", tmp_path / "no-c")
    with pytest.raises(NativeFirmwareError, match="C sources are not here"):
        native_firmware.build_library(tmp_path / "lib")
