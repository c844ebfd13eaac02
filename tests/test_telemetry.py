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
