"""What happened to the serial link, for logs and for the runner: :class:`LinkEvent`."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum

__all__ = ["LinkEventKind", "LinkEvent", "EventLog", "MAX_EVENTS"]

#: Events kept for drain_events(); older ones are discarded so an undrained link can't grow.
MAX_EVENTS = 256


class LinkEventKind(str, Enum):
    """What a :class:`LinkEvent` says.  A ``str`` enum: ``event.kind == "ready"`` works."""

    OPENED = "opened"
    OPEN_FAILED = "open_failed"
    RECONNECT_ATTEMPT = "reconnect_attempt"
    DEVICE_LOST = "device_lost"
    HANDSHAKE_RETRY = "handshake_retry"
    BOOT = "boot"
    READY = "ready"
    LINK_LOST = "link_lost"
    FIRMWARE_RESET = "firmware_reset"
    PROTOCOL_MISMATCH = "protocol_mismatch"
    CLOSED = "closed"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class LinkEvent:
    """Something that happened to the link, for logs and for the runner's state machine.

    ``kind`` is a :class:`LinkEventKind` (a plain string naming one is converted).
    """

    time_s: float
    kind: LinkEventKind
    detail: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", LinkEventKind(self.kind))

    def __str__(self) -> str:
        return f"{self.kind.value}: {self.detail}"


class EventLog:
    """The last ``MAX_EVENTS`` events, oldest first, until drained."""

    __slots__ = ("_events",)

    def __init__(self, capacity: int = MAX_EVENTS):
        self._events: deque[LinkEvent] = deque(maxlen=capacity)

    def add(self, now: float, kind: LinkEventKind, detail: str) -> None:
        self._events.append(LinkEvent(now, kind, detail))

    def drain(self) -> list[LinkEvent]:
        """Return and forget the events so far, oldest first."""
        events = list(self._events)
        self._events.clear()
        return events

    def snapshot(self) -> list[LinkEvent]:
        """The undrained events (a copy), oldest first."""
        return list(self._events)
