"""An in-process serial cable for lock-step runs: two ends, bytes in each direction.

Each end quacks like the part of ``serial.Serial`` the link uses (``in_waiting``, ``read``,
``write``, ``close``, ``is_open``), so the daemon's very own :mod:`balancer_daemon.link`
drives the simulated rig with no pty, no thread and no clock of its own: the lock-step
driver decides when bytes move.  ``unplug()`` makes every call on the host end raise
``serial.SerialException`` as a pulled USB cable does.

:func:`loopback_pair` is an ideal cable (bytes arrive when written).  :class:`Cable` is a
timed one: each direction is a :class:`~.wire.Wire` (baud rate, USB latency), bytes are
delivered when the driver calls :meth:`Cable.deliver_to_host` / :meth:`Cable.take_for_device`
with a time past their arrival, and an optional
:class:`~.faults.FaultInjector` drops, corrupts and garbles frames on the way.
"""

from __future__ import annotations

import math
from typing import Callable

import serial

from .timeline import advance_below_host
from .wire import Wire, WireQueue, command_transit_s

__all__ = ["LoopbackEnd", "loopback_pair", "Cable"]


class LoopbackEnd:
    """One end of the cable.  ``write`` appends to the peer's receive buffer (or, on a
    timed :class:`Cable`, puts the bytes on the line)."""

    def __init__(self, name: str):
        self.name = name
        self._rx = bytearray()
        self.peer: "LoopbackEnd | None" = None
        self.is_open = True
        self.unplugged = False
        self.bytes_written = 0
        self.on_write: Callable[[bytes], None] | None = None   # a timed cable's line

    def _check(self) -> None:
        if self.unplugged:
            raise serial.SerialException(f"{self.name}: device disconnected")
        if not self.is_open:
            raise serial.PortNotOpenError()

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._check()
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    def read_all(self) -> bytes:
        return self.read(len(self._rx))

    def write(self, data: bytes) -> int:
        self._check()
        if self.on_write is not None:
            self.on_write(bytes(data))
        elif self.peer is not None and self.peer.is_open and not self.peer.unplugged:
            self.peer._rx += data
        self.bytes_written += len(data)
        return len(data)

    def flush(self) -> None:
        self._check()

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def close(self) -> None:
        self.is_open = False

    # cable faults, for tests -------------------------------------------------------------
    def unplug(self) -> None:
        self.unplugged = True
        self._rx.clear()

    def replug(self) -> None:
        self.unplugged = False
        self.is_open = True


def loopback_pair() -> tuple[LoopbackEnd, LoopbackEnd]:
    """(host end, device end) of a fresh ideal cable."""
    host, device = LoopbackEnd("host"), LoopbackEnd("device")
    host.peer, device.peer = device, host
    return host, device


class Cable:
    """A timed cable between the host's link and the firmware emulator.

    Parameters
    ----------
    now : callable() -> float
        The host's clock (a :class:`~balancer_daemon.clock.VirtualClock`'s ``now``): when
        the host's writes go on the line.
    baudrate : float or None
        Line rate (``None``: no baud-rate emulation, bytes take no time).
    usb_latency_s : float
        USB-serial adapter latency added to every delivery, both directions, s.
    faults : FaultInjector, optional
        Drops, corrupts, garbles frames, adds latency spikes; unplugs the cable.

    Attributes
    ----------
    host : LoopbackEnd
        What the link opens (through :meth:`open`).
    """

    def __init__(self, now: Callable[[], float], baudrate: float | None = None,
                 usb_latency_s: float = 0.0, faults=None):
        self.now = now
        self.faults = faults
        extra = faults.extra_latency_s if faults is not None else None
        self.to_host = WireQueue(Wire(baudrate, usb_latency_s, extra))
        self.to_device = WireQueue(Wire(baudrate, usb_latency_s, extra))
        self.host = LoopbackEnd("host")
        self.host.on_write = self._host_wrote
        self.unplugged = False
        self.opens = 0

    # ------------------------------------------------------------------ the host's side
    def open(self, url: str = "", baudrate: int = 0) -> LoopbackEnd:
        """The link's opener: the host end, or ``SerialException`` while unplugged (the
        device node is gone)."""
        if self.unplugged:
            raise serial.SerialException(f"could not open port {url}: no such device")
        self.opens += 1
        end = LoopbackEnd("host")
        end.on_write = self._host_wrote
        self.host = end
        return end

    def _host_wrote(self, data: bytes) -> None:
        if self.faults is not None:
            data = self.faults.frame(data, "to_device")
        self.to_device.put(self.now(), data)

    def deliver_to_host(self, t: float) -> None:
        """Hand the host's end every byte that has arrived by ``t``."""
        data = self.to_host.take(t)
        if data and not self.unplugged and self.host.is_open:
            self.host._rx += data

    @property
    def next_to_host_s(self) -> float:
        """When the next bytes reach the host (inf: none in flight)."""
        return self.to_host.next_arrival_s

    # ------------------------------------------------------------------ the device's side
    def device_write(self, data: bytes, t: float) -> float | None:
        """The firmware wrote ``data`` at ``t``: when it reaches the host (None: never)."""
        if self.unplugged:
            return None
        if self.faults is not None:
            data = self.faults.frame(data, "to_host")
        return self.to_host.put(t, data)

    def take_for_device(self, t: float) -> list[tuple[float, bytes]]:
        """``(arrival time, bytes)`` the firmware has received by ``t``, oldest first."""
        return self.to_device.take_timed(t)

    @property
    def next_to_device_s(self) -> float:
        return self.to_device.next_arrival_s

    # ------------------------------------------------------------------ faults
    def set_unplugged(self, unplugged: bool) -> None:
        """Pull the cable (every host call raises, bytes in flight are lost) or plug it
        back (the host must reopen it, as a USB device that re-enumerated)."""
        self.unplugged = bool(unplugged)
        if unplugged:
            self.host.unplug()
            self.to_host.clear()
            self.to_device.clear()

    @property
    def next_event_s(self) -> float:
        return min(self.next_to_host_s, self.next_to_device_s, math.inf)


