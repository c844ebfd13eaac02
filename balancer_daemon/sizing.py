r"""Scenarios and moves a user can size, checked against the plate and the rig's limits.

``balancer sim --scenario step --amplitude-mm 80``, ``--radius-mm``/``--period-s`` for the
circle, ``--side-mm`` for the square, ``--size-mm`` for the figure eight, and ``balancer run
--target X,Y`` / ``--waypoints "X,Y X,Y ..."`` go through here.  A size that does not fit
is refused with one line that says what would (:class:`~.errors.UsageError`):

* on the plate: every point of the reference within ``limits.x_max - r_ball`` of the
  centre on each axis (the ball's edge stays on the grid);
* fast enough: a periodic shape's peak acceleration and jerk within the planning limits
  (:func:`~.trajectories.planning_limits`): a circle of radius ``R`` and angular rate
  ``w`` needs ``R w^2 <= A`` and ``R w^3 <= J``, so its period is at least
  ``2 pi max(sqrt(R / A), (R / J)^(1/3))``; a figure eight ``x = a sin wt``,
  ``y = a/2 sin 2wt`` needs ``2 a w^2 <= A`` and ``4 a w^3 <= J``; a square's edge takes at
  least the planned rest-to-rest time of its side.

Steps and waypoints are planned moves (:class:`~.trajectories.Move`): they are within the
limits by construction, so only their extent is checked.

The sized scenario is a new registry :class:`~.sim.scenarios.Scenario` (same scoring): a
sized step runs from ``-A/2`` to ``+A/2`` along x, with the ball starting at ``-A/2``.
"""

from __future__ import annotations

import dataclasses
import math

from . import planner as P
from . import trajectories as TR
from .errors import UsageError
from .sim.scenarios import Scenario, TrajectorySpec, get_scenario
from .trajectories import reach_m

__all__ = ["size_scenario", "size_options", "reach_m", "parse_point_mm", "parse_points_mm", "waypoint_trajectory",
           "SETTLE_AFTER_S", "START_DELAY_S"]

#: A sized step's run lasts at least this long after its planned move ends, s.
SETTLE_AFTER_S = 2.0
#: ``balancer run --target/--waypoints``: the first move starts this long after the run (the
#: ball is caught and centred first), s.
START_DELAY_S = 2.0


def _positive(name: str, value) -> float:
    v = float(value)
    if not (v > 0.0 and math.isfinite(v)):
        raise UsageError(f"{name} must be a number > 0, got {value}")
    return v


def _fits(what: str, extent_m: float, cfg) -> None:
    reach = reach_m(cfg)
    if extent_m > reach * (1.0 + 1e-12):
        raise UsageError(f"{what} does not fit on the plate: it reaches {extent_m * 1e3:.1f} mm "
                         f"from the centre, at most {reach * 1e3:.1f} mm (limits.x_max - "
                         "rig.r_ball)")


