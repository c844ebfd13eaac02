"""One open serial port as the link uses it: non-blocking reads, whole-frame writes.

:class:`LinkPort` wraps what the opener returned (a ``serial.Serial``, a pty, a loopback
cable end) for one connection: it reads whatever is waiting, numbers the frames it writes
(one u16 counter per connection), never queues behind a backlog, and marks the stream for
resynchronisation when a frame went out cut short.  I/O errors (a vanished device) are
left to the caller, which owns the reconnect.
"""

from __future__ import annotations

import fcntl
import os
import struct
import termios
from typing import Protocol

import serial

from .link_counters import LinkCounters

__all__ = ["LinkPort", "SerialLike", "open_serial", "IO_ERRORS", "TX_QUEUE_LIMIT_BYTES",
           "MAX_READ_BYTES"]

#: Don't write while more than this is still queued in the OS for the device: at 115200 baud
#: that is ~22 ms of backlog, and stale servo commands only add latency.
TX_QUEUE_LIMIT_BYTES = 256
#: Largest read per poll: bounds one tick's work if a backlog built up.
MAX_READ_BYTES = 65536
#: What a vanished or broken device raises.
IO_ERRORS = (serial.SerialException, OSError)
_TIOCINQ = getattr(termios, "TIOCINQ", getattr(termios, "FIONREAD", 0x541B))
_TIOCOUTQ = getattr(termios, "TIOCOUTQ", 0x5411)
_U32 = struct.Struct("I")
_ZERO_U32 = bytes(4)
#: pyserial's port class for device paths, when it is the POSIX one (serial.Serial is
#: serialposix.Serial there): the only kind read and written on its descriptor.
_POSIX_SERIAL = serial.Serial if os.name == "posix" else None


