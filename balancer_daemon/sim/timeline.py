"""Everything below the host, in time order: the one event loop of both simulated rigs.

The lock-step rig (:mod:`.loopback`) and the pty rig (:mod:`.pty_rig`) advance the same
things between the host's turns: the firmware (its scans, watchdog, STATUS), the scenario's
kicks, the fault injector's events and the host's bytes reaching the device.  Only where the
bytes come from and how they are handed over differ, so those are the arguments.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable

__all__ = ["advance_below_host"]


def advance_below_host(t: float, firmware, rig, kicks: list, injector,
                       next_rx_s: Callable[[], float],
                       take_rx: Callable[[float], Iterable[tuple[float, bytes]]],
                       deliver: Callable[[bytes, float], None]) -> None:
    """Run kicks, faults and the host's bytes in time order up to ``t`` (s), then the
    firmware to ``t``.

    Parameters
    ----------
    firmware
        ``advance(t)`` and ``t`` (the emulator, the C core or the AVR image).
    rig : SimulatedRig
        Takes the kicks (``kick(dvx, dvy)``).
    kicks : list of (t, dvx, dvy)
        Pending kicks, earliest first; consumed.
    injector : FaultInjector or None
        ``next_event_s`` and ``apply_until(t, firmware)``.
    next_rx_s, take_rx, deliver
        When the host's next bytes reach the device (s); the ``(arrival, data)`` due at a
        time; how a chunk is handed to the firmware at its arrival time.
    """
    while True:
        t_kick = kicks[0][0] if kicks else math.inf
        t_fault = injector.next_event_s if injector is not None else math.inf
        t_rx = next_rx_s()
        t_ev = min(t_kick, t_fault, t_rx)
        if t_ev > t:
            break
        firmware.advance(max(firmware.t, t_ev))
        if t_ev == t_rx:
            for arrival, data in take_rx(t_ev):
                deliver(data, arrival)
        elif t_ev == t_fault:
            injector.apply_until(t_ev, firmware)
        else:
            _, dvx, dvy = kicks.pop(0)
            rig.kick(dvx, dvy)
    firmware.advance(max(firmware.t, t))
