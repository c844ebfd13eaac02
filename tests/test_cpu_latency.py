"""cpu_latency: the CPU latency QoS request, against a fake os (no device is touched)."""

from __future__ import annotations

import errno
import os
import struct

from balancer_daemon.cpu_latency import CpuLatencyRequest, describe, held


class _FakeOs:
    O_WRONLY = os.O_WRONLY

    def __init__(self, refuse_open=False, refuse_write=False):
        self.refuse_open, self.refuse_write = refuse_open, refuse_write
        self.calls = []

    def open(self, path, flags):
        self.calls.append(("open", path, flags))
        if self.refuse_open:
            raise PermissionError(errno.EACCES, "Permission denied")
        return 7

    def write(self, fd, data):
        self.calls.append(("write", fd, data))
        if self.refuse_write:
            raise OSError(errno.EINVAL, "Invalid argument")
        return len(data)

    def close(self, fd):
        self.calls.append(("close", fd))


def test_a_request_writes_the_s32_and_holds_the_device_open_until_closed():
    fake = _FakeOs()
    req, problem = CpuLatencyRequest.open(0, "/dev/qos", fake)
    assert problem is None and req.latency_us == 0
    assert fake.calls == [("open", "/dev/qos", os.O_WRONLY), ("write", 7, struct.pack("=i", 0))]
    req.close()
    req.close()                                   # idempotent
    assert fake.calls[2:] == [("close", 7)]
    assert describe(req, None) == "CPU latency QoS 0 us"


def test_minus_one_asks_nothing():
    fake = _FakeOs()
    assert CpuLatencyRequest.open(-1, "/dev/qos", fake) == (None, None)
    assert fake.calls == []
    assert describe(None, None) == "no CPU latency QoS"


def test_a_refused_device_is_a_one_line_problem_and_no_request():
    req, problem = CpuLatencyRequest.open(0, "/dev/qos", _FakeOs(refuse_open=True))
    assert req is None
    assert problem.startswith("daemon.cpu_latency_us 0: cannot open /dev/qos (Permission denied")
    assert "\n" not in problem and describe(req, problem) == "no CPU latency QoS (refused)"
    fake = _FakeOs(refuse_write=True)
    req, problem = CpuLatencyRequest.open(20, "/dev/qos", fake)
    assert req is None and "refused it (Invalid argument)" in problem
    assert fake.calls[-1] == ("close", 7)          # no half-made request left open


def test_held_ends_the_request_with_the_block_even_on_error():
    fake = _FakeOs()
    try:
        with held(5, "/dev/qos", fake) as (req, problem):
            assert problem is None and req.fd == 7
            raise RuntimeError("the loop stopped")
    except RuntimeError:
        pass
    assert fake.calls[-1] == ("close", 7) and req.fd is None
