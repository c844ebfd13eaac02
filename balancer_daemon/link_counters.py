"""What the serial link counts: frames and bytes each way, drops, reconnects, sequence gaps.

:class:`LinkCounters` is plain data the link increments (read it for logs, a status
socket, a benchmark); :class:`SeqTracker` turns the firmware's u16 frame sequence numbers
into the ``seq_gaps`` / ``seq_anomalies`` counts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["LinkCounters", "SeqTracker"]


@dataclass
class LinkCounters:
    """Cumulative counts over the link's life (all reconnects included).

    ``seq_gaps`` counts frames the firmware sent but we never decoded while ready (from the
    header sequence numbers, u16 wrap-aware); ``dropped`` is the decoder's count by reason,
    so ``dropped["crc"]`` (also ``crc_errors``) is line noise and ``dropped["version"]`` a
    peer speaking another protocol.
    """

    frames_rx: int = 0
    bytes_rx: int = 0
    frames_tx: int = 0
    bytes_tx: int = 0
    tx_dropped: int = 0  # frames not written: port closed, OS queue full, write timeout
    tx_refused: int = 0  # SERVO not sent because the link was not ready
    seq_gaps: int = 0
    seq_anomalies: int = 0  # a sequence number that went backwards (should never happen)
    ignored_rx: int = 0  # valid frames not for us (echoes) or before the handshake
    opens: int = 0
    open_failures: int = 0
    device_errors: int = 0
    link_losses: int = 0
    firmware_resets: int = 0
    handshakes: int = 0
    hellos_sent: int = 0
    heartbeats_sent: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def crc_errors(self) -> int:
        return self.dropped.get("crc", 0)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["crc_errors"] = self.crc_errors
        return out


class SeqTracker:
    """Counts the firmware frames that went missing, from their u16 sequence numbers.

    Parameters
    ----------
    counters : LinkCounters
        Where ``seq_gaps`` and ``seq_anomalies`` are added.
    """

    __slots__ = ("counters", "expected")

    def __init__(self, counters: LinkCounters):
        self.counters = counters
        #: The next sequence number expected, or None when there is nothing to compare with.
        self.expected: int | None = None

    def restart(self, seq: int | None = None) -> None:
        """Forget the history; with ``seq``, expect the frame after it (the firmware's BOOT)."""
        self.expected = None if seq is None else (seq + 1) & 0xFFFF

    def track(self, seq: int, counting: bool) -> None:
        """Note frame ``seq``; count a gap only when ``counting`` (the link is ready)."""
        expected = self.expected
        self.expected = (seq + 1) & 0xFFFF
        if expected is None or not counting:
            return
        gap = (seq - expected) & 0xFFFF
        if gap == 0:
            return
        if gap < 0x8000:
            self.counters.seq_gaps += gap
        else:
            self.counters.seq_anomalies += 1