class LockstepRig:
    """The simulated rig on the far end of a timed :class:`Cable`, in virtual time.

    Everything below the daemon in one object: rig physics, firmware emulator, the cable
    (baud rate, USB latency) and the faults.  The lock-step driver moves it with
    :meth:`advance` and opens its cable with :attr:`opener`; it never reaches inside.

    Parameters
    ----------
    cfg : Config
        The rig's config (``sim.emulate_wire``, ``sim.usb_latency_s``, ``serial.baudrate``).
    world : World
        Initial ball state and kicks.
    now : callable() -> float
        The host's virtual clock.
    seed : int, optional
    faults : FaultPlan, optional
    record_frames : bool
        Keep every frame the firmware sent (before the faults) and every frame it decoded,
        as ``(t, message)`` in :attr:`sent` and :attr:`received`: what a test compares the
        daemon's view with.
    firmware_kind : str
        ``"python"`` (the emulator, with the latency meter), ``"native"`` or ``"avr"``.

    Attributes
    ----------
    rig : SimulatedRig
    firmware : FirmwareEmulator
    cable : Cable
    injector : FaultInjector or None
    sent, received : list of (float, Message) or None
    """

    def __init__(self, cfg, world, now: Callable[[], float], seed: int | None = None,
                 faults=None, record_frames: bool = False, firmware_kind: str = "python"):
        from .faults import FaultInjector
        from .native_firmware import make_firmware
        from .rig import SimulatedRig
        from .wire import LatencyMeter

        seed = cfg.sim.seed if seed is None else int(seed)
        self.rig = SimulatedRig(cfg, *world.initial, seed=seed)
        self.injector = None
        if faults is not None and not faults.empty:
            self.injector = FaultInjector(faults, seed=seed + 1)
        baud = cfg.serial.baudrate if cfg.sim.emulate_wire else None
        self.cable = Cable(now, baud, cfg.sim.usb_latency_s, self.injector)
        if self.injector is not None:
            self.injector.on_disconnect = self.cable.set_unplugged
        self.firmware = make_firmware(firmware_kind, cfg, self.rig, send=self._fw_send)
        if getattr(self.firmware, "latency", None) is None:
            self.firmware.latency = LatencyMeter()      # fed by the transport only
        self.firmware.latency.command_transit_s = command_transit_s(self.cable.to_device.wire)
        self._kicks = list(world.kicks)
        self.sent = self.received = None
        if record_frames:
            from firmware_protocol import FrameDecoder

            self.sent, self.received = [], []
            self._sent_decoder, self._received_decoder = FrameDecoder(), FrameDecoder()

    def _fw_send(self, data: bytes) -> None:
        t = self.firmware.t
        if self.sent is not None:
            self.sent += [(t, m) for m in self._sent_decoder.feed(data)]
        arrival = self.cable.device_write(data, t)
        meter = self.firmware.latency
        if arrival is None:
            meter.lost()
        else:
            meter.delivered_at(arrival)

    def _fw_receive(self, data: bytes, t: float) -> None:
        if self.received is not None:
            self.received += [(t, m) for m in self._received_decoder.feed(data)]
        self.firmware.receive(data, t)

    @property
    def opener(self) -> Callable[[str, int], LoopbackEnd]:
        """The link's ``opener``: the cable's host end (fails while unplugged)."""
        return self.cable.open

    def boot(self, t: float = 0.0) -> None:
        self.firmware.boot(t)

    def advance(self, t: float) -> None:
        """Run rig, firmware, faults and the host's bytes in time order up to ``t``, then
        hand the host every byte that has reached it by ``t``."""
        self.advance_firmware(t)
        self.cable.deliver_to_host(t)

    def advance_firmware(self, t: float) -> None:
        """Run everything below the host to ``t`` in time order (kicks, faults, the host's
        bytes arriving), without handing the host any bytes."""
        cable = self.cable
        advance_below_host(t, self.firmware, self.rig, self._kicks, self.injector,
                           lambda: cable.next_to_device_s, cable.take_for_device,
                           self._fw_receive)

    def next_to_host_s(self, limit: float) -> float:
        """When the next bytes reach the host, running the firmware ahead (never past
        ``limit``, nor past the moment it sends them) to find out; ``limit`` if none by then.
        """
        fw, cable = self.firmware, self.cable
        while cable.next_to_host_s > limit and fw.t < limit:
            t_next = min(_next_event_s(fw), limit, self._next_input_s())
            self.advance_firmware(t_next)
            if t_next >= limit:
                break
        return min(cable.next_to_host_s, limit)

    def _next_input_s(self) -> float:
        inj = self.injector
        return min(self._kicks[0][0] if self._kicks else math.inf,
                   inj.next_event_s if inj is not None else math.inf,
                   self.cable.next_to_device_s)


def _next_event_s(fw) -> float:
    """When a firmware next sends on its own: its next scan (a STATUS it is due to send
    comes out at the next call that passes its time: the emulator, the C core and the AVR
    image are all stopped at the same instants, so they run alike)."""
    return fw._next_scan_t
