"""The exact image a user flashes balances the ball: balancer-fw.elf under simavr in the rig.

Needs Debian's gcc-avr/avr-libc (the image) and simavr/libsimavr-dev (the simulator);
``make firmware-simavr`` installs them and runs this file.  Without them the tests skip.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from balancer_daemon.sim.firmware import FIRMWARE_BUILD
from balancer_daemon.sim.native_firmware import NATIVE_FIRMWARE_BUILD
from balancer_daemon.simulation import run_lockstep, run_realtime, score

needs_avr = pytest.mark.skipif(
    not (shutil.which("avr-gcc") and Path("/usr/include/simavr/sim_avr.h").exists()
         and (shutil.which("gcc") or shutil.which("cc"))),
    reason="needs gcc-avr + avr-libc and simavr + libsimavr-dev (make firmware-simavr installs them)")


def _answered_by_the_image(result) -> bool:
    """IDENTIFY of the AVR image: not the emulator's build, not the native core's."""
    ready = [str(e[1]) for e in result.events if str(e[1]).startswith("ready")]
    others = (f"0x{FIRMWARE_BUILD:08X}", f"0x{NATIVE_FIRMWARE_BUILD:08X}")
    return bool(ready) and not any(build in ready[0] for build in others)


@needs_avr
def test_lockstep_step_balances_with_the_avr_image(cfg):
    # On the ideal cable: with the wire emulated, the IDENTIFY's length (its firmware_build is
    # the git hash, COBS-encoded) shifts the whole timeline by a few byte times, and the
    # settling into the 1 mm band on 2.5 mm cells then depends on that phase (0.42-1.4 s over
    # five build ids, against 0.35-0.47 s on the ideal cable).
    cfg = cfg.replace(**{"sim.emulate_wire": False})
    result = run_lockstep(cfg, "step", firmware_kind="avr")
    m = score(cfg, "step", result)
    assert _answered_by_the_image(result)
    assert result.fell_off_at is None and not m["ball_lost"]
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.7
    assert m["overshoot_pct"] < 5.0 and m["steady_state_rms_mm"] < 0.5


@needs_avr
def test_the_image_levels_the_plate_when_the_host_goes_quiet(cfg):
    """The hardware timer's watchdog: after the host's last command, the servo pulses go back
    to level by themselves."""
    from balancer_daemon.sim.avr_firmware import AvrFirmware
    from balancer_daemon.sim.rig import SimulatedRig
    from firmware_protocol import Hello, Servo, encode

    rig = SimulatedRig(cfg)
    fw = AvrFirmware(cfg, rig, send=lambda b: None)
    fw.boot(0.0)
    fw.advance(0.05)
    fw.receive(encode(Hello()), 0.05)
    t = 0.05
    while t < 0.30:                      # commands at 200 Hz ...
        t += 0.005
        fw.advance(t)
        fw.receive(encode(Servo(0.1, -0.05)), t)
    fw.advance(0.30)
    assert rig.servo_x.target == pytest.approx(0.1, abs=0.002)
    fw.advance(0.60)                     # ... then silence: level within 100 ms + slew
    assert rig.servo_x.target == pytest.approx(0.0, abs=0.001)
    assert rig.servo_y.target == pytest.approx(0.0, abs=0.001)
    fw.close()


@needs_avr
@pytest.mark.slow
def test_realtime_over_the_pty_with_the_avr_image(cfg):
    """``balancer simrig --firmware avr``: the daemon over the pty, the image under simavr.

    Slow-marked: simavr runs the MCU only a few times faster than real time, which leaves a
    loaded 2-core CI machine too little headroom to keep the rig's real-time schedule."""
    result = run_realtime(cfg, "hold", duration_s=1.5, lead_s=0.5, firmware_kind="avr")
    m = score(cfg, "hold", result)
    assert _answered_by_the_image(result)
    assert result.fell_off_at is None and not m["ball_lost"]
    t, x, y = result.truth[-1]
    assert math.hypot(x, y) < 0.010


def test_the_rig_is_read_from_the_header_the_image_is_built_from(cfg):
    """No copy of rig_config.h in Python: a config that differs from the header is refused,
    whatever the header says."""
    from balancer_daemon.sim.avr_firmware import AvrFirmwareError, _check_rig, image_rig
    from balancer_daemon.sim.rig import SimulatedRig

    h = image_rig()
    rig = SimulatedRig(cfg)
    assert h["RIG_GRID_PITCH_UM"] == round(cfg.sensor.pitch_m * 1e6)
    assert (h["RIG_GRID_BEAMS_X"], h["RIG_GRID_BEAMS_Y"]) == (rig.grid.beams_x, rig.grid.beams_y)
    _check_rig(cfg, rig, h)                                  # the reference rig fits the image
    with pytest.raises(AvrFirmwareError, match="slew_max_urad_s = 5000000"):
        _check_rig(cfg.replace(**{"servo.slew_max_rad_s": 4.0}), rig, h)
    with pytest.raises(AvrFirmwareError, match="pitch_um = 2600"):
        _check_rig(cfg, rig, {**h, "RIG_GRID_PITCH_UM": 2600})


def test_the_servo_read_back_inverts_the_pulse_of_hw_c():
    """hw.c: counts = 2 centre + sign angle (2 us_per_rad) / 1e6, truncated; per axis."""
    from balancer_daemon.sim.avr_firmware import _servo_angle

    for centre, sign in ((1500, 1), (1480, -1)):
        for angle_urad in (0, 1000, -123_456, 300_000, -300_000):
            counts = 2 * centre + sign * int(angle_urad * (2 * 637) / 1e6)
            back = _servo_angle(counts, centre, sign, 637)
            assert back == pytest.approx(angle_urad / 1e6, abs=1 / (2 * 637))   # one count
