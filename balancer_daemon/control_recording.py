"""The control socket's recording: every tick's telemetry record into a new CSV file.

The loop's thread only offers records (:class:`~.telemetry.CsvRecorder` queues them for its
writer thread); opening and closing the file, which may take long, is the work a ``spawn``
runs, and its poll gives the reply once done.
"""

from __future__ import annotations

import os
from dataclasses import fields as dc_fields
from typing import Callable

from .tuning import RequestError

__all__ = ["Recording", "RECORD_FIELDS"]


def _record_fields() -> tuple[str, ...]:
    from .loop import TelemetryRecord

    return tuple(f.name for f in dc_fields(TelemetryRecord))


#: Columns of ``record start`` and the fields ``subscribe`` may ask for (TelemetryRecord).
RECORD_FIELDS = _record_fields()


class Recording:
    """At most one recording at a time: started, fed every tick, stopped.

    Attributes
    ----------
    recorder : CsvRecorder or None
        The recording under way.
    """

    def __init__(self):
        self.recorder = None

    def offer(self, record) -> None:
        """This tick's record, to the recording if there is one (never waits)."""
        rec = self.recorder
        if rec is not None:
            rec.offer(record)

    def start(self, path, spawn: Callable) -> Callable[[], dict | None]:
        """Start recording to ``path`` (absolute, new); the poll of the reply.

        Raises
        ------
        RequestError
            ``path`` is not absolute, or a recording is under way.
        """
        from .telemetry import CsvRecorder

        if not isinstance(path, str) or not os.path.isabs(path):
            raise RequestError("record start needs \"path\": an absolute path of a new CSV file")
        if self.recorder is not None:
            raise RequestError(f"already recording to {self.recorder.path}")
        rec = self.recorder = CsvRecorder(path, RECORD_FIELDS)

        def opened() -> dict:
            rec.opened.wait(5.0)
            if rec.error:
                if self.recorder is rec:
                    self.recorder = None
                raise RequestError(rec.error)
            return {"ok": True, "recording": {"path": path}}

        return spawn(opened)

    def stop(self, spawn: Callable) -> Callable[[], dict | None]:
        """Stop the recording; the poll of the reply (rows written, dropped, error)."""
        rec = self.recorder
        if rec is None:
            raise RequestError("not recording")
        self.recorder = None
        rec.stop()

        def closed() -> dict:
            rec.join(10.0)
            return {"ok": True, "recorded": {"path": str(rec.path), "rows": rec.rows,
                                             "dropped": rec.dropped, "error": rec.error or None}}

        return spawn(closed)

    def info(self) -> dict | None:
        """The recording under way (path, rows, dropped, error), None when there is none."""
        rec = self.recorder
        if rec is None:
            return None
        return {"path": str(rec.path), "rows": rec.rows, "dropped": rec.dropped,
                "error": rec.error or None}

    def close(self) -> None:
        """Stop a recording under way and wait (a little) for its file to be closed."""
        if self.recorder is not None:
            self.recorder.stop()
            self.recorder.join(2.0)
            self.recorder = None
