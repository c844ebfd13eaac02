"""The ATmega328P image itself in the simulated rig: ``balancer-fw.elf`` run by simavr.

:class:`AvrFirmware` has the interface of the firmware emulator (``boot``, ``receive``,
``advance``, ``t``); behind it the exact image a user flashes (``make firmware-avr``) runs
instruction by instruction in simavr (``firmware_protocol/arduino/simavr/avr_rig.c``, loaded
through ctypes): the host's bytes go into the MCU's UART, the simulated ball's beam states
come out of the emulated 74HC165 chain on PD4-PD6, and the servo angles are read from the
pulse widths in Timer1's compare registers (D9, D10) and given to the simulated servos.

What this needs, all Debian packages: ``gcc-avr`` and ``avr-libc`` (the image), ``simavr``
and ``libsimavr-dev`` (the simulator), ``gcc``.  Missing: :class:`AvrFirmwareError`, one line.
The image carries its rig (``rig_config.h``, read here from the header itself): a config
whose grid, scan rate, servo angle limit, slew or PWM rate disagrees with it is refused.  The image
reports every scan at once (``RIG_LATENCY_SCANS``), whatever ``sensor.latency_scans`` says.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Callable

import firmware_protocol
from firmware_protocol import ResetCause

from .native_firmware import (NativeFirmwareError, _cache_dir, beam_bitmap, c_compiler,
                              compile_library, prepare_dir)

__all__ = ["AvrFirmware", "AvrFirmwareError", "build_image", "build_bridge"]

_REPO = Path(firmware_protocol.__file__).resolve().parents[1]
_ARDUINO = Path(firmware_protocol.__file__).resolve().parent / "arduino"
_BRIDGE_SRC = _ARDUINO / "simavr" / "avr_rig.c"
#: Where ``make firmware-avr`` leaves the image.
IMAGE = _REPO / "build" / "firmware" / "avr" / "balancer-fw.elf"
#: How far the MCU runs between two looks at the plant and the servo registers, us.
STEP_US = 500
#: The header the image's rig and servo calibration are compiled from.
RIG_CONFIG_H = _ARDUINO / "rig_config.h"
_DEFINE = re.compile(r"^\s*#define\s+([A-Z_][A-Z0-9_]*)\s+\(?(-?\d+)[UL]*\)?", re.M)


def image_rig(header: Path = RIG_CONFIG_H) -> dict[str, int]:
    """The integer ``#define``s of ``rig_config.h`` (what the image was built with), read from
    the header itself so that the check below and the servo read-back cannot drift from it."""
    try:
        text = header.read_text()
    except OSError as exc:
        raise AvrFirmwareError(f"cannot read the AVR image's rig ({header}: "
                               f"{exc.strerror or exc}); run from a checkout of the project") from None
    return {name: int(value) for name, value in _DEFINE.findall(text)}


class AvrFirmwareError(NativeFirmwareError):
    """The AVR image or the simavr bridge cannot be built or run."""


def build_image() -> Path:
    """``make firmware-avr``'s image (built through make when it is missing or stale)."""
    if not shutil.which("avr-gcc"):
        raise AvrFirmwareError("the AVR image needs avr-gcc: apt-get install gcc-avr avr-libc "
                               "(or make firmware-avr)")
    done = subprocess.run(["make", "--no-print-directory", "-C", str(_REPO),
                           "build/firmware/avr/balancer-fw.hex"], capture_output=True, text=True)
    if done.returncode != 0 or not IMAGE.exists():
        lines = (done.stderr or done.stdout).strip().splitlines() or ["(no message)"]
        raise AvrFirmwareError(f"building the AVR image failed: {lines[-1]}")
    return IMAGE


def build_bridge(out_dir: str | Path | None = None) -> Path:
    """The simavr bridge as a shared library (rebuilt when its source changes)."""
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        raise AvrFirmwareError("running the AVR image needs simavr: apt-get install simavr "
                               "libsimavr-dev")
    cc = c_compiler()
    if not cc:
        raise AvrFirmwareError("building the simavr bridge needs a C compiler (gcc or cc)")
    out = prepare_dir(Path(out_dir) if out_dir is not None else _cache_dir(),
                      private=out_dir is None and "BALANCER_FW_LIB_DIR" not in os.environ,
                      error=AvrFirmwareError)
    stamp = f"{_BRIDGE_SRC.stat().st_mtime_ns:x}-{_BRIDGE_SRC.stat().st_size:x}"
    lib = out / f"libavrrig-{stamp}.so"
    if lib.exists():
        return lib
    args = ["-std=gnu99", "-O2", "-shared", "-fPIC", str(_BRIDGE_SRC), "-lsimavr"]
    return compile_library(cc, args, lib, "the simavr bridge", error=AvrFirmwareError)


def _load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    p, u64 = ctypes.c_void_p, ctypes.c_uint64
    lib.avr_rig_new.argtypes, lib.avr_rig_new.restype = (ctypes.c_char_p,), p
    lib.avr_rig_free.argtypes, lib.avr_rig_free.restype = (p,), None
    lib.avr_rig_set_beams.argtypes = (p, ctypes.c_char_p, ctypes.c_int)
    lib.avr_rig_uart_write.argtypes = (p, ctypes.c_char_p, ctypes.c_int)
    lib.avr_rig_uart_read.argtypes = (p, ctypes.c_char_p, ctypes.c_int)
    lib.avr_rig_run_until_us.argtypes, lib.avr_rig_run_until_us.restype = (p, u64), ctypes.c_int
    lib.avr_rig_servo_counts.argtypes = (p, ctypes.POINTER(ctypes.c_uint16),
                                         ctypes.POINTER(ctypes.c_uint16))
    return lib


