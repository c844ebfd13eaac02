"""The simulated world of each scenario: where the ball starts, what kicks it, for how long.

What the daemon is asked to follow in that world (its trajectory) is the daemon's side, in
:mod:`balancer_daemon.simulation`; the simulator never imports the controller side.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["World", "WORLDS", "STEP_TIME_S", "STEP_TARGET_M"]

#: The step scenario's target jumps at this time...
STEP_TIME_S = 1.0
#: ... to this point (m).
STEP_TARGET_M = (0.030, 0.0)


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
    period_s : float or None
        Period of the trajectory the scenario is scored on (tracking after one period).
    """

    name: str
    duration_s: float
    initial: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    kicks: tuple[tuple[float, float, float], ...] = ()
    period_s: float | None = None


WORLDS: dict[str, World] = {
    "step": World("step", 4.0),
    "hold": World("hold", 4.0, initial=(0.020, -0.015, 0.02, -0.01)),
    "circle": World("circle", 7.0, period_s=3.0),
    "figure8": World("figure8", 9.0, period_s=4.0),
    "square": World("square", 10.0, period_s=4.0),
    "disturbance": World("disturbance", 6.0, kicks=((2.0, 0.1, 0.0), (4.0, 0.1, 0.0))),
}
