"""The control socket's recording: one at a time, a new file, every offered record a row."""

from __future__ import annotations

import dataclasses

import pytest

from balancer_daemon.control_recording import RECORD_FIELDS, Recording
from balancer_daemon.control_requests import spawn_inline
from balancer_daemon.loop import TelemetryRecord
from balancer_daemon.telemetry import read_csv
from balancer_daemon.tuning import RequestError

_VALUES = {"str": "BALANCING", "bool": True, "int": 0}


def record(t: float) -> TelemetryRecord:
    return TelemetryRecord(**{f.name: _VALUES.get(f.type, 0.001) for f in
                              dataclasses.fields(TelemetryRecord)} | {"t": t})


def test_the_fields_are_the_telemetry_records():
    assert RECORD_FIELDS == tuple(f.name for f in dataclasses.fields(TelemetryRecord))


def test_start_offer_stop_writes_every_record(tmp_path):
    rec = Recording()
    out = tmp_path / "run.csv"
    assert rec.start(str(out), spawn_inline)() == {"ok": True, "recording": {"path": str(out)}}
    with pytest.raises(RequestError, match="already recording"):
        rec.start(str(tmp_path / "other.csv"), spawn_inline)
    for k in range(25):
        rec.offer(record(0.005 * k))
    reply = rec.stop(spawn_inline)()
    assert reply["recorded"] == {"path": str(out), "rows": 25, "dropped": 0, "error": None}
    assert rec.info() is None
    rows, _ = read_csv(out)
    assert [r.t for r in rows] == pytest.approx([0.005 * k for k in range(25)])
    rec.offer(record(1.0))                             # not recording: nothing happens


def test_refusals_and_an_existing_file(tmp_path):
    rec = Recording()
    with pytest.raises(RequestError, match="absolute path"):
        rec.start("relative.csv", spawn_inline)
    with pytest.raises(RequestError, match="not recording"):
        rec.stop(spawn_inline)
    out = tmp_path / "there.csv"
    out.write_text("keep me\n")
    reply = rec.start(str(out), spawn_inline)()
    assert not reply["ok"] and "File exists" in reply["error"]
    assert rec.recorder is None and out.read_text() == "keep me\n"


def test_close_stops_a_recording_under_way(tmp_path):
    rec = Recording()
    rec.start(str(tmp_path / "c.csv"), spawn_inline)
    rec.offer(record(0.0))
    assert rec.info()["path"] == str(tmp_path / "c.csv")
    rec.close()
    assert rec.recorder is None and len(read_csv(tmp_path / "c.csv")[0]) == 1