class SerialLike(Protocol):
    """The part of ``serial.Serial`` the link uses (``out_waiting`` is optional)."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def close(self) -> None: ...


def open_serial(url: str, baudrate: int) -> serial.SerialBase:
    """Open ``url`` (device path, pty path, ``loop://``, ``spy://...``) for the link.

    ``timeout=0``: reads return what is there at once.  A short write timeout bounds how long
    a write can stall the loop if the device stops reading (it is never reached while the OS
    queue is below ``TX_QUEUE_LIMIT_BYTES``).  ``exclusive``: two daemons on one rig would
    fight over the servos, so the second one fails to open instead.
    """
    write_timeout_s = max(0.01, 2 * 10 * 64 / baudrate)  # loop:// refuses slower "writes"
    return serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                 write_timeout=write_timeout_s, exclusive=True)


class LinkPort:
    """An open port for one connection.

    Parameters
    ----------
    port : serial-like
        Already open.
    counters : LinkCounters
        ``bytes_rx``, ``bytes_tx``, ``frames_tx`` and ``tx_dropped`` are counted here.

    Attributes
    ----------
    tx_seq : int
        Sequence number of the next frame written (u16, from 0 on each connection).
    """

    __slots__ = ("_port", "counters", "tx_seq", "_tx_resync", "_can_query_out", "readable",
                 "_fd")

    def __init__(self, port: SerialLike, counters: LinkCounters):
        self._port = port
        self.counters = counters
        self.tx_seq = 0
        self._tx_resync = True  # a leading 0x00 ends whatever the firmware half-received
        self._can_query_out = hasattr(type(port), "out_waiting")
        #: A wait said the descriptor is readable: with nothing waiting that is a hang-up.
        self.readable = False
        # A plain POSIX serial port (a device, a pty) is read and written on its descriptor
        # directly: pyserial's read asks the queue length (an ioctl), selects again, then
        # reads, and its write selects for writability after every write -- three system
        # calls and a dozen Python calls per frame on the path from the BALL to its SERVO.
        # Its subclasses (spy://, ...) and URL handlers keep pyserial's own read and write.
        self._fd = self._lookup_fd() if type(port) is _POSIX_SERIAL else None

    def _lookup_fd(self) -> int | None:
        try:
            fd = self._port.fileno()
        except (AttributeError, OSError, ValueError, NotImplementedError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def fileno(self) -> int | None:
        """The port's file descriptor to wait on, or None (a URL handler without one)."""
        return self._fd if self._fd is not None else self._lookup_fd()

    def read(self) -> bytes:
        """What is waiting (at most ``MAX_READ_BYTES``), at once.  Raises ``IO_ERRORS``.

        When a wait reported the descriptor readable but nothing is waiting, the device
        hung up (a pty whose master closed, a USB device gone): a one-byte read then
        raises, as it should, instead of the loop waking for nothing until the next write
        fails."""
        if self._fd is not None:
            return self._read_fd()
        port = self._port
        waiting = port.in_waiting
        if waiting:
            data = port.read(min(waiting, MAX_READ_BYTES))
        elif self.readable:
            data = port.read(1)
        else:
            data = b""
        self.readable = False
        self.counters.bytes_rx += len(data)
        return data

    def _read_fd(self) -> bytes:
        """:meth:`read` in one ``os.read`` of everything waiting.  pyserial leaves the
        descriptor non-blocking with VMIN = VTIME = 0, so an empty queue reads b"" at once,
        and so does a hung-up device: after a wait said readable, b"" is a hang-up, and
        otherwise the queue-length ioctl tells (it fails on a hung-up tty), as it did
        before every read."""
        fd = self._fd
        try:
            data = os.read(fd, MAX_READ_BYTES)
        except BlockingIOError:
            data = b""
        if not data:
            if self.readable:
                self.readable = False
                raise serial.SerialException("device reports readiness to read but returned "
                                             "no data (device disconnected?)")
            fcntl.ioctl(fd, _TIOCINQ, _ZERO_U32)
        self.readable = False
        self.counters.bytes_rx += len(data)
        return data

    def write(self, frame: bytes) -> bool | None:
        """Write one encoded frame.

        Returns
        -------
        True if it went out whole, False if only part of it did (the next frame starts with
        a delimiter), None if nothing was written (OS queue full, write timeout).  The
        frame is counted in ``frames_tx`` or ``tx_dropped``.  Raises ``IO_ERRORS`` other
        than a write timeout.
        """
        port, counters = self._port, self.counters
        if self._tx_resync:
            frame = b"\x00" + frame
        try:
            if self._can_query_out and self._queued() > TX_QUEUE_LIMIT_BYTES:
                counters.tx_dropped += 1  # nothing written: the stream stays in sync
                return None
            written = port.write(frame) if self._fd is None else self._write_fd(frame)
        except serial.SerialTimeoutException:
            # Part of the frame may be on the wire: start the next one with a delimiter.
            counters.tx_dropped += 1
            self._tx_resync = True
            self.tx_seq = (self.tx_seq + 1) & 0xFFFF
            return None
        if written is None:
            written = len(frame)  # some URL handlers don't report a count
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        counters.bytes_tx += written
        if written < len(frame):
            counters.tx_dropped += 1
            self._tx_resync = True
            return False
        self._tx_resync = False
        counters.frames_tx += 1
        return True

    def _write_fd(self, frame: bytes) -> int:
        """One ``os.write`` of the whole frame; a rest the OS did not take (a full queue,
        which the backlog check makes all but impossible) goes through pyserial's write,
        which waits for it up to the write timeout (raising SerialTimeoutException)."""
        try:
            n = os.write(self._fd, frame)
        except BlockingIOError:
            n = 0
        if n < len(frame):
            n += self._port.write(frame[n:])
        return n

    def _queued(self) -> int:
        if self._fd is not None:
            return _U32.unpack(fcntl.ioctl(self._fd, _TIOCOUTQ, _ZERO_U32))[0]
        try:
            return self._port.out_waiting
        except (NotImplementedError, AttributeError, TypeError):
            self._can_query_out = False  # this kind of port can't tell; just write
            return 0

    def close(self) -> None:
        """Close; a vanished device may fail to, and is gone either way."""
        self._fd = None  # the number may be reused by the next open: never write to it again
        try:
            self._port.close()
        except Exception:
            pass
