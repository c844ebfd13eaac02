"""Telemetry: a bounded in-memory ring of per-tick records, CSV export, run plots, and the
simulated rig's truth log read back.

Records are the loop's :class:`~balancer_daemon.loop.TelemetryRecord` dataclasses (or any
dataclass); CSV columns are their field names, in declaration order, SI units.
"""

from __future__ import annotations

import csv
import dataclasses
from collections import deque
from pathlib import Path
from typing import Iterable, Mapping, Sequence

__all__ = ["TelemetryBuffer", "write_csv", "read_truth", "plot_run"]


class TelemetryBuffer:
    """The last ``capacity`` records: a service can run for months without growing.

    Parameters
    ----------
    capacity : int
        Records kept; at 200 Hz, 6000 records are 30 s.
    """

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self._ring: deque = deque(maxlen=int(capacity))
        self.total = 0

    def append(self, record) -> None:
        self._ring.append(record)
        self.total += 1

    def __len__(self) -> int:
        return len(self._ring)

    def __iter__(self):
        return iter(self._ring)

    def records(self) -> list:
        return list(self._ring)

    @property
    def dropped(self) -> int:
        """Records that fell off the front of the ring."""
        return self.total - len(self._ring)


def _row(record) -> dict:
    if dataclasses.is_dataclass(record):
        return dataclasses.asdict(record)
    if isinstance(record, Mapping):
        return dict(record)
    raise TypeError(f"cannot write {type(record).__name__} as a CSV row")


def write_csv(path: str | Path, records: Iterable, extra: Sequence[Mapping] | None = None) -> int:
    """Write records (plus optional per-row ``extra`` columns, e.g. the true ball position).

    Returns the number of rows written.  Floats are written with repr precision; NaN stays
    ``nan`` so a reader can tell "not applicable" from zero.
    """
    rows = [_row(r) for r in records]
    if extra is not None:
        if len(extra) != len(rows):
            raise ValueError("extra must have one mapping per record")
        rows = [{**r, **e} for r, e in zip(rows, extra)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        if not rows:
            return 0
        writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    return len(rows)


def read_truth(path: str | Path, epoch: float = 0.0) -> list[tuple[float, float, float, str]]:
    """Rows of the simulated rig's truth CSV (``t, x, y, fell_off_at``; a header line).

    Parameters
    ----------
    path : path of the CSV ``balancer simrig --truth`` wrote
    epoch : float
        Subtracted from the time column (the file holds CLOCK_MONOTONIC seconds), s.

    Returns
    -------
    list of (t_s, x_m, y_m, fell_off_at)
        ``fell_off_at`` is the raw text of the fourth column, ``""`` when the ball was on
        the plate (absolute time, like the file's).
    """
    rows = []
    with Path(path).open(newline="") as fh:
        reader = csv.reader(fh)
        next(reader, None)  # header
        for parts in reader:
            if not parts:
                continue
            rows.append((float(parts[0]) - epoch, float(parts[1]), float(parts[2]),
                         parts[3] if len(parts) > 3 else ""))
    return rows


def plot_run(path: str | Path, records: Sequence, truth: Sequence[tuple[float, float, float]] | None = None,
             title: str = "", plate_half_m: float | None = None) -> Path:
    """Figure of a run: x and y (true, estimate, reference), servo angles, and the x-y path.

    Parameters
    ----------
    records : sequence of TelemetryRecord
    truth : sequence of (t, x, y), optional
        The simulator's true ball position, drawn as the solid line.
    plate_half_m : float, optional
        Draws the plate outline in the x-y panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r.t for r in records]
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(2.2, 1))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(3)]
    path_ax = fig.add_subplot(grid[:, 1])
    mm = 1e3
    for ax, axis in zip(axes[:2], ("x", "y")):
        if truth:
            ax.plot([s[0] for s in truth], [s[1 if axis == "x" else 2] * mm for s in truth],
                    color="black", lw=1.4, label="true")
        ax.plot(t, [getattr(r, f"{axis}_est") * mm for r in records], color="tab:blue", lw=1.0,
                label="estimate")
        ax.plot(t, [getattr(r, f"{axis}_meas") * mm for r in records], ".", color="tab:gray",
                ms=1.5, alpha=0.6, label="sensor")
        ax.plot(t, [getattr(r, f"{axis}_ref") * mm for r in records], "--", color="tab:red", lw=1.0,
                label="reference")
        ax.set_ylabel(f"{axis} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8, ncol=2)
    axes[2].plot(t, [r.phi_x for r in records], label="phi_x", lw=1.0)
    axes[2].plot(t, [r.phi_y for r in records], label="phi_y", lw=1.0)
    axes[2].set_ylabel("servo [rad]")
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    axes[2].legend(loc="upper right", fontsize=8)
    if truth:
        path_ax.plot([s[1] * mm for s in truth], [s[2] * mm for s in truth], color="black", lw=1.0,
                     label="true")
    path_ax.plot([r.x_ref * mm for r in records], [r.y_ref * mm for r in records], "--",
                 color="tab:red", lw=1.0, label="reference")
    if plate_half_m:
        h = plate_half_m * mm
        path_ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color="tab:gray", lw=0.8,
                     label="plate edge")
        path_ax.set_xlim(-1.08 * h, 1.08 * h)
        path_ax.set_ylim(-1.08 * h, 1.08 * h)
    path_ax.set_aspect("equal", adjustable="box")
    path_ax.set_xlabel("x [mm]")
    path_ax.set_ylabel("y [mm]")
    path_ax.grid(alpha=0.3)
    path_ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

