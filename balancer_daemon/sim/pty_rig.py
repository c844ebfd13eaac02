"""The simulated rig behind a pseudo-terminal, in real time (``balancer simrig``).

The daemon cannot tell it from hardware: it opens the pty's path (or the ``--link``
symlink) as a serial port and speaks PROTOCOL.md to the firmware emulator.  The rig runs
from CLOCK_MONOTONIC, advancing the emulator to "now" whenever bytes arrive or its next
event (an IR scan) is due.
"""

from __future__ import annotations

import os
import select
import signal
import sys
import time
import tty
from pathlib import Path

from .native_firmware import make_firmware
from .rig import SimulatedRig

__all__ = ["PtyRig", "open_raw_pty", "run_simrig_command"]


def open_raw_pty() -> tuple[int, int, str]:
    """(master fd, slave fd, slave path), both ends raw: a cooked pty mangles binary frames
    (it would turn 0x0D into 0x0A, eat 0x03 as ^C, echo everything back)."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class PtyRig:
    """Firmware emulator + simulated rig on a pty master, driven by the real clock.

    Parameters
    ----------
    cfg : Config
    scenario : World
        Initial ball state and kicks (times relative to ``epoch``).
    epoch : float
        CLOCK_MONOTONIC time of scenario t = 0 (the firmware boots then).
    firmware : str
        ``"python"`` (the emulator) or ``"native"`` (the C firmware core through ctypes).
    """

    def __init__(self, cfg, scenario, epoch: float, seed: int | None = None,
                 firmware: str = "python"):
        self.cfg = cfg
        self.scenario = scenario
        self.epoch = epoch
        self.master, self.slave, self.path = open_raw_pty()
        self.rig = SimulatedRig(cfg, *scenario.initial, seed=seed)
        self.firmware = make_firmware(firmware, cfg, self.rig, send=self._write)
        self.truth: list[tuple[float, float, float]] = []
        self._kicks = list(scenario.kicks)
        self._out = bytearray()
        self.stop = False

    def _write(self, data: bytes) -> None:
        self._out += data

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.master, self._out)
            except BlockingIOError:
                return  # the host is not reading: keep the bytes (a real UART would drop)
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``stop`` is set or ``duration_s`` (from epoch) passes."""
        now = time.monotonic()
        if self.epoch > now:
            time.sleep(self.epoch - now)
        self.firmware.boot(0.0)
        self._flush()
        period = 1.0 / self.cfg.sensor.scan_rate_hz
        next_truth = 0.0
        while not self.stop:
            t = time.monotonic() - self.epoch
            if duration_s is not None and t >= duration_s:
                break
            while self._kicks and self._kicks[0][0] <= t:
                tk, dvx, dvy = self._kicks.pop(0)
                self.firmware.advance(max(self.firmware.t, tk))
                self.rig.kick(dvx, dvy)
            self.firmware.advance(t)
            if t >= next_truth:
                tx = self.rig.truth
                self.truth.append((t, tx[0], tx[1]))
                next_truth = t + 0.001
            self._flush()
            wait = max(0.0, min(self.firmware._next_scan_t, next_truth) - (time.monotonic() - self.epoch))
            try:
                ready, _, _ = select.select([self.master], [], [], min(wait, period))
            except (InterruptedError, OSError):
                ready = []
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:
                    data = b""  # no reader attached yet (EIO): nothing came
                if data:
                    t = time.monotonic() - self.epoch
                    self.firmware.advance(t)
                    self.firmware.receive(data, t)
                    self._flush()

    def write_truth(self, path: str | Path) -> None:
        fell = self.rig.fell_off_at
        with open(path, "w") as fh:
            fh.write("t_s,x_m,y_m,fell_off_at_s\n")
            for i, (t, x, y) in enumerate(self.truth):
                tag = "" if (fell is None or i) else repr(fell + self.epoch)
                fh.write(f"{t + self.epoch!r},{x!r},{y!r},{tag}\n")
            if fell is not None and not self.truth:
                fh.write(f"{self.epoch!r},nan,nan,{fell + self.epoch!r}\n")

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def run_simrig_command(cfg, args) -> int:
    """``balancer simrig``: print the pty path, optionally symlink it, serve until stopped."""
    from ..errors import UsageError
    from .scenarios import get_scenario

    epoch = getattr(args, "epoch", None)
    epoch = time.monotonic() if epoch is None else float(epoch)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    from .native_firmware import NativeFirmwareError
    try:
        rig = PtyRig(cfg, get_scenario(args.scenario).world, epoch, seed=args.seed,
                     firmware=getattr(args, "firmware", "python"))
    except NativeFirmwareError as exc:
        raise UsageError(str(exc)) from None
    link = Path(args.link) if args.link else None

    def _stop(_signo, _frame):
        rig.stop = True

    # before the link exists: a SIGTERM the moment it appears still removes it at exit
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        if link is not None:
            tmp = link.with_name(link.name + ".tmp")
            try:
                if tmp.is_symlink() or tmp.exists():
                    tmp.unlink()
                tmp.symlink_to(rig.path)
                os.replace(tmp, link)
            except OSError as exc:
                raise UsageError(f"cannot create --link {link}: {exc.strerror or exc}") from None
        print(f"simulated rig on {rig.path}" + (f" (linked as {link})" if link else ""), flush=True)
        print("connect with: balancer run --port " + str(link or rig.path), flush=True)
        rig.run(args.duration)
    finally:
        if args.truth:
            rig.write_truth(args.truth)
        if link is not None and link.is_symlink() and os.readlink(link) == rig.path:
            try:  # only our own link: the command line refused to replace anything else
                link.unlink()
            except OSError:
                pass
        rig.close()
    fell = rig.rig.fell_off_at
    if fell is not None:
        print(f"the ball fell off the plate at t = {fell:.3f} s", file=sys.stderr)
    return 0
