"""Telemetry: a bounded in-memory ring of per-tick records, CSV export, run plots, and the
simulated rig's truth log read back.

Records are the loop's :class:`~balancer_daemon.loop.TelemetryRecord` dataclasses (or any
dataclass); CSV columns are their field names, in declaration order, SI units.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections import deque
from pathlib import Path
from typing import Iterable, Mapping, Sequence

__all__ = ["TelemetryBuffer", "write_csv", "read_truth", "read_csv", "plot_run", "describe_metrics",
           "CsvRecorder"]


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


#: Shading of the supervisor states other than BALANCING in the time panels.
STATE_COLOURS = {"DISCONNECTED": "#bbbbbb", "HANDSHAKE": "#cfd8dc", "LEVEL": "#fff3c4",
                 "BALL_LOST": "#ffd0c2", "FAULT": "#f4a6a6"}

#: Metric keys of ``balancer sim`` in words, with their unit (for titles).
METRIC_WORDS = (("settling_time_s", "settling time", "s", "{:.2f}"),
                ("overshoot_pct", "overshoot", "%", "{:.1f}"),
                ("steady_state_rms_mm", "steady-state RMS error", "mm", "{:.2f}"),
                ("tracking_rms_mm", "tracking RMS error", "mm", "{:.2f}"),
                ("max_deviation_mm", "largest deviation", "mm", "{:.1f}"))


def describe_metrics(metrics: Mapping) -> str:
    """``"settling time 0.52 s, overshoot 1.2 %, ..."``: a figure title's metric line."""
    parts = []
    for key, words, unit, fmt in METRIC_WORDS:
        v = metrics.get(key)
        if isinstance(v, (int, float)) and math.isfinite(v):
            parts.append(f"{words} {fmt.format(v)} {unit}")
    if metrics.get("ball_lost"):
        parts.append("ball lost")
    return ", ".join(parts)


def _state_runs(t: Sequence[float], states: Sequence[str]) -> list[tuple[float, float, str]]:
    """Contiguous ``(t_from, t_to, state)`` runs of the states to shade."""
    runs: list[tuple[float, float, str]] = []
    start = None
    for i, st in enumerate(states):
        if start is not None and st != states[start]:
            runs.append((t[start], t[i], states[start]))
            start = None
        if start is None and st in STATE_COLOURS:
            start = i
    if start is not None and t:
        runs.append((t[start], t[-1], states[start]))
    return runs


