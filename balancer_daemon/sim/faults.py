"""Faults a cable and a rig can have, injected below the daemon.

A fault SPEC is a comma list of ``name=value`` items::

    corrupt=0.01        probability that a frame (either direction) gets one byte flipped
    drop=0.05           probability that a frame (either direction) is lost whole
    garbage=0.002       probability, per frame, of a burst of 1-16 random bytes before it
    disconnect=2.0+0.5  the device vanishes at t = 2.0 s for 0.5 s (unplugged USB)
    reboot=4.0          the firmware resets at t = 4.0 s (BOOT, handshake again)
    lift=6.0+1.0        the ball is lifted off at 6.0 s and put back (centre, at rest) 1.0 s later
    stall=x@3.0+0.3     servo x (or y) stalls at its angle at 3.0 s for 0.3 s
    latency=0.03@5.0+1.0  every frame takes 30 ms longer on the wire from 5.0 s for 1.0 s

Times are scenario seconds.  The timed items may repeat (``reboot=2,reboot=5``).  A
malformed SPEC raises :class:`~balancer_daemon.errors.UsageError` naming the bad item.

Where faults act: on the bytes between the firmware emulator and the cable or pty
(:meth:`FaultInjector.frame`), and on the physics (:meth:`FaultInjector.apply_until`
reboots the firmware, lifts the ball, stalls a servo).  Never inside the daemon: it sees
only what a real cable and rig would show it.  One seeded generator draws every random
choice, so a seed reproduces a run.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Callable

from firmware_protocol import ResetCause

from ..errors import UsageError

__all__ = ["FaultPlan", "FaultInjector", "FaultCounts", "parse_faults", "GARBAGE_MAX_BYTES",
           "STALL_DETECT_S"]

#: Longest burst of garbage bytes.
GARBAGE_MAX_BYTES = 16
#: The firmware notices a stalled servo (driver not following) this long after it stalls.
STALL_DETECT_S = 0.02

_PROBS = ("corrupt", "drop", "garbage")
_TIMED = ("disconnect", "reboot", "lift", "stall", "latency")


@dataclass(frozen=True)
class FaultPlan:
    """A parsed fault SPEC (times in s from scenario start).

    Attributes
    ----------
    corrupt, drop, garbage : float
        Per-frame probabilities in [0, 1].
    disconnects, lifts : tuple of (t_s, duration_s)
    reboots : tuple of t_s
    stalls : tuple of (axis, t_s, duration_s), axis ``"x"`` or ``"y"``
    latencies : tuple of (extra_s, t_s, duration_s)
    """

    corrupt: float = 0.0
    drop: float = 0.0
    garbage: float = 0.0
    disconnects: tuple = ()
    reboots: tuple = ()
    lifts: tuple = ()
    stalls: tuple = ()
    latencies: tuple = ()

    @property
    def empty(self) -> bool:
        return self == FaultPlan()

    def describe(self) -> str:
        """The SPEC back, canonical (for logs and JSON)."""
        items = [f"{k}={getattr(self, k):g}" for k in _PROBS if getattr(self, k)]
        items += [f"disconnect={t:g}+{d:g}" for t, d in self.disconnects]
        items += [f"reboot={t:g}" for t in self.reboots]
        items += [f"lift={t:g}+{d:g}" for t, d in self.lifts]
        items += [f"stall={a}@{t:g}+{d:g}" for a, t, d in self.stalls]
        items += [f"latency={e:g}@{t:g}+{d:g}" for e, t, d in self.latencies]
        return ",".join(items)


def _number(item: str, text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--faults: bad item {item!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"--faults: bad item {item!r}: {what} must be a finite number >= 0")
    return value


def _window(item: str, text: str) -> tuple[float, float]:
    """``T+D`` -> (T, D), D > 0."""
    t, plus, d = text.partition("+")
    if not plus:
        raise UsageError(f"--faults: bad item {item!r}: expected TIME+DURATION, e.g. 2.0+0.5")
    start, dur = _number(item, t, "time"), _number(item, d, "duration")
    if dur <= 0:
        raise UsageError(f"--faults: bad item {item!r}: duration must be > 0")
    return start, dur


def _tagged(item: str, text: str, tag: str) -> tuple[str, float, float]:
    """``A@T+D`` -> (A, T, D)."""
    a, at, rest = text.partition("@")
    if not at:
        raise UsageError(f"--faults: bad item {item!r}: expected {tag}@TIME+DURATION")
    return (a, *_window(item, rest))


def parse_faults(spec: str | None) -> FaultPlan:
    """Parse a fault SPEC (see the module doc); ``None`` or ``""`` is no fault.

    Raises
    ------
    UsageError
        One line naming the bad item.
    """
    if not spec:
        return FaultPlan()
    probs: dict[str, float] = {}
    timed: dict[str, list] = {k: [] for k in _TIMED}
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            raise UsageError(f"--faults: empty item in {spec!r}")
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not value:
            raise UsageError(f"--faults: bad item {item!r}: expected NAME=VALUE")
        if name in _PROBS:
            p = _number(item, value, "probability")
            if p > 1:
                raise UsageError(f"--faults: bad item {item!r}: probability must be in [0, 1]")
            probs[name] = p
        elif name in ("disconnect", "lift"):
            timed[name].append(_window(item, value))
        elif name == "reboot":
            timed[name].append(_number(item, value, "time"))
        elif name == "stall":
            axis, t, d = _tagged(item, value, "AXIS")
            if axis not in ("x", "y"):
                raise UsageError(f"--faults: bad item {item!r}: the axis must be x or y")
            timed[name].append((axis, t, d))
        elif name == "latency":
            extra, t, d = _tagged(item, value, "SECONDS")
            timed[name].append((_number(item, extra, "latency"), t, d))
        else:
            known = ", ".join(_PROBS + _TIMED)
            raise UsageError(f"--faults: unknown fault {name!r} in {item!r} (known: {known})")
    return FaultPlan(disconnects=tuple(sorted(timed["disconnect"])),
                     reboots=tuple(sorted(timed["reboot"])), lifts=tuple(sorted(timed["lift"])),
                     stalls=tuple(sorted(timed["stall"], key=lambda s: s[1])),
                     latencies=tuple(sorted(timed["latency"], key=lambda s: s[1])), **probs)


@dataclass
class FaultCounts:
    """What the injector did (the truth to compare the daemon's counters with)."""

    corrupted: int = 0
    dropped: int = 0
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    disconnects: int = 0
    reboots: int = 0
    lifts: int = 0
    stalls: int = 0
    by_direction: dict = field(default_factory=lambda: {"to_host": 0, "to_device": 0})


class FaultInjector:
    """Applies a :class:`FaultPlan` to frames and to the simulated rig.

    Parameters
    ----------
    plan : FaultPlan
    seed : int
        Seed of the injector's own generator (independent of the rig's noise).
    on_disconnect : callable(bool), optional
        Called with True when the device vanishes and False when it returns: the transport
        (lock-step cable or pty) unplugs and replugs itself.
    """

    def __init__(self, plan: FaultPlan, seed: int = 0,
                 on_disconnect: Callable[[bool], None] | None = None):
        self.plan = plan
        self.rng = random.Random(seed)
        self.counts = FaultCounts()
        self.on_disconnect = on_disconnect
        self.connected = True
        self._events = self._timeline(plan)
        self.log: list[tuple[float, str]] = []

    @staticmethod
    def _timeline(plan: FaultPlan) -> list[tuple[float, int, str, tuple]]:
        ev: list[tuple[float, int, str, tuple]] = []
        for t, d in plan.disconnects:
            ev += [(t, 0, "unplug", ()), (t + d, 1, "replug", ())]
        for t in plan.reboots:
            ev.append((t, 2, "reboot", ()))
        for t, d in plan.lifts:
            ev += [(t, 3, "lift", ()), (t + d, 4, "put_back", ())]
        for axis, t, d in plan.stalls:
            ev += [(t, 5, "stall", (axis,)), (t + STALL_DETECT_S, 6, "stall_detected", (axis,)),
                   (t + d, 7, "unstall", (axis,))]
        ev.sort(key=lambda e: (e[0], e[1]))
        return ev

    # ------------------------------------------------------------------ timed faults
    @property
    def next_event_s(self) -> float:
        """When the next timed fault acts (inf: none left)."""
        return self._events[0][0] if self._events else math.inf

    def apply_until(self, t: float, firmware) -> None:
        """Apply every timed fault due at or before ``t``, each at its own time (the
        firmware and the rig are advanced to it first)."""
        while self._events and self._events[0][0] <= t:
            t_ev, _, what, args = self._events.pop(0)
            firmware.advance(max(firmware.t, t_ev))
            getattr(self, "_" + what)(t_ev, firmware, *args)
            self.log.append((t_ev, what + ("" if not args else " " + " ".join(args))))

    def _unplug(self, t, firmware) -> None:
        self.counts.disconnects += 1
        self.connected = False
        if self.on_disconnect is not None:
            self.on_disconnect(True)

    def _replug(self, t, firmware) -> None:
        self.connected = True
        if self.on_disconnect is not None:
            self.on_disconnect(False)

    def _reboot(self, t, firmware) -> None:
        self.counts.reboots += 1
        firmware.boot(t, cause=ResetCause.HARDWARE_WATCHDOG)

    def _lift(self, t, firmware) -> None:
        self.counts.lifts += 1
        firmware.rig.lift_ball()

    def _put_back(self, t, firmware) -> None:
        firmware.rig.put_ball(0.0, 0.0)

    def _stall(self, t, firmware, axis) -> None:
        self.counts.stalls += 1
        firmware.rig.stall_servo(axis, True)

    def _stall_detected(self, t, firmware, axis) -> None:
        try:
            firmware.servo_fault = True  # PROTOCOL.md 6.4: driver not responding; latched
        except AttributeError:
            pass  # a firmware with no such hook (the C core, the AVR image): it just jams

    def _unstall(self, t, firmware, axis) -> None:
        firmware.rig.stall_servo(axis, False)

    # ------------------------------------------------------------------ bytes
    def extra_latency_s(self, t: float) -> float:
        """Extra wire latency at time ``t`` (the latency spikes in effect), s."""
        return sum(e for e, t0, d in self.plan.latencies if t0 <= t < t0 + d)

    def frame(self, data: bytes, direction: str) -> bytes:
        """One frame's bytes as the cable delivers them: maybe dropped (``b""``), with one
        byte flipped, or after a burst of garbage.  ``direction``: ``"to_host"`` or
        ``"to_device"``.  While disconnected, nothing gets through."""
        if not self.connected:
            return b""
        p, rng, c = self.plan, self.rng, self.counts
        if not (p.drop or p.corrupt or p.garbage):
            return data
        if p.drop and rng.random() < p.drop:
            c.dropped += 1
            c.by_direction[direction] += 1
            return b""
        if p.corrupt and rng.random() < p.corrupt:
            data = self._corrupt(data)
            c.corrupted += 1
            c.by_direction[direction] += 1
        if p.garbage and rng.random() < p.garbage:
            n = rng.randint(1, GARBAGE_MAX_BYTES)
            c.garbage_bursts += 1
            c.garbage_bytes += n
            data = bytes(rng.getrandbits(8) for _ in range(n)) + data
        return data

    def _corrupt(self, data: bytes) -> bytes:
        """Flip one to eight bits of one byte that is not the frame's closing 0x00 (a
        flipped delimiter would only merge two frames; the CRC catches that too, but one
        damaged frame per event is easier to count)."""
        body = [i for i, b in enumerate(data) if b != 0]
        if not body:
            return data
        i = self.rng.choice(body)
        mask = self.rng.randint(1, 255)
        out = bytearray(data)
        out[i] ^= mask
        return bytes(out)