def _check_rig(cfg, rig, image: dict[str, int]) -> None:
    """Refuse a config whose grid, scan rate, servo limit, slew or PWM rate the image does not
    have."""
    have = dict(beams=(rig.grid.beams_x, rig.grid.beams_y),
                pitch_um=round(cfg.sensor.pitch_m * 1e6),
                scan_period_us=round(1e6 / cfg.sensor.scan_rate_hz),
                angle_max_urad=round(cfg.servo.angle_max_rad * 1e6),
                slew_max_urad_s=round(cfg.servo.slew_max_rad_s * 1e6),
                pwm_period_us=round(1e6 / cfg.servo.pwm_rate_hz))
    built = dict(beams=(image["RIG_GRID_BEAMS_X"], image["RIG_GRID_BEAMS_Y"]),
                 pitch_um=image["RIG_GRID_PITCH_UM"], scan_period_us=image["RIG_SCAN_PERIOD_US"],
                 angle_max_urad=image["RIG_SERVO_ANGLE_MAX_URAD"],
                 slew_max_urad_s=image["RIG_SERVO_SLEW_MAX_URAD_S"],
                 pwm_period_us=image["RIG_PWM_PERIOD_US"])
    for key, value in built.items():
        if have[key] != value:
            raise AvrFirmwareError(f"the AVR image is built for {key} = {value}, the config says "
                                   f"{have[key]}: change {RIG_CONFIG_H.relative_to(_REPO)}")


def _servo_angle(counts: int, centre_us: int, sign: int, us_per_rad: int) -> float:
    """The angle (rad) a Timer1 compare value stands for: hw.c's pulse_counts inverted,
    ``counts = 2 (centre + sign angle us_per_rad)`` in 0.5 us counts."""
    return sign * (counts - 2 * centre_us) / (2 * us_per_rad)


class AvrFirmware:
    """The flashed image under simavr, driving a :class:`~balancer_daemon.sim.rig.SimulatedRig`.

    Parameters
    ----------
    cfg : Config
    rig : SimulatedRig
    send : callable(bytes)
        Where the MCU's UART output goes.
    """

    def __init__(self, cfg, rig, send: Callable[[bytes], None], image: Path | None = None,
                 bridge: Path | None = None):
        self._rig_h = image_rig()
        _check_rig(cfg, rig, self._rig_h)
        self.cfg = cfg
        self.rig = rig
        self.send = send
        self.image = Path(image) if image is not None else build_image()
        self.lib = _load(bridge if bridge is not None else build_bridge())
        self._avr = None
        self._buf = ctypes.create_string_buffer(65536)
        self._nbytes = 32
        self.t = 0.0
        self.boot_time = 0.0
        self._booted = False
        self._counts = (0, 0)

    def boot(self, t: float, cause: int = ResetCause.POWER_ON) -> None:
        """Power-on reset: a fresh MCU (the image reports its own reset cause)."""
        self.t = max(self.t, t)
        self.boot_time = self.t
        if self._avr is not None:
            self.lib.avr_rig_free(self._avr)
        self._avr = self.lib.avr_rig_new(str(self.image).encode())
        if not self._avr:
            raise AvrFirmwareError(f"simavr cannot load {self.image}")
        self._counts = (0, 0)
        self.rig.command_servos(0.0, 0.0)
        self._booted = True

    def close(self) -> None:
        if self._avr is not None:
            self.lib.avr_rig_free(self._avr)
            self._avr = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def receive(self, data: bytes, t: float) -> None:
        """Bytes from the host arrive at the MCU's UART (call :meth:`advance` to ``t`` first)."""
        if not self._booted:
            self.boot(self.t)
        if data:
            self.lib.avr_rig_uart_write(self._avr, bytes(data), len(data))

    @property
    def _next_scan_t(self) -> float:
        """When the pty rig should look again: the MCU runs in steps of STEP_US."""
        return self.t + STEP_US / 1e6

    def advance(self, t: float) -> None:
        """Run the MCU and the rig up to ``t``: the beams at the start of each step of the MCU,
        its servo pulses and UART bytes at the end."""
        if not self._booted:
            self.boot(self.t)
        end_us = round((t - self.boot_time) * 1e6)
        now_us = round((self.t - self.boot_time) * 1e6)
        lib, avr = self.lib, self._avr
        while now_us < end_us:
            step_end = min(end_us, now_us + STEP_US)
            lib.avr_rig_set_beams(avr, beam_bitmap(self.rig, self._nbytes), self._nbytes)
            state = lib.avr_rig_run_until_us(avr, step_end)
            if state:
                raise AvrFirmwareError(f"the AVR stopped (simavr cpu state {state})")
            now_us = step_end
            self.t = self.boot_time + now_us / 1e6
            self.rig.advance_to(max(self.rig.t, self.t))
            self._servos()
            self._flush()
        self.t = max(self.t, t)

    def _servos(self) -> None:
        x, y = ctypes.c_uint16(), ctypes.c_uint16()
        self.lib.avr_rig_servo_counts(self._avr, ctypes.byref(x), ctypes.byref(y))
        counts = (x.value, y.value)
        if counts != self._counts:
            self._counts = counts
            h = self._rig_h
            self.rig.command_servos(
                _servo_angle(counts[0], h["SERVO_X_CENTRE_US"], h["SERVO_X_SIGN"], h["SERVO_US_PER_RAD"]),
                _servo_angle(counts[1], h["SERVO_Y_CENTRE_US"], h["SERVO_Y_SIGN"], h["SERVO_US_PER_RAD"]))

    def _flush(self) -> None:
        n = self.lib.avr_rig_uart_read(self._avr, self._buf, len(self._buf))
        if n:
            self.send(self._buf.raw[:n])
