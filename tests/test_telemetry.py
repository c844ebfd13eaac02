"""Ring buffer, CSV and plot of telemetry records."""

import csv
import math
from dataclasses import dataclass

import pytest

from balancer_daemon.telemetry import TelemetryBuffer, plot_run, write_csv


@dataclass
class Rec:
    t: float
    x_meas: float
    y_meas: float
    x_est: float
    y_est: float
    x_ref: float
    y_ref: float
    phi_x: float
    phi_y: float


def _recs(n):
    return [Rec(k * 0.005, 0.001 * k, math.nan if k % 2 else 0.0, 0.001 * k, 0.0, 0.0, 0.0,
                0.01 * k, 0.0) for k in range(n)]


def test_ring_keeps_the_newest_and_counts_the_dropped():
    buf = TelemetryBuffer(3)
    for r in _recs(5):
        buf.append(r)
    assert [r.t for r in buf] == [0.010, 0.015, 0.020]
    assert len(buf) == 3 and buf.total == 5 and buf.dropped == 2
    with pytest.raises(ValueError):
        TelemetryBuffer(0)


def test_csv_columns_are_the_fields_plus_extra(tmp_path):
    recs = _recs(4)
    n = write_csv(tmp_path / "t.csv", recs, [{"x_true": 1.0}] * 4)
    assert n == 4
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert list(rows[0].keys()) == ["t", "x_meas", "y_meas", "x_est", "y_est", "x_ref", "y_ref",
                                    "phi_x", "phi_y", "x_true"]
    assert rows[1]["y_meas"] == "nan" and float(rows[3]["x_meas"]) == 0.003
    with pytest.raises(ValueError):
        write_csv(tmp_path / "u.csv", recs, [{}])


def test_plot_writes_a_png(tmp_path):
    recs = _recs(50)
    path = plot_run(tmp_path / "p.png", recs, [(r.t, r.x_est, 0.0) for r in recs], "title", 0.05)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@dataclass
class Full(Rec):
    state: str = "BALANCING"


def test_recorder_streams_rows_and_never_overwrites(tmp_path):
    from balancer_daemon.telemetry import CsvRecorder, read_csv

    path = tmp_path / "r.csv"
    rec = CsvRecorder(path, ["t", "x_est", "state"])
    recs = [Full(*dataclass_values(r)) for r in _recs(30)]
    assert all(rec.offer(r) for r in recs)
    rec.stop()
    assert rec.join(10.0) and rec.rows == 30 and rec.dropped == 0 and not rec.error
    rows, truth = read_csv(path)
    assert [r.t for r in rows] == [r.t for r in recs] and rows[0].state == "BALANCING"
    assert truth is None
    again = CsvRecorder(path, ["t"])
    again.join(10.0)
    assert "File exists" in again.error and not again.offer(recs[0])
    assert read_csv(path)[0][-1].t == recs[-1].t          # untouched


def test_recorder_drops_and_counts_when_the_queue_is_full(tmp_path):
    from balancer_daemon.telemetry import CsvRecorder

    gate = __import__("threading").Event()

    class Slow:
        """A record whose first field blocks the writer until the gate opens."""

        @property
        def t(self):
            gate.wait(10.0)
            return 0.0

    rec = CsvRecorder(tmp_path / "s.csv", ["t"], queue_size=3)
    assert rec.opened.wait(10.0)
    offered = [rec.offer(Slow()) for _ in range(10)]       # the writer is stuck on the first
    gate.set()
    rec.stop()
    rec.join(10.0)
    assert offered.count(False) == rec.dropped >= 6 and rec.rows + rec.dropped == 10


def dataclass_values(r):
    import dataclasses

    return [getattr(r, f.name) for f in dataclasses.fields(r)]


def test_read_csv_reads_back_write_csv_with_truth(tmp_path):
    from balancer_daemon.telemetry import read_csv

    recs = _recs(5)
    write_csv(tmp_path / "t.csv", recs, [{"x_true": 0.1 * k, "y_true": 0.0} for k in range(5)])
    rows, truth = read_csv(tmp_path / "t.csv")
    assert [r.phi_x for r in rows] == [r.phi_x for r in recs]
    assert math.isnan(rows[1].y_meas) and truth[2] == (recs[2].t, 0.2, 0.0)
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a telemetry CSV"):
        read_csv(tmp_path / "bad.csv")
    (tmp_path / "short.csv").write_text("t,x\n1,2\n3\n")
    with pytest.raises(ValueError, match="line 3 has 1 columns"):
        read_csv(tmp_path / "short.csv")


def test_metrics_in_words_and_state_runs():
    from balancer_daemon.telemetry import _state_runs, describe_metrics

    text = describe_metrics({"settling_time_s": 0.523, "overshoot_pct": 1.24,
                             "steady_state_rms_mm": None, "max_deviation_mm": 13.2})
    assert text == "settling time 0.52 s, overshoot 1.2 %, largest deviation 13.2 mm"
    t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    states = ["HANDSHAKE", "LEVEL", "BALANCING", "BALANCING", "BALL_LOST", "BALL_LOST"]
    assert _state_runs(t, states) == [(0.0, 1.0, "HANDSHAKE"), (1.0, 2.0, "LEVEL"),
                                      (4.0, 5.0, "BALL_LOST")]


def test_plot_with_limits_states_and_marks(tmp_path):
    recs = [Full(*dataclass_values(r), state="LEVEL" if k < 10 else "BALANCING")
            for k, r in enumerate(_recs(50))]
    path = plot_run(tmp_path / "q.png", recs, None, "x", 0.05, phi_limit_rad=0.25,
                    marks=[(0.1, "kick")])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
