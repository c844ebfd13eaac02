"""The C firmware core (``firmware_protocol/c``) in place of the Python firmware emulator.

:class:`NativeFirmware` has the interface of :class:`~balancer_daemon.sim.firmware.FirmwareEmulator`
(``boot``, ``receive``, ``advance``, ``t``, the state attributes) but every protocol decision
is taken by the C code that an ATmega328P runs, loaded as a shared library through ctypes.
The Python side only supplies what the hardware layer would: the clock (whole microseconds
since boot), the beam states of each scan (from the simulated ball, through the grid's
geometry) and the servo angles (read back after every step and given to the simulated servos).

The library is built on first use with the host's C compiler into a per-user cache directory,
named after a hash of the sources, so a changed source is rebuilt and concurrent builds do
not collide (:func:`build_library`).  No compiler: :class:`NativeFirmwareError`, one line.

Differences from the emulator, by design of the hardware it stands for: the grid's simulated
noise (``sensor.noise_m``) cannot be expressed as beam states and is not applied; a dropped
scan (``sensor.dropout_prob``) is, as a lost scan.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable

import firmware_protocol
from firmware_protocol import ANGLE_RANGE_URAD, ResetCause

__all__ = ["NativeFirmware", "NativeFirmwareError", "build_library", "load_library",
           "make_firmware", "FIRMWARE_KINDS", "C_DIR", "NATIVE_FIRMWARE_BUILD"]

#: What ``--firmware`` accepts: the Python emulator, the C core, the AVR image under simavr.
FIRMWARE_KINDS = ("python", "native", "avr")

C_DIR = Path(firmware_protocol.__file__).resolve().parent / "c"
_SOURCES = ("bal_wire.c", "bal_fw.c")
_HEADERS = ("bal_wire.h", "bal_fw.h")
#: A transmit queue far larger than the AVR's: the Python side drains it after every call, and
#: the emulator it is compared with never drops a frame.
_TX_CAP = 8192
_CFLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", f"-DBAL_FW_TX_CAP={_TX_CAP}u")
#: Build number the native firmware reports (BOOT, IDENTIFY) unless told otherwise.
NATIVE_FIRMWARE_BUILD = 0x51D0_C001
_MAX_LATENCY_SCANS = 4   # BAL_FW_MAX_LATENCY_SCANS
_WRAP = 1 << 32
_M32 = _WRAP - 1


class NativeFirmwareError(RuntimeError):
    """The C core cannot be built or loaded (no compiler, a compile error, a bad config)."""


def _digest() -> str:
    h = hashlib.sha256(" ".join(_CFLAGS).encode())
    for name in _SOURCES + _HEADERS:
        try:
            h.update((C_DIR / name).read_bytes())
        except OSError:
            raise NativeFirmwareError(f"the firmware's C sources are not here ({C_DIR / name} is "
                                      "missing: an installed wheel does not carry them); run "
                                      "from a checkout of the project, or use --firmware "
                                      "python") from None
    return h.hexdigest()[:16]


def _cache_dir() -> Path:
    """Where built libraries are kept: ``$BALANCER_FW_LIB_DIR``, else a per-user directory in
    the temporary directory (checked by :func:`prepare_dir`: a shared ``/tmp`` must not let
    another user plant a library there that this one would load)."""
    env = os.environ.get("BALANCER_FW_LIB_DIR")
    return Path(env) if env else Path(tempfile.gettempdir()) / f"balancer-fw-{os.getuid()}"


def prepare_dir(out: Path, private: bool, error: type[Exception] = NativeFirmwareError) -> Path:
    """Create ``out`` (mode 0700) if needed; one-line ``error`` if it cannot be used.

    ``private``: the directory must also be this user's and writable by nobody else (the
    default cache, whose name anyone can guess).
    """
    try:
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = out.stat()
    except FileExistsError:
        raise error(f"cannot use {out} for the firmware build: it is not a directory") from None
    except OSError as exc:
        raise error(f"cannot use {out} for the firmware build: {exc.strerror or exc} "
                    "(set BALANCER_FW_LIB_DIR to a directory of yours)") from None
    if private and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        raise error(f"{out} belongs to another user or others can write to it: not loading "
                    "code from it (remove it, or set BALANCER_FW_LIB_DIR)")
    return out


def c_compiler() -> str | None:
    """The host's C compiler: ``$CC``, else ``gcc``, else ``cc`` (None if there is none)."""
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def compile_library(cc: str, args: list[str], lib: Path, what: str,
                    error: type[Exception] = NativeFirmwareError) -> Path:
    """Run ``cc args -o TMP`` and move TMP to ``lib`` atomically (a concurrent build of the same
    sources is harmless); a failure is one line of ``error`` naming ``what``."""
    tmp = lib.with_name(f"{lib.name}.{os.getpid()}.tmp")
    try:
        done = subprocess.run([cc, *args, "-o", str(tmp)], capture_output=True, text=True)
    except OSError as exc:
        raise error(f"cannot run the C compiler {cc}: {exc.strerror or exc}") from None
    if done.returncode != 0:
        tmp.unlink(missing_ok=True)
        first = (done.stderr.strip().splitlines() or ["(no message)"])[0]
        raise error(f"building {what} failed: {first}")
    try:
        os.replace(tmp, lib)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise error(f"cannot store {what} in {lib.parent}: {exc.strerror or exc}") from None
    return lib


