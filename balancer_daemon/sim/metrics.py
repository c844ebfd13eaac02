"""Scoring a run from the simulator's TRUE ball position (never the estimate).

Each function takes parallel sequences: ``t`` (s), true ``x``/``y`` (m) and reference
``rx``/``ry`` (m), one sample per control tick.  Results are in the units their names say.
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["settling_time", "overshoot_pct", "rms_distance_mm", "max_distance_mm", "step_band_m"]


def step_band_m(step_m: float) -> float:
    """Settling band of a step: max(2 % of the step, 1 mm)."""
    return max(0.02 * abs(step_m), 0.001)


def _dist(x: float, y: float, tx: float, ty: float) -> float:
    return math.hypot(x - tx, y - ty)


def settling_time(t: Sequence[float], x: Sequence[float], y: Sequence[float], target: tuple[float, float],
                  t_start: float, band_m: float) -> float:
    """Time from ``t_start`` until the distance to ``target`` stays within ``band_m``.

    Returns ``inf`` when the ball is outside the band at the last sample (never settled).
    """
    last_out = None
    for ti, xi, yi in zip(t, x, y):
        if ti < t_start:
            continue
        if not _dist(xi, yi, *target) <= band_m:
            last_out = ti
    if last_out is None:
        return 0.0
    if last_out >= t[-1]:
        return math.inf
    # the first sample after the last excursion is when it settled
    after = [ti for ti in t if ti > last_out]
    return after[0] - t_start


def overshoot_pct(t: Sequence[float], x: Sequence[float], y: Sequence[float], start: tuple[float, float],
                  target: tuple[float, float], t_start: float) -> float:
    """Largest excursion past the target along the step direction, % of the step (>= 0)."""
    dx, dy = target[0] - start[0], target[1] - start[1]
    step = math.hypot(dx, dy)
    if step == 0.0:
        return 0.0
    ux, uy = dx / step, dy / step
    worst = 0.0
    for ti, xi, yi in zip(t, x, y):
        if ti < t_start:
            continue
        past = (xi - target[0]) * ux + (yi - target[1]) * uy
        worst = max(worst, past)
    return 100.0 * worst / step


def rms_distance_mm(t: Sequence[float], x: Sequence[float], y: Sequence[float], rx: Sequence[float],
                    ry: Sequence[float], t_from: float, t_to: float = math.inf) -> float:
    """RMS distance between ball and reference over ``[t_from, t_to]``, mm."""
    acc, n = 0.0, 0
    for ti, xi, yi, a, b in zip(t, x, y, rx, ry):
        if t_from <= ti <= t_to:
            acc += (xi - a) ** 2 + (yi - b) ** 2
            n += 1
    return 1e3 * math.sqrt(acc / n) if n else math.nan


def max_distance_mm(t: Sequence[float], x: Sequence[float], y: Sequence[float], rx: Sequence[float],
                    ry: Sequence[float], t_from: float, t_to: float = math.inf) -> float:
    """Largest distance between ball and reference over ``[t_from, t_to]``, mm."""
    worst = math.nan
    for ti, xi, yi, a, b in zip(t, x, y, rx, ry):
        if t_from <= ti <= t_to:
            d = _dist(xi, yi, a, b)
            worst = d if math.isnan(worst) else max(worst, d)
    return 1e3 * worst
