"""An in-process serial cable for lock-step runs: two ends, bytes in each direction.

Each end quacks like the part of ``serial.Serial`` the link uses (``in_waiting``, ``read``,
``write``, ``close``, ``is_open``), so the daemon's very own :mod:`balancer_daemon.link`
drives the simulated rig with no pty, no thread and no clock of its own: the lock-step
driver decides when bytes move.  ``unplug()`` makes every call on the host end raise
``serial.SerialException`` as a pulled USB cable does.
"""

from __future__ import annotations

import serial

__all__ = ["LoopbackEnd", "loopback_pair"]


class LoopbackEnd:
    """One end of the cable.  ``write`` appends to the peer's receive buffer."""

    def __init__(self, name: str):
        self.name = name
        self._rx = bytearray()
        self.peer: "LoopbackEnd | None" = None
        self.is_open = True
        self.unplugged = False
        self.bytes_written = 0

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
        if self.peer is not None and self.peer.is_open and not self.peer.unplugged:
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
    """(host end, device end) of a fresh cable."""
    host, device = LoopbackEnd("host"), LoopbackEnd("device")
    host.peer, device.peer = device, host
    return host, device
