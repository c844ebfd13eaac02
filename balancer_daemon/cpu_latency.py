r"""CPU latency QoS: idle CPUs poll instead of sleeping while the daemon runs.

Between a BALL frame and its SERVO two processes are woken (the daemon, and the kernel's
tty worker or the rig's reader); a CPU that went idle has to be brought back first.  How
long that takes is the idle state it chose: a halted virtual CPU is woken through the
hypervisor, milliseconds at the worst, the larger part of the frame-to-command latency.
The kernel's CPU latency QoS interface (Documentation/power/pm_qos_interface.rst) lets a
process ask for an upper bound: open ``/dev/cpu_dma_latency``, write a 32-bit integer, in
microseconds; the request holds while the file stays open and ends when it is closed (or
the process exits).  With 0 the cpuidle governor only takes the polling state: the CPUs
never sleep, at the price of a busy CPU when idle (power, heat).  cyclictest does the same
for its measurements.  ``daemon.cpu_latency_us`` chooses it; the device is root's by
default, so ``balancer install``'s udev rule gives it to the daemon's group.
"""

from __future__ import annotations

import contextlib
import os
import struct

__all__ = ["DEVICE", "CpuLatencyRequest", "describe", "held"]

#: The kernel's CPU latency QoS device.
DEVICE = "/dev/cpu_dma_latency"


class CpuLatencyRequest:
    """A held CPU latency QoS request; :meth:`close` (or process exit) ends it.

    Parameters
    ----------
    fd : int
        The open QoS device.
    latency_us : int
        The bound asked for, us.
    """

    def __init__(self, fd: int, latency_us: int, osmod=os):
        self.fd = fd
        self.latency_us = latency_us
        self._os = osmod

    @classmethod
    def open(cls, latency_us: int, path: str = DEVICE, osmod=os):
        """Ask for ``latency_us`` (< 0: ask nothing).

        Returns
        -------
        (CpuLatencyRequest or None, str or None)
            The request, or None with a one-line problem (the daemon runs on without it).
        """
        if latency_us < 0:
            return None, None
        try:
            fd = osmod.open(path, osmod.O_WRONLY)
        except OSError as exc:
            return None, (f"daemon.cpu_latency_us {latency_us}: cannot open {path} "
                          f"({exc.strerror}; root's unless balancer install's udev rule gives "
                          f"it to the daemon's group); CPUs may sleep between frames")
        try:
            # the s32 the kernel reads, in the machine's byte order
            osmod.write(fd, struct.pack("=i", latency_us))
        except OSError as exc:
            osmod.close(fd)
            return None, f"daemon.cpu_latency_us {latency_us}: {path} refused it ({exc.strerror})"
        return cls(fd, latency_us, osmod), None

    def close(self) -> None:
        """End the request (idempotent)."""
        if self.fd is not None:
            self._os.close(self.fd)
            self.fd = None


@contextlib.contextmanager
def held(latency_us: int, path: str = DEVICE, osmod=os):
    """``with held(us) as (request, problem):`` the request for the block (see
    :meth:`CpuLatencyRequest.open`); ``describe(request, problem)`` says what it got."""
    request, problem = CpuLatencyRequest.open(latency_us, path, osmod)
    try:
        yield request, problem
    finally:
        if request is not None:
            request.close()


def describe(request, problem) -> str:
    """One phrase for logs and benchmark tables."""
    if request is not None:
        return f"CPU latency QoS {request.latency_us} us"
    return "no CPU latency QoS" + (" (refused)" if problem else "")
