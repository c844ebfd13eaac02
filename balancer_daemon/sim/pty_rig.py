"""The simulated rig behind a pseudo-terminal, in real time (``balancer simrig``).

The daemon cannot tell it from hardware: it opens the pty's path (or the ``--link``
symlink) as a serial port and speaks PROTOCOL.md to the firmware emulator.  The rig runs
from CLOCK_MONOTONIC, advancing the emulator to "now" whenever bytes arrive or its next
event (an IR scan) is due.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import sys
import time
import tty
from dataclasses import asdict
from pathlib import Path

from ..errors import UsageError
from .faults import FaultInjector, parse_faults
from .native_firmware import make_firmware
from .rig import SimulatedRig
from .timeline import advance_below_host
from .wire import LatencyMeter, Wire, WireQueue, command_transit_s

__all__ = ["PtyRig", "open_raw_pty", "run_simrig_command", "TRUTH_STEP_S"]

#: The truth log's step (s): samples on a grid of it from the epoch.
TRUTH_STEP_S = 0.001
#: Bytes due within this of their sending are written at once (the wire rounds arrivals up
#: to whole microseconds).
_ON_TIME_S = 1e-6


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
        The rig's config; ``sim.emulate_wire`` delivers bytes at ``serial.baudrate`` in
        both directions, ``sim.usb_latency_s`` adds an adapter's latency.
    scenario : World
        Initial ball state and kicks (times relative to ``epoch``).
    epoch : float
        CLOCK_MONOTONIC time of scenario t = 0 (the firmware boots then).
    seed : int, optional
    faults : FaultPlan, optional
        Frame and physics faults; a disconnect closes the pty (and removes ``link``) for
        its duration, then opens a fresh one (and points ``link`` at it).
    link : path, optional
        A symlink kept pointing at the current pty.
    record_truth : bool
        Keep the true ball position every millisecond (for :meth:`write_truth`); off for
        long runs that only need :meth:`stats`.
    firmware : str
        ``"python"`` (the emulator), ``"native"`` (the C firmware core through ctypes) or
        ``"avr"``; the latency meter is the emulator's (the others report none).
    """

    def __init__(self, cfg, scenario, epoch: float, seed: int | None = None, faults=None,
                 link: str | Path | None = None, record_truth: bool = True,
                 firmware: str = "python"):
        self.cfg = cfg
        self.scenario = scenario
        self.epoch = epoch
        self.link = Path(link) if link is not None else None
        self.master, self.slave, self.path = open_raw_pty()
        self._point_link()
        seed = cfg.sim.seed if seed is None else int(seed)
        self.rig = SimulatedRig(cfg, *scenario.initial, seed=seed)
        self.firmware = make_firmware(firmware, cfg, self.rig, send=self._write)
        if getattr(self.firmware, "latency", None) is None:
            self.firmware.latency = LatencyMeter()      # fed by nobody: no figures
        self.injector = None
        if faults is not None and not faults.empty:
            self.injector = FaultInjector(faults, seed=seed + 1, on_disconnect=self._disconnect)
        extra = self.injector.extra_latency_s if self.injector is not None else None
        baud = cfg.serial.baudrate if cfg.sim.emulate_wire else None
        self.to_host = WireQueue(Wire(baud, cfg.sim.usb_latency_s, extra))
        self.to_device = WireQueue(Wire(baud, cfg.sim.usb_latency_s, extra))
        self.firmware.latency.command_transit_s = command_transit_s(self.to_device.wire)
        self.truth: list[tuple[float, float, float]] = []
        self.record_truth = bool(record_truth)
        self._kicks = list(scenario.kicks)
        self._out = bytearray()
        self._host_partial = bytearray()
        self.unplugged = False
        self.stop = False
        #: How late the rig process woke from its waits (the host starving the simulated
        #: firmware, which a real microcontroller would not be): largest, and how many > 20 ms.
        self.late_max_s = 0.0
        self.stalls_over_20ms = 0

    # ------------------------------------------------------------------ the pty
    def _point_link(self) -> None:
        link = self.link
        if link is None:
            return
        tmp = link.with_name(link.name + ".tmp")
        try:
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            tmp.symlink_to(self.path)
            os.replace(tmp, link)
        except OSError as exc:
            raise UsageError(f"cannot create --link {link}: {exc.strerror or exc}") from None

    def _disconnect(self, gone: bool) -> None:
        """The device vanishes (pty closed, link removed) or comes back (a new pty)."""
        if gone:
            self.unplugged = True
            self._close_fds()
            self._unlink()
            self._out.clear()
            self.to_host.clear()
            self.to_device.clear()
        else:
            self.master, self.slave, self.path = open_raw_pty()
            self._point_link()
            self.unplugged = False

    def _write(self, data: bytes) -> None:
        """The firmware sends ``data``: on the wire (maybe faulted) now.  A rig process that
        woke late for a scan sends late, as its clock says: the latency meter counts from
        then, so the rig's own scheduling is not charged to the host.

        Bytes the line delivers at once (no wire emulation) go to the pty here, in the
        middle of the firmware's step, as a UART starts sending at once: held until the
        rig's step ends they would wait for the rest of it (the physics, the truth log)
        while the meter's clock runs, charging the rig's work to the host."""
        if self.unplugged:
            self.firmware.latency.lost()
            return
        t = max(self.firmware.t, self._now())
        meter = self.firmware.latency
        meter.sent_at(t)
        if self.injector is not None:
            data = self.injector.frame(data, "to_host")
        arrival = self.to_host.put(t, data)
        if arrival is None:
            meter.lost()
            return
        meter.delivered_at(arrival)
        if arrival <= t + _ON_TIME_S:
            self._flush(arrival)

    def _flush(self, t: float) -> None:
        if self.unplugged:
            return
        self._out += self.to_host.take(t)
        while self._out:
            try:
                n = os.write(self.master, self._out)
            except BlockingIOError:
                return  # the host is not reading: keep the bytes (a real UART would drop)
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    # ------------------------------------------------------------------ the loop
    def _now(self) -> float:
        return time.monotonic() - self.epoch

    def _due(self) -> float:
        """The next moment something happens below the host (s, scenario time)."""
        inj = self.injector
        fw = self.firmware
        fw_next = getattr(fw, "next_event_s", None)
        return min(fw._next_scan_t if fw_next is None else fw_next, self.to_host.next_arrival_s,
                   self.to_device.next_arrival_s,
                   self._kicks[0][0] if self._kicks else math.inf,
                   inj.next_event_s if inj is not None else math.inf)

    def _advance(self, t: float) -> None:
        """Kicks, faults and the host's bytes in time order, then the firmware to ``t``."""
        fw, rx = self.firmware, self.to_device
        advance_below_host(t, fw, self.rig, self._kicks, self.injector,
                           lambda: rx.next_arrival_s, rx.take_timed,
                           lambda data, arrival: fw.receive(data, max(fw.t, arrival)))

    def _read_host(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # no reader attached yet (EIO): nothing came
        if not data:
            return
        t = self._now()
        if self.injector is not None:
            data = self._faulted_host_bytes(data)
        if data:
            self.to_device.put(t, data)

    def _faulted_host_bytes(self, data: bytes) -> bytes:
        """The host's bytes frame by frame (split after each 0x00) through the injector."""
        buf = self._host_partial
        buf += data
        out = bytearray()
        while True:
            i = buf.find(0)
            if i < 0:
                break
            out += self.injector.frame(bytes(buf[:i + 1]), "to_device")
            del buf[:i + 1]
        return bytes(out)

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``stop`` is set or ``duration_s`` (from epoch) passes."""
        now = time.monotonic()
        if self.epoch > now:
            time.sleep(self.epoch - now)
        self.firmware.boot(0.0)
        self._flush(0.0)
        period = 1.0 / self.cfg.sensor.scan_rate_hz
        next_truth = 0.0
        while not self.stop:
            t = self._now()
            if duration_s is not None and t >= duration_s:
                break
            self._advance(t)
            if self.record_truth and t >= next_truth:
                tx = self.rig.truth
                self.truth.append((t, tx[0], tx[1]))
                # the next sample on the grid (scan times are on it): a wake for the truth
                # log then never lands just after a BALL, when the host's answer is due and
                # a busy rig would read it late (charged to the host)
                next_truth = (math.floor(t / TRUTH_STEP_S) + 1) * TRUTH_STEP_S
            self._flush(t)
            wake = min(self._due(), next_truth) if self.record_truth else self._due()
            wait = max(0.0, wake - self._now())
            if self.unplugged:
                time.sleep(min(wait, period))
                continue
            timeout = min(wait, period)
            try:
                ready, _, _ = select.select([self.master], [], [], timeout)
            except (InterruptedError, OSError, ValueError):
                ready = []
            if ready:
                self._read_host()
            else:
                self._count_late(self._now() - (t + timeout))

    def _count_late(self, late: float) -> None:
        if late > self.late_max_s:
            self.late_max_s = late
        if late > 0.020:
            self.stalls_over_20ms += 1

    def stats(self) -> dict:
        """What the rig saw: latency, unanswered frames, faults injected, its own lateness."""
        out = self.firmware.latency.summary()
        out["rig_late_ms_max"] = round(self.late_max_s * 1e3, 3)
        out["rig_stalls_over_20ms"] = self.stalls_over_20ms
        fell = self.rig.fell_off_at
        out["fell_off_at_s"] = fell
        if self.injector is not None:
            out["faults"] = self.injector.plan.describe()
            out["faults_injected"] = asdict(self.injector.counts)
        return out

    def write_truth(self, path: str | Path) -> None:
        fell = self.rig.fell_off_at
        with open(path, "w") as fh:
            fh.write("t_s,x_m,y_m,fell_off_at_s\n")
            for i, (t, x, y) in enumerate(self.truth):
                tag = "" if (fell is None or i) else repr(fell + self.epoch)
                fh.write(f"{t + self.epoch!r},{x!r},{y!r},{tag}\n")
            if fell is not None and not self.truth:
                fh.write(f"{self.epoch!r},nan,nan,{fell + self.epoch!r}\n")

    def _close_fds(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def close(self) -> None:
        if not self.unplugged:
            self._close_fds()
        self.unplugged = True
        self._unlink()

    def _unlink(self) -> None:
        link = self.link
        if link is not None and link.is_symlink() and os.readlink(link) == self.path:
            try:  # only our own link: the command line refused to replace anything else
                link.unlink()
            except OSError:
                pass


def run_simrig_command(cfg, args) -> int:
    """``balancer simrig``: print the pty path, optionally symlink it, serve until stopped;
    on exit print (and with ``--stats FILE`` write as JSON) what the rig saw."""
    from .scenarios import get_scenario

    epoch = getattr(args, "epoch", None)
    epoch = time.monotonic() if epoch is None else float(epoch)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    from .native_firmware import NativeFirmwareError

    plan = parse_faults(getattr(args, "faults", None))
    rigs: list = []
    stopping: list = []

    def _stop(_signo, _frame):
        stopping.append(_signo)
        for r in rigs:
            r.stop = True

    # before the link exists: a SIGTERM the moment it appears still removes it at exit
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        rig = PtyRig(cfg, get_scenario(args.scenario).world, epoch, seed=args.seed, faults=plan,
                     link=args.link, record_truth=bool(args.truth),
                     firmware=getattr(args, "firmware", "python"))
    except NativeFirmwareError as exc:
        raise UsageError(str(exc)) from None
    rigs.append(rig)
    rig.stop = bool(stopping)
    link = rig.link
    try:
        print(f"simulated rig on {rig.path}" + (f" (linked as {link})" if link else ""), flush=True)
        print("connect with: balancer run --port " + str(link or rig.path), flush=True)
        if not plan.empty:
            print(f"faults: {plan.describe()}", flush=True)
        rig.run(args.duration)
    finally:
        if args.truth:
            rig.write_truth(args.truth)
        rig.close()
    stats = rig.stats()
    if getattr(args, "stats", None):
        Path(args.stats).write_text(json.dumps(stats, indent=2) + "\n")
    print("rig saw: " + ", ".join(f"{k} {v}" for k, v in stats.items()
                                  if not isinstance(v, dict)), file=sys.stderr)
    fell = rig.rig.fell_off_at
    if fell is not None:
        print(f"the ball fell off the plate at t = {fell:.3f} s", file=sys.stderr)
    return 0