def build_library(out_dir: str | Path | None = None) -> Path:
    """Compile the C core into a shared library (once per source version); return its path.

    Raises
    ------
    NativeFirmwareError
        No C compiler (``$CC``, ``gcc`` or ``cc``) on PATH, the compiler failed, or the
        library directory cannot be used.
    """
    out = prepare_dir(Path(out_dir) if out_dir is not None else _cache_dir(),
                      private=out_dir is None and "BALANCER_FW_LIB_DIR" not in os.environ)
    lib = out / f"libbalfw-{_digest()}.so"
    if lib.exists():
        return lib
    cc = c_compiler()
    if not cc:
        raise NativeFirmwareError("the native firmware needs a C compiler (gcc or cc) and none "
                                  "is on PATH: install gcc, or use --firmware python")
    args = [*_CFLAGS, "-I", str(C_DIR), *[str(C_DIR / s) for s in _SOURCES]]
    return compile_library(cc, args, lib, "the native firmware")


class _Config(ctypes.Structure):
    """Mirror of ``bal_fw_config_t`` (bal_fw.h); its size is checked against the library's."""

    _fields_ = [("firmware_build", ctypes.c_uint32), ("grid_pitch_um", ctypes.c_uint32),
                ("servo_angle_max_urad", ctypes.c_uint32),
                ("servo_slew_max_urad_s", ctypes.c_uint32), ("watchdog_us", ctypes.c_uint32),
                ("scan_period_us", ctypes.c_uint32), ("scan_rate_mhz", ctypes.c_uint32),
                ("pwm_period_us", ctypes.c_uint32),
                ("grid_beams_x", ctypes.c_uint16), ("grid_beams_y", ctypes.c_uint16),
                ("latency_scans", ctypes.c_uint8)]


class _State(ctypes.Structure):
    """Mirror of ``bal_fw_state_t`` (bal_fw.h)."""

    _fields_ = [("bad_frames_rx", ctypes.c_uint32), ("commands_rejected", ctypes.c_uint32),
                ("tx_dropped", ctypes.c_uint32), ("next_scan_us", ctypes.c_uint32),
                ("next_status_us", ctypes.c_uint32), ("target_urad", ctypes.c_int32 * 2),
                ("output_urad", ctypes.c_int32 * 2), ("seq", ctypes.c_uint16),
                ("session_open", ctypes.c_uint8), ("armed", ctypes.c_uint8),
                ("watchdog_tripped", ctypes.c_uint8), ("level_active", ctypes.c_uint8),
                ("servo_fault", ctypes.c_uint8), ("status_due", ctypes.c_uint8)]


_LIBS: dict[Path, ctypes.CDLL] = {}


def load_library(path: str | Path | None = None) -> ctypes.CDLL:
    """The C core as a ctypes library, with its signatures declared (cached per path)."""
    path = Path(path) if path is not None else build_library()
    if path in _LIBS:
        return _LIBS[path]
    lib = ctypes.CDLL(str(path))
    p, u8, u32, size = ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint32, ctypes.c_size_t
    for name, args, res in (
        ("bal_fw_sizeof", (), size), ("bal_fw_config_sizeof", (), size),
        ("bal_fw_state_sizeof", (), size),
        ("bal_fw_boot", (p, ctypes.POINTER(_Config), u32, u8), None),
        ("bal_fw_feed", (p, ctypes.c_char_p, size, u32), None),
        ("bal_fw_tick", (p, u32, ctypes.c_char_p), None),
        ("bal_fw_scan_due", (p, u32), ctypes.c_int),
        ("bal_fw_next_event_us", (p,), u32),
        ("bal_fw_tx_take", (p, ctypes.c_char_p, size), size),
        ("bal_fw_state", (p, ctypes.POINTER(_State)), None),
    ):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    if lib.bal_fw_config_sizeof() != ctypes.sizeof(_Config) or \
            lib.bal_fw_state_sizeof() != ctypes.sizeof(_State):
        raise NativeFirmwareError("the native firmware's structs do not match native_firmware.py")
    _LIBS[path] = lib
    return lib


