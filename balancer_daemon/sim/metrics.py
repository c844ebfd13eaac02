"""Scoring a run from the simulator's TRUE ball position (never the estimate).

Each function takes parallel sequences: ``t`` (s), true ``x``/``y`` (m) and reference
``rx``/``ry`` (m), one sample per control tick.  Results are in the units their names say.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

__all__ = ["settling_time", "overshoot_pct", "rms_distance_mm", "max_distance_mm", "step_band_m",
           "score_truth", "SCORINGS", "HOLD_BAND_M", "KICK_BAND_M", "STEADY_WINDOW_S"]

#: Settling band of the hold scenario (the ball released off-centre), m.
HOLD_BAND_M = 0.001
#: Band within which the ball counts as resettled after a kick, m.
KICK_BAND_M = 0.002
#: The steady-state RMS is taken over the last this-many seconds of a run.
STEADY_WINDOW_S = 1.0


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


# --------------------------------------------------------------------------- scorings
# Each scoring fills its figures into ``out`` from the truth ``(t, x, y)`` and reference
# ``(rx, ry)`` of a run of ``scenario`` (a :class:`~balancer_daemon.sim.scenarios.Scenario`).

def _num(v: float):
    return None if not math.isfinite(v) else v


def _score_step(out: dict, scenario, t, x, y, rx, ry) -> None:
    a = scenario.trajectory.args
    t_step, start, target = a["t_step_s"], (a["x0"], a["y0"]), (a["x1"], a["y1"])
    band = step_band_m(math.hypot(target[0] - start[0], target[1] - start[1]))
    out["settling_time_s"] = _num(settling_time(t, x, y, target, t_step, band))
    out["overshoot_pct"] = overshoot_pct(t, x, y, start, target, t_step)
    out["max_deviation_mm"] = max_distance_mm(t, x, y, rx, ry, t_step)


def _score_tracking(out: dict, scenario, t, x, y, rx, ry) -> None:
    # scored after one period: the first lap includes catching up with the reference
    period = scenario.period_s
    out["tracking_rms_mm"] = rms_distance_mm(t, x, y, rx, ry, period)
    out["max_deviation_mm"] = max_distance_mm(t, x, y, rx, ry, period)


def _score_hold(out: dict, scenario, t, x, y, rx, ry) -> None:
    out["max_deviation_mm"] = max_distance_mm(t, x, y, rx, ry, 0.0)
    out["settling_time_s"] = _num(settling_time(t, x, y, (rx[-1], ry[-1]), 0.0, HOLD_BAND_M))


def _score_kicks(out: dict, scenario, t, x, y, rx, ry) -> None:
    kicks = scenario.kicks
    final = (rx[-1], ry[-1])
    out["max_deviation_mm"] = max_distance_mm(t, x, y, rx, ry, kicks[0][0])
    resettle = []
    for i, (tk, _dvx, _dvy) in enumerate(kicks):
        # each kick's window ends at the next kick
        t_end = kicks[i + 1][0] if i + 1 < len(kicks) else math.inf
        window = [(ti, xi, yi) for ti, xi, yi in zip(t, x, y) if ti < t_end]
        resettle.append(_num(settling_time([w[0] for w in window], [w[1] for w in window],
                                           [w[2] for w in window], final, tk, KICK_BAND_M)))
    out["kick_resettle_s"] = resettle


#: ``{scoring name: function(out, scenario, t, x, y, rx, ry)}``; a scenario names one.
SCORINGS: dict[str, Callable[..., None]] = {
    "step": _score_step,
    "tracking": _score_tracking,
    "hold": _score_hold,
    "kicks": _score_kicks,
}


def score_truth(scenario, truth: Sequence[tuple[float, float, float]],
                refs: Sequence[tuple[float, float]]) -> dict:
    """The truth-based figures of one run (s, %, mm as their names say).

    Parameters
    ----------
    scenario : Scenario
        The registry entry; its ``scoring`` picks the figures.
    truth : sequence of (t_s, x_m, y_m)
        The simulator's true ball position, one per control tick.
    refs : sequence of (x_ref_m, y_ref_m)
        The reference at the same ticks.

    Returns
    -------
    dict
        ``settling_time_s``, ``overshoot_pct``, ``steady_state_rms_mm``,
        ``tracking_rms_mm``, ``max_deviation_mm`` (None where the scoring has no such
        figure), and ``kick_resettle_s`` for the ``kicks`` scoring.
    """
    out = {"settling_time_s": None, "overshoot_pct": None, "steady_state_rms_mm": None,
           "tracking_rms_mm": None, "max_deviation_mm": None}
    if not truth:
        return out
    t = [s[0] for s in truth]
    x = [s[1] for s in truth]
    y = [s[2] for s in truth]
    rx = [r[0] for r in refs]
    ry = [r[1] for r in refs]
    SCORINGS[scenario.scoring](out, scenario, t, x, y, rx, ry)
    out["steady_state_rms_mm"] = rms_distance_mm(t, x, y, rx, ry, t[-1] - STEADY_WINDOW_S)
    return out
