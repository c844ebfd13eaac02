"""The scenario registry: one entry per scenario, naming its world, trajectory and scoring.

A scenario is what the simulated rig starts from (:class:`World`: initial ball state,
kicks, length of a run), what the daemon is asked to follow (a :class:`TrajectorySpec`:
the name of a class in :mod:`balancer_daemon.trajectories` and its arguments) and how a
run is scored (the name of a scoring in :mod:`balancer_daemon.sim.metrics`).

The registry lives here, on the simulator's side, as plain data: the simulator never
imports the controller side, so the trajectory is named, not built.  The composition roots
(``cli``, ``simulation``, ``daemon``) read the registry and build the trajectory with
:func:`balancer_daemon.trajectories.build`.

Adding a scenario is one :data:`SCENARIOS` entry (plus its trajectory class if it needs a
new shape); the CLI's ``--scenario`` choices are the registry's keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = ["World", "TrajectorySpec", "Scenario", "SCENARIOS", "scenario_names",
           "get_scenario", "STEP_TIME_S", "STEP_TARGET_M"]

#: The step scenario's target jumps at this time...
STEP_TIME_S = 1.0
#: ... to this point (m).
STEP_TARGET_M = (0.030, 0.0)
#: Minimum-jerk shaping of a step that is not planned (``shape_s`` without ``limits``): a
#: shorter min-jerk move asks for more servo slew than the rig can follow and the ball lands
#: short.  The registry's step is planned instead (``limits="rig"``: the time-optimal move
#: within this rig's planning limits, docs/MOTION.md).
STEP_SHAPE_S = 0.50


@dataclass(frozen=True)
class World:
    """One scenario's physical set-up.

    Attributes
    ----------
    name : str
    duration_s : float
        Default length of a run, s.
    initial : tuple of 4 floats
        Ball position (m) and velocity relative to the plate (m/s): x, y, vx, vy.
    kicks : tuple of (t_s, dvx, dvy)
        Instantaneous velocity changes (m/s), a finger flicking the ball.
    """

    name: str
    duration_s: float
    initial: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    kicks: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class TrajectorySpec:
    """A trajectory by name: ``kind`` is a class of :mod:`balancer_daemon.trajectories`,
    ``args`` its keyword arguments (SI units, as the class documents them)."""

    kind: str
    args: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """One registry entry.

    Attributes
    ----------
    world : World
        The simulated rig's set-up.
    trajectory : TrajectorySpec
        What the daemon follows.
    scoring : str
        The scoring of :mod:`balancer_daemon.sim.metrics` (``step``, ``hold``,
        ``tracking``, ``kicks``) applied to the run's true ball position.
    """

    world: World
    trajectory: TrajectorySpec
    scoring: str

    @property
    def name(self) -> str:
        return self.world.name

    @property
    def duration_s(self) -> float:
        return self.world.duration_s

    @property
    def kicks(self) -> tuple[tuple[float, float, float], ...]:
        return self.world.kicks

    @property
    def period_s(self) -> float | None:
        """The trajectory's period, s (None for a non-periodic one)."""
        return self.trajectory.args.get("period_s")


def _entry(world: World, kind: str, scoring: str, **args: Any) -> tuple[str, Scenario]:
    return world.name, Scenario(world, TrajectorySpec(kind, args), scoring)


SCENARIOS: dict[str, Scenario] = dict([
    _entry(World("step", 4.0), "Step", "step", t_step_s=STEP_TIME_S, x0=0.0, y0=0.0,
           x1=STEP_TARGET_M[0], y1=STEP_TARGET_M[1], limits="rig"),
    _entry(World("hold", 4.0, initial=(0.020, -0.015, 0.02, -0.01)), "Hold", "hold",
           x=0.0, y=0.0),
    _entry(World("circle", 7.0), "Circle", "tracking",
           radius_m=0.025, period_s=3.0),
    _entry(World("figure8", 9.0), "Figure8", "tracking",
           size_m=0.025, period_s=4.0),
    _entry(World("square", 10.0), "Square", "tracking",
           side_m=0.040, period_s=4.0, limits="rig"),
    _entry(World("disturbance", 6.0, kicks=((2.0, 0.1, 0.0), (4.0, 0.1, 0.0))), "Hold", "kicks",
           x=0.0, y=0.0),
])


def scenario_names() -> tuple[str, ...]:
    """The registered scenario names, in registry order (the CLI's choices)."""
    return tuple(SCENARIOS)


def get_scenario(scenario: "Scenario | str") -> Scenario:
    """A registry entry by name (an entry is returned as it is)."""
    return SCENARIOS[scenario] if isinstance(scenario, str) else scenario