def _us(t: float) -> int:
    """Seconds -> whole microseconds (the firmware clock)."""
    return round(t * 1e6)


def _micro(value: float) -> int:
    """An SI value in whole millionths: m -> um, rad -> urad, rad/s -> urad/s."""
    return round(value * 1e6)


def beam_bitmap(rig, nbytes: int) -> bytes:
    """The grid's beam states with the ball where it truly is: bit ``i`` is beam ``i``, the x
    beams from -x to +x first, then the y beams (the layout of ``bal_grid_measure``)."""
    bits = bytearray(nbytes)
    p, grid = rig.plant, rig.grid
    half = 0.5 * grid.plate_size
    if p.on_plate and -half <= p.x <= half and -half <= p.y <= half:
        # beam k of an axis (k = -k_max .. k_max) is bit offset + k + k_max
        for offset, beams, c in ((0, grid.beams_x, p.x), (grid.beams_x, grid.beams_y, p.y)):
            k_max = (beams - 1) // 2
            lo, hi = grid.shadowed(c)
            for k in range(lo, hi + 1):
                i = offset + k + k_max
                bits[i >> 3] |= 1 << (i & 7)
    return bytes(bits)


class NativeFirmware:
    """The C firmware core driving a :class:`~balancer_daemon.sim.rig.SimulatedRig`.

    Parameters
    ----------
    cfg : Config
        ``sensor`` (scan rate, latency, pitch) and ``servo`` (limits) are used.
    rig : SimulatedRig
        Or anything with its ``grid``, ``plant`` (``x``, ``y``, ``on_plate``), ``scan()``,
        ``advance_to(t)`` and ``command_servos(phi_x, phi_y)``.
    send : callable(bytes)
        Where frames go.
    firmware_build : int
        Reported in BOOT and IDENTIFY.
    library : path, optional
        A built library (default: :func:`build_library`).
    """

    def __init__(self, cfg, rig, send: Callable[[bytes], None],
                 firmware_build: int = NATIVE_FIRMWARE_BUILD, library=None):
        self.cfg = cfg
        self.rig = rig
        self.send = send
        self.lib = load_library(library)
        self._fw = ctypes.create_string_buffer(self.lib.bal_fw_sizeof())
        self._txbuf = ctypes.create_string_buffer(_TX_CAP)
        self.scan_period_us = round(1e6 / cfg.sensor.scan_rate_hz)
        self.scan_period_s = self.scan_period_us / 1e6
        latency = int(cfg.sensor.latency_scans)
        if not 0 <= latency <= _MAX_LATENCY_SCANS:
            raise NativeFirmwareError(f"sensor.latency_scans = {latency}: the native firmware "
                                      f"holds at most {_MAX_LATENCY_SCANS} scans")
        grid = rig.grid
        if grid.beams_x > 64 or grid.beams_y > 64:
            raise NativeFirmwareError(f"a {grid.beams_x} x {grid.beams_y} beam grid: the native "
                                      "firmware reads at most 64 beams per axis")
        self._config = _Config(
            firmware_build=firmware_build & 0xFFFF_FFFF,
            grid_pitch_um=_micro(cfg.sensor.pitch_m),
            servo_angle_max_urad=min(_micro(cfg.servo.angle_max_rad), ANGLE_RANGE_URAD),
            servo_slew_max_urad_s=_micro(cfg.servo.slew_max_rad_s),
            watchdog_us=100_000, scan_period_us=self.scan_period_us,
            scan_rate_mhz=round(cfg.sensor.scan_rate_hz * 1000),
            pwm_period_us=round(1e6 / cfg.servo.pwm_rate_hz),
            grid_beams_x=grid.beams_x, grid_beams_y=grid.beams_y, latency_scans=latency)
        self._nbytes = (2 * 64 + 7) // 8
        self.t = 0.0
        self.boot_time = 0.0
        self._boot_us = 0
        self._now_us = 0          # firmware clock (since boot, unwrapped) of the last call
        self._booted = False
        self._out_urad = (0, 0)
        self._state = _State()

    # ------------------------------------------------------------------ lifecycle
    def boot(self, t: float, cause: int = ResetCause.POWER_ON) -> None:
        """Reset: the C core levels, forgets everything, sends 0x00 and BOOT."""
        self.t = max(self.t, round(t * 1e6) / 1e6)
        self.boot_time = self.t
        self._boot_us = _us(self.t)
        self._now_us = 0
        self.lib.bal_fw_boot(self._fw, ctypes.byref(self._config), 0, cause)
        self._out_urad = (0, 0)
        self.rig.command_servos(0.0, 0.0)
        self._booted = True
        self._flush()

    # ------------------------------------------------------------------ host -> firmware
    def receive(self, data: bytes, t: float) -> None:
        """Bytes from the host arrived at time ``t`` (call :meth:`advance` to ``t`` first)."""
        if not data:
            return
        if not self._booted:
            self.boot(self.t)
        now = max(_us(t) - self._boot_us, 0)
        self._now_us = max(self._now_us, now)
        data = bytes(data)
        self.lib.bal_fw_feed(self._fw, data, len(data), now & _M32)
        self._after_step()

    # ------------------------------------------------------------------ time
    def advance(self, t: float) -> None:
        """Run the C core and the rig up to time ``t``: a tick at every scan and STATUS."""
        if not self._booted:
            self.boot(self.t)
        target = _us(t) - self._boot_us
        lib, fw = self.lib, self._fw
        while True:
            nxt = self._unwrap(lib.bal_fw_next_event_us(fw))
            te = min(nxt, target)
            if te < self._now_us:
                te = self._now_us          # never tick before the last call (time is given)
            t_abs = (self._boot_us + te) / 1e6
            self.rig.advance_to(max(self.rig.t, t_abs))
            self.t = max(self.t, t_abs)
            self._now_us = te
            beams = self._beams() if lib.bal_fw_scan_due(fw, te & _M32) else None
            lib.bal_fw_tick(fw, te & _M32, beams)
            self._after_step()
            if te >= target:
                break

    def _unwrap(self, t32: int) -> int:
        """A firmware clock value (u32) as microseconds since boot, next to the last call's."""
        d = (t32 - self._now_us) & _M32
        return self._now_us + (d - _WRAP if d >= 1 << 31 else d)

    @property
    def _next_scan_t(self) -> float:
        """Absolute time of the next scan, s (what the pty rig waits for)."""
        self.lib.bal_fw_state(self._fw, ctypes.byref(self._state))
        return (self._boot_us + self._unwrap(self._state.next_scan_us)) / 1e6

    # ------------------------------------------------------------------ the hardware layer
    def _beams(self) -> bytes | None:
        """The beam bitmap of a scan now, or None for a lost scan (the rig's dropouts)."""
        if self.rig.scan() is None:
            return None
        return beam_bitmap(self.rig, self._nbytes)

    def _after_step(self) -> None:
        st = self._state
        self.lib.bal_fw_state(self._fw, ctypes.byref(st))
        out = (st.output_urad[0], st.output_urad[1])
        if out != self._out_urad:
            self._out_urad = out
            self.rig.command_servos(out[0] / 1e6, out[1] / 1e6)
        self._flush()

    def _flush(self) -> None:
        n = self.lib.bal_fw_tx_take(self._fw, self._txbuf, _TX_CAP)
        if n:
            self.send(self._txbuf.raw[:n])

    # ------------------------------------------------------------------ state
    def _snapshot(self) -> _State:
        self.lib.bal_fw_state(self._fw, ctypes.byref(self._state))
        return self._state

    @property
    def session_open(self) -> bool:
        return bool(self._snapshot().session_open)

    @property
    def armed(self) -> bool:
        return bool(self._snapshot().armed)

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self._snapshot().watchdog_tripped)

    @property
    def level_active(self) -> bool:
        return bool(self._snapshot().level_active)

    @property
    def servo_fault(self) -> bool:
        return bool(self._snapshot().servo_fault)

    @property
    def bad_frames_rx(self) -> int:
        return self._snapshot().bad_frames_rx

    @property
    def commands_rejected(self) -> int:
        return self._snapshot().commands_rejected

    @property
    def tx_dropped(self) -> int:
        return self._snapshot().tx_dropped

    @property
    def seq(self) -> int:
        return self._snapshot().seq

    @property
    def output(self) -> list[float]:
        """Servo outputs, rad (slew-limited)."""
        st = self._snapshot()
        return [st.output_urad[0] / 1e6, st.output_urad[1] / 1e6]

    @property
    def target(self) -> list[float]:
        """The clamped command, rad."""
        st = self._snapshot()
        return [st.target_urad[0] / 1e6, st.target_urad[1] / 1e6]


def make_firmware(kind: str, cfg, rig, send: Callable[[bytes], None]):
    """``"python"``: the emulator; ``"native"``: the C core; ``"avr"``: the ATmega328P image
    under simavr.  The one place that chooses."""
    if kind == "native":
        return NativeFirmware(cfg, rig, send)
    if kind == "avr":
        from .avr_firmware import AvrFirmware
        return AvrFirmware(cfg, rig, send)
    if kind == "python":
        from .firmware import FirmwareEmulator
        return FirmwareEmulator(cfg, rig, send)
    raise ValueError(f"unknown firmware {kind!r}: expected one of {', '.join(FIRMWARE_KINDS)}")

