"""LinkPort: whole frames or nothing, a delimiter after a cut frame, one sequence per port."""

from __future__ import annotations

import pytest
import serial

from balancer_daemon.link_counters import LinkCounters
from balancer_daemon.link_port import TX_QUEUE_LIMIT_BYTES, LinkPort


class Port:
    def __init__(self, rx=b"", accept=None, queued=0, fail=None):
        self.rx, self.tx, self.accept, self.queued, self.fail = bytearray(rx), bytearray(), accept, queued, fail

    @property
    def in_waiting(self):
        return len(self.rx)

    @property
    def out_waiting(self):
        return self.queued

    def read(self, n):
        out, self.rx = bytes(self.rx[:n]), self.rx[n:]
        return out

    def write(self, data):
        if self.fail is not None:
            raise self.fail
        n = len(data) if self.accept is None else min(self.accept, len(data))
        self.tx += data[:n]
        return n

    def close(self):
        raise OSError("gone")       # a vanished device may fail to close


def test_first_frame_starts_with_a_delimiter_and_frames_are_numbered():
    c, port = LinkCounters(), Port()
    p = LinkPort(port, c)
    assert p.write(b"\x05abc") is True and p.write(b"\x05def") is True
    assert bytes(port.tx) == b"\x00\x05abc\x05def"
    assert (p.tx_seq, c.frames_tx, c.bytes_tx) == (2, 2, 9)


def test_a_cut_frame_is_dropped_and_the_next_one_resyncs():
    c = LinkCounters()
    port = Port(accept=3)
    p = LinkPort(port, c)
    assert p.write(b"\x05abcd") is False
    port.accept = None
    assert p.write(b"\x05ef") is True
    assert bytes(port.tx) == b"\x00\x05a" + b"\x00\x05ef"
    assert (c.tx_dropped, c.frames_tx, p.tx_seq) == (1, 1, 2)


def test_a_backlog_or_a_write_timeout_writes_nothing():
    c = LinkCounters()
    port = Port(queued=TX_QUEUE_LIMIT_BYTES + 1)
    p = LinkPort(port, c)
    assert p.write(b"\x05abc") is None and p.tx_seq == 0 and not port.tx
    port.queued, port.fail = 0, serial.SerialTimeoutException("slow")
    assert p.write(b"\x05abc") is None and p.tx_seq == 1
    assert c.tx_dropped == 2


def test_reads_what_is_waiting_and_io_errors_reach_the_caller():
    c = LinkCounters()
    p = LinkPort(Port(rx=b"hello"), c)
    assert p.read() == b"hello" and p.read() == b"" and c.bytes_rx == 5
    p.close()                       # swallowed: the device is gone either way
    broken = LinkPort(Port(fail=OSError("unplugged")), c)
    with pytest.raises(OSError):
        broken.write(b"\x05abc")