def plot_run(path: str | Path, records: Sequence, truth: Sequence[tuple[float, float, float]] | None = None,
             title: str = "", plate_half_m: float | None = None, phi_limit_rad: float | None = None,
             marks: Sequence[tuple[float, str]] = (), servo_limit_rad: float | None = None) -> Path:
    """Figure of a run: x and y (true, estimate, reference), servo angles, and the x-y path.

    Parameters
    ----------
    records : sequence of TelemetryRecord (or anything with its attributes)
    truth : sequence of (t, x, y), optional
        The simulator's true ball position, drawn as the solid line.
    title : str
        First line of the title (e.g. the scenario and :func:`describe_metrics`).
    plate_half_m : float, optional
        Half the plate side, m: the x-y panel is framed on the plate and shows its edge.
    phi_limit_rad : float, optional
        The commanded angle limit (``limits.phi_max``), drawn on the servo panel so
        saturation shows.
    servo_limit_rad : float, optional
        The servo's mechanical limit (``servo.angle_max_rad``), drawn too.
    marks : sequence of (t, label)
        Instants marked on the time panels (disturbance kicks), s.

    Supervisor states other than BALANCING are shaded (:data:`STATE_COLOURS`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t = [r.t for r in records]
    states = [str(getattr(r, "state", "BALANCING")) for r in records]
    fig = plt.figure(figsize=(13, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(2.0, 1.2))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(3)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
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
    limits = [(v, style, label) for v, style, label in
              ((phi_limit_rad, ":", "command limit"), (servo_limit_rad, "--", "servo limit")) if v]
    for v, style, label in limits:
        for sign in (1.0, -1.0):
            axes[2].axhline(sign * v, color="tab:red", lw=0.8, ls=style,
                            label=label if sign > 0 else None)
    if limits:
        top = 1.12 * max(v for v, _, _ in limits)
        axes[2].set_ylim(-top, top)
    axes[2].set_ylabel("servo angle [rad]")
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    shaded = set()
    for t0, t1, st in _state_runs(t, states):
        shaded.add(st)
        for ax in axes:
            ax.axvspan(t0, t1, color=STATE_COLOURS[st], alpha=0.5, lw=0, zorder=0)
    for tm, label in marks:
        for ax in axes:
            ax.axvline(tm, color="tab:purple", lw=0.9, ls="-.", zorder=1)
        axes[0].annotate(label, (tm, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                         textcoords="offset points", fontsize=7, color="tab:purple", ha="left",
                         va="top", rotation=90)
    handles, labels = axes[2].get_legend_handles_labels()
    handles += [Patch(color=STATE_COLOURS[s], alpha=0.5) for s in STATE_COLOURS if s in shaded]
    labels += [s.lower().replace("_", " ") for s in STATE_COLOURS if s in shaded]
    axes[2].legend(handles, labels, loc="upper right", fontsize=8, ncol=2)
    if truth:
        path_ax.plot([s[1] * mm for s in truth], [s[2] * mm for s in truth], color="black", lw=1.0,
                     label="true")
    else:
        path_ax.plot([r.x_est * mm for r in records], [r.y_est * mm for r in records],
                     color="tab:blue", lw=1.0, label="estimate")
    path_ax.plot([r.x_ref * mm for r in records], [r.y_ref * mm for r in records], "--",
                 color="tab:red", lw=1.0, label="reference")
    if plate_half_m:
        h = plate_half_m * mm
        path_ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color="tab:gray", lw=1.2,
                     label="plate edge")
        path_ax.set_xlim(-1.04 * h, 1.04 * h)
        path_ax.set_ylim(-1.04 * h, 1.04 * h)
    path_ax.set_aspect("equal", adjustable="box")
    path_ax.set_xlabel("x [mm]")
    path_ax.set_ylabel("y [mm]")
    path_ax.set_title("ball on the plate", fontsize=10)
    path_ax.grid(alpha=0.3)
    path_ax.legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- live recording

class CsvRecorder:
    """Streams records to a CSV file from a writer thread: the control loop only queues.

    ``offer`` never blocks: when the bounded queue is full (the disk stalls) the record is
    dropped and counted.  The file is created new (``O_EXCL``: an existing file, or a
    symlink planted at the path, is never overwritten) by the writer thread, so even a slow
    filesystem does not stall the caller.

    Parameters
    ----------
    path : path of the CSV to create
    fields : sequence of str
        Column names (the record's attributes), in order.
    queue_size : int
        Records that may wait for the writer (at 200 Hz, 8192 are 40 s).

    Attributes
    ----------
    rows : int
        Rows written so far.
    dropped : int
        Records offered while the queue was full.
    error : str
        Why the writer stopped early ("" while all is well).
    """

    def __init__(self, path: str | Path, fields: Sequence[str], queue_size: int = 8192):
        import queue
        import threading

        self.path = Path(path)
        self.fields = tuple(fields)
        self.rows = 0
        self.dropped = 0
        self.error = ""
        self.opened = threading.Event()
        self._queue: "queue.Queue" = queue.Queue(maxsize=int(queue_size))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="balancer-recorder", daemon=True)
        self._thread.start()

    def offer(self, record) -> bool:
        """Queue ``record`` for writing; False (and counted) if the queue is full or closed."""
        import queue

        if self._stop.is_set() or self.error:
            return False
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def stop(self) -> None:
        """Ask the writer to finish what is queued and close the file (returns at once)."""
        self._stop.set()

    @property
    def done(self) -> bool:
        """The writer has closed the file (after :meth:`stop` or an error)."""
        return not self._thread.is_alive()

    def join(self, timeout_s: float | None = None) -> bool:
        self._thread.join(timeout_s)
        return self.done

    def _run(self) -> None:
        import os
        import queue

        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0),
                         0o644)
        except OSError as exc:
            self.error = f"cannot create {self.path}: {exc.strerror or exc}"
            self.opened.set()
            return
        self.opened.set()
        fields = self.fields
        with os.fdopen(fd, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(fields)
            while True:
                try:
                    rec = self._queue.get(timeout=0.05)
                except queue.Empty:
                    if self._stop.is_set():
                        break
                    continue
                try:
                    writer.writerow([getattr(rec, f, "") for f in fields])
                    self.rows += 1
                except (OSError, ValueError) as exc:
                    self.error = f"writing {self.path} failed: {exc}"
                    break


def read_csv(path: str | Path) -> tuple[list, list[tuple[float, float, float]] | None]:
    """Records of a telemetry CSV (``balancer sim --csv``, ``record start``) read back.

    Returns
    -------
    records : list of SimpleNamespace
        One per row, every column as an attribute: numbers as floats (``nan`` kept), the
        rest (``state``, ``present``) as text.
    truth : list of (t, x, y) or None
        The simulator's true position when the file has ``x_true``/``y_true`` columns.

    Raises
    ------
    ValueError
        The file is not a telemetry CSV (no ``t`` column, a row of the wrong length).
    """
    from types import SimpleNamespace

    with Path(path).open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if not header or "t" not in header:
            raise ValueError(f"{path}: not a telemetry CSV (no 't' column in the first line)")
        records = []
        for n, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(header):
                raise ValueError(f"{path}: line {n} has {len(row)} columns, the header {len(header)}")
            values = {}
            for key, text in zip(header, row):
                try:
                    values[key] = float(text)
                except ValueError:
                    values[key] = text
            if not isinstance(values["t"], float):
                raise ValueError(f"{path}: line {n}: t is not a number ({values['t']!r})")
            records.append(SimpleNamespace(**values))
    truth = None
    if records and "x_true" in header and "y_true" in header:
        truth = [(r.t, r.x_true, r.y_true) for r in records]
    return records, truth
