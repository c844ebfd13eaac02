"""A client's telemetry subscription: which fields, at what rate, and what was dropped.

A subscription is due on its rate's grid; a record due while the client's queue is over
:data:`SUBSCRIBER_BACKLOG_BYTES` is dropped and counted, and the next record sent says how
many were lost just before it.  :func:`publish` offers one tick's record to every subscriber.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from .control_clients import jsonable
from .control_recording import RECORD_FIELDS
from .tuning import RequestError

__all__ = ["Subscription", "publish", "SUBSCRIBER_BACKLOG_BYTES"]

#: Unsent bytes a subscriber may have queued before its records are dropped.
SUBSCRIBER_BACKLOG_BYTES = 65536


@dataclass
class Subscription:
    """One client's stream of records.

    Attributes
    ----------
    period_s : float
        Between two records, s; 0: every record.
    fields : tuple of str
        The record fields sent.
    next_t : float
        Loop time the next record is due, s.
    dropped : int
        Records dropped since the last one sent.
    dropped_total, sent : int
        Records dropped, and sent, since the subscription began.
    """

    period_s: float
    fields: tuple[str, ...]
    next_t: float = -math.inf
    dropped: int = 0
    dropped_total: int = 0
    sent: int = 0

    @classmethod
    def from_request(cls, req: dict, loop_period_s: float) -> Subscription:
        """The subscription a ``subscribe`` request asks for.

        Raises
        ------
        RequestError
            A rate outside ``(0, loop rate]`` or a field the record does not have.
        """
        rate_max = 1.0 / loop_period_s
        rate = req.get("rate_hz", 10.0)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= rate_max:
            raise RequestError(f"subscribe: rate_hz must be a number in (0, {rate_max:g}] "
                               f"(the loop rate), got {rate!r}")
        names = req.get("fields") or list(RECORD_FIELDS)
        if not isinstance(names, list) or not all(isinstance(f, str) for f in names):
            raise RequestError("subscribe: fields must be a list of record field names")
        bad = [f for f in names if f not in RECORD_FIELDS]
        if bad:
            raise RequestError(f"subscribe: unknown field {bad[0]!r}; known: {', '.join(RECORD_FIELDS)}")
        # a rate at or near the loop's gets every record
        period = 1.0 / rate if rate < 0.95 * rate_max else 0.0
        return cls(period, tuple(names))

    def offer(self, now: float, tick_s: float, queued_bytes: int, record,
              cache: dict) -> bytes | None:
        """The line to send for this tick's ``record``, or None (not due, or dropped).

        Parameters
        ----------
        now, tick_s : float
            Loop time of the record and the loop period, s.
        queued_bytes : int
            What the client has not taken yet: over :data:`SUBSCRIBER_BACKLOG_BYTES`, a due
            record is dropped.
        cache : dict
            The record's encoded fields by field tuple, shared by the tick's subscribers.
        """
        # due within half a tick counts as due: the rate's grid and the ticks' need not
        # agree to the last bit
        if now + 0.5 * tick_s < self.next_t:
            return None
        # the next due time on the rate's grid; after a stall, start afresh from now
        if self.next_t + self.period_s <= now:
            self.next_t = now + self.period_s
        else:
            self.next_t += self.period_s
        if queued_bytes > SUBSCRIBER_BACKLOG_BYTES:
            self.dropped += 1
            self.dropped_total += 1
            return None
        body = cache.get(self.fields)
        if body is None:
            body = cache[self.fields] = json.dumps(
                {f: jsonable(getattr(record, f)) for f in self.fields}, allow_nan=False)
        head = {"event": "record", "n": self.sent, "dropped": self.dropped}
        if self.dropped:
            head["dropped_total"] = self.dropped_total
        self.sent += 1
        self.dropped = 0
        return (json.dumps(head)[:-1] + ', "record": ' + body + "}\n").encode()

    def summary(self) -> dict:
        """What ``unsubscribe`` answers: records sent and dropped in all."""
        return {"sent": self.sent, "dropped_total": self.dropped_total}


def publish(clients, now: float, record, tick_s: float) -> None:
    """Queue this tick's ``record`` to every open client whose subscription is due."""
    cache: dict = {}
    for c in clients:
        sub = c.sub
        if sub is None or c.closed:
            continue
        line = sub.offer(now, tick_s, len(c.wbuf), record, cache)
        if line is not None:
            c.wbuf += line