def size_scenario(scenario, cfg, amplitude_m=None, radius_m=None, side_m=None, size_m=None,
                  period_s=None) -> tuple[Scenario, list[str]]:
    """The registry entry ``scenario`` resized; returns ``(scenario, notes)``.

    Parameters
    ----------
    scenario : Scenario or str
    cfg : Config
    amplitude_m : float, optional
        Step length (step), m.
    radius_m, side_m, size_m : float, optional
        Circle radius, square side, figure-eight half-width, m.
    period_s : float, optional
        Period of a circle, square or figure eight, s.

    Raises
    ------
    UsageError
        A size for another scenario, off the plate, or faster than the limits allow.
    """
    sc = get_scenario(scenario)
    kind = sc.trajectory.kind
    args = dict(sc.trajectory.args)
    world = sc.world
    given = {k: v for k, v in (("--amplitude-mm", amplitude_m), ("--radius-mm", radius_m),
                               ("--side-mm", side_m), ("--size-mm", size_m),
                               ("--period-s", period_s)) if v is not None}
    if not given:
        return sc, []
    accepts = {"Step": {"--amplitude-mm"}, "Circle": {"--radius-mm", "--period-s"},
               "Square": {"--side-mm", "--period-s"},
               "Figure8": {"--size-mm", "--period-s"}}.get(kind, set())
    wrong = sorted(set(given) - accepts)
    if wrong:
        ok = ", ".join(sorted(accepts)) or "no size option"
        raise UsageError(f"{', '.join(wrong)} does not apply to the {sc.name} scenario "
                         f"(it takes {ok})")
    lim = TR.planning_limits(cfg)
    notes: list[str] = []
    if kind == "Step":
        A = _positive("--amplitude-mm", amplitude_m)
        _fits(f"a {A * 1e3:g} mm step", A / 2, cfg)
        args.update(x0=-A / 2, y0=0.0, x1=A / 2, y1=0.0, limits=TR.RIG_LIMITS)
        args.pop("shape_s", None)
        T = P.min_move_time_s(A, lim)
        world = dataclasses.replace(world, initial=(-A / 2, 0.0, 0.0, 0.0),
                                    duration_s=max(world.duration_s,
                                                   args["t_step_s"] + T + SETTLE_AFTER_S))
        notes.append(f"step {-A / 2 * 1e3:g} -> {A / 2 * 1e3:g} mm: planned move of {T:.3f} s "
                     f"({lim.accel_m_s2:.3g} m/s^2, {lim.jerk_m_s3:.3g} m/s^3)")
    else:
        period = _positive("--period-s", period_s) if period_s is not None else args["period_s"]
        if kind == "Circle":
            R = _positive("--radius-mm", radius_m) if radius_m is not None else args["radius_m"]
            _fits(f"a circle of radius {R * 1e3:g} mm", R, cfg)
            # R w^2 <= A, R w^3 <= J
            p_min = 2.0 * math.pi * max(math.sqrt(R / lim.accel_m_s2),
                                        (R / lim.jerk_m_s3) ** (1.0 / 3.0))
            _fast_enough(f"a circle of radius {R * 1e3:g} mm", period, p_min)
            args.update(radius_m=R, period_s=period)
        elif kind == "Figure8":
            a = _positive("--size-mm", size_m) if size_m is not None else args["size_m"]
            _fits(f"a figure eight of size {a * 1e3:g} mm", a, cfg)
            # y = a/2 sin 2wt: 2 a w^2 <= A, 4 a w^3 <= J
            p_min = 2.0 * math.pi * max(math.sqrt(2.0 * a / lim.accel_m_s2),
                                        (4.0 * a / lim.jerk_m_s3) ** (1.0 / 3.0))
            _fast_enough(f"a figure eight of size {a * 1e3:g} mm", period, p_min)
            args.update(size_m=a, period_s=period)
        else:  # Square
            S = _positive("--side-mm", side_m) if side_m is not None else args["side_m"]
            _fits(f"a square of side {S * 1e3:g} mm", S / 2, cfg)
            p_min = 4.0 * P.min_move_time_s(S, lim)
            _fast_enough(f"a square of side {S * 1e3:g} mm", period, p_min)
            args.update(side_m=S, period_s=period, limits=TR.RIG_LIMITS)
        world = dataclasses.replace(world, duration_s=max(world.duration_s, 2.0 * period + 1.0))
        notes.append(f"{sc.name}: " + ", ".join(f"{k} {v:g}" for k, v in args.items()
                                                 if isinstance(v, float)))
    return Scenario(world, TrajectorySpec(kind, args), sc.scoring), notes


def size_options(args) -> dict:
    """The keyword arguments of :func:`size_scenario` from the CLI's options (mm -> m)."""
    mm = lambda v: None if v is None else v * 1e-3  # noqa: E731
    return dict(amplitude_m=mm(getattr(args, "amplitude_mm", None)),
                radius_m=mm(getattr(args, "radius_mm", None)),
                side_m=mm(getattr(args, "side_mm", None)),
                size_m=mm(getattr(args, "size_mm", None)),
                period_s=getattr(args, "period_s", None))


def _fast_enough(what: str, period_s: float, p_min: float) -> None:
    if period_s < p_min * (1.0 - 1e-12):
        raise UsageError(f"{what} with a period of {period_s:g} s is faster than the rig can "
                         f"follow within its limits: the period must be at least {p_min:.3f} s")


# --------------------------------------------------------------------------- run --target

def parse_point_mm(text: str, what: str = "--target") -> tuple[float, float]:
    """``"X,Y"`` in mm -> ``(x, y)`` in m; UsageError on anything else."""
    parts = str(text).replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = (float(p) for p in parts)
    except ValueError:
        raise UsageError(f"{what} takes X,Y in mm (e.g. 20,-10), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise UsageError(f"{what} must be finite, got {text!r}")
    return x * 1e-3, y * 1e-3


def parse_points_mm(text: str) -> list[tuple[float, float]]:
    """``"X,Y X,Y ..."`` (space or ``;`` separated, mm) -> list of ``(x, y)`` in m."""
    items = [s for s in str(text).replace(";", " ").split() if s]
    if not items:
        raise UsageError("--waypoints takes points X,Y in mm separated by spaces, got nothing")
    return [parse_point_mm(s, "--waypoints") for s in items]


def waypoint_trajectory(cfg, points, dwell_s: float = 0.0, loop: bool = False,
                        start=(0.0, 0.0), t_start_s: float = START_DELAY_S) -> TR.Waypoints:
    """Planned moves through ``points`` (m) on the rig of ``cfg``, checked on the plate."""
    for x, y in points:
        _fits(f"the point ({x * 1e3:g}, {y * 1e3:g}) mm", max(abs(x), abs(y)), cfg)
    if not (dwell_s >= 0.0 and math.isfinite(dwell_s)):
        raise UsageError(f"--dwell-s must be >= 0 s, got {dwell_s}")
    return TR.Waypoints(points, TR.planning_limits(cfg), t_start_s=t_start_s, dwell_s=dwell_s,
                        start=start, loop=loop)
