"""What the loop follows at a given moment, read from its trajectory.

The loop reads the reference for the moment its command takes effect (trajectory time
``t_ref``): position and velocity at ``t_ref``, the feedforward acceleration one servo lag
later (``t_ref + ff_lead_s``: the lagged servo then delivers it on time), corrected for the
plate's rotation along the reference and the large angle (:func:`~.model.feedforward_accel`);
and a planned move the ball does not follow is re-planned from the ball
(:class:`~.recovery.Replanner`).  A plain :class:`~.trajectories.Hold` is the same at every
moment: :attr:`LoopReference.fixed` holds it, and the loop reads that without a call.

Units: m, m/s, m/s^2, s.  Plain floats (per-tick path).
"""

from __future__ import annotations

import math

from .model import feedforward_accel
from .trajectories import Hold, Move, Step

__all__ = ["LoopReference", "move_end"]

_NAN = math.nan


def _sampler(trajectory):
    """``t -> (x, y, vx, vy, ax, ay)`` of ``trajectory``: its ``sample`` (every built-in
    :class:`~.trajectories.Trajectory`), or its ``at`` unpacked for a duck-typed one."""
    sample = getattr(trajectory, "sample", None)
    if sample is not None:
        return sample

    def sample(t):
        r = trajectory.at(t)
        return (r.x, r.y, r.vx, r.vy, r.ax, r.ay)
    return sample


def move_end(trajectory):
    """``(x1, y1)`` where a planned single move (:class:`~.trajectories.Step` planned,
    :class:`~.trajectories.Move`) comes to rest, else None."""
    if isinstance(trajectory, Move) or (isinstance(trajectory, Step) and trajectory.planned):
        return (trajectory.x1, trajectory.y1)
    return None


class LoopReference:
    """A trajectory as the loop reads it, tick by tick.

    Parameters
    ----------
    trajectory : Trajectory
        A built-in :class:`~.trajectories.Trajectory`, or anything with ``at(t)`` returning
        a :class:`~.trajectories.Reference`.
    ff_lead_s : float
        How much later than ``t_ref`` the feedforward acceleration is read, s.
    params : RigParams
    model : InverseModel
        For the feedforward's large-angle and plate-rotation corrections.
    replanner : Replanner
        Re-plans a planned single move the ball does not follow.

    Attributes
    ----------
    trajectory : Trajectory
    fixed : tuple of 6 floats or None
        ``(x, y, 0, 0, 0, 0)`` of a plain :class:`~.trajectories.Hold` (at rest, the same
        at every moment), else None.
    sample : callable
        ``t -> (x, y, vx, vy, ax, ay)`` of the trajectory at trajectory time ``t``.
    """

    __slots__ = ("trajectory", "fixed", "ff_lead_s", "params", "model", "replanner",
                 "sample", "_is_hold", "_jerk", "_ahead", "_end")

    def __init__(self, trajectory, ff_lead_s: float, params, model, replanner):
        self.trajectory = trajectory
        self.ff_lead_s = float(ff_lead_s)
        self.params, self.model, self.replanner = params, model, replanner
        self.sample = _sampler(trajectory)
        self.fixed = trajectory.sample(0.0) if type(trajectory) is Hold else None
        # (a Hold's subclass: sampled per tick, but at rest: no feedforward to read later)
        self._is_hold = isinstance(trajectory, Hold)
        self._jerk = getattr(trajectory, "jerk", None)
        # ``ahead(t) -> (x, y, ax, ay, jx, jy)``, where a trajectory offers it (a Circle)
        self._ahead = getattr(trajectory, "ahead", None) if self._jerk is not None else None
        self._end = move_end(trajectory)

    def at(self, t_ref: float, pred, feedback) -> tuple:
        """``(x, y, vx, vy, ax, ay)`` to follow at trajectory time ``t_ref`` (s): position
        and velocity at ``t_ref``, the feedforward acceleration at ``t_ref + ff_lead_s``.

        Parameters
        ----------
        t_ref : float
            Trajectory time of the moment the command takes effect, s.
        pred : tuple of 4 floats
            ``(x, vx, y, vy)`` predicted for that moment, m and m/s (for the re-planner).
        feedback : tuple of 2 floats
            The controller's last ``p + d`` per axis, m/s^2 (for the re-planner).
        """
        sample = self.sample
        rx, ry, rvx, rvy, ax, ay = sample(t_ref)
        if self._is_hold:
            return rx, ry, rvx, rvy, ax, ay
        t_ff = t_ref + self.ff_lead_s
        ahead = self._ahead
        if ahead is not None:
            # (position, acceleration and jerk in one call: a Circle's ``ahead``)
            fx, fy, ax, ay, jx, jy = ahead(t_ff)
            ax, ay = feedforward_accel(fx, fy, ax, ay, jx, jy, self.params, self.model)
        else:
            fx, fy, _fvx, _fvy, ax, ay = sample(t_ff)
            if self._jerk is not None:
                # the plate turns along the reference: ask for what the rotation takes
                # away, through the exact (large-angle) inverse (model.feedforward_accel)
                jx, jy = self._jerk(t_ff)
                ax, ay = feedforward_accel(fx, fy, ax, ay, jx, jy, self.params, self.model)
        if self._end is not None:
            # a move the ball does not follow is re-planned from the ball, slower
            over = self.replanner.command(t_ref, self.ff_lead_s, pred,
                                          (rx, ry, rvx, rvy, ax, ay), self._end, feedback)
            if over is not None:
                rx, ry, rvx, rvy, ax, ay, jx, jy = over
                ax, ay = feedforward_accel(rx, ry, ax, ay, jx, jy, self.params, self.model)
        return rx, ry, rvx, rvy, ax, ay

    def position(self, t: float) -> tuple[float, float]:
        """The reference position at trajectory time ``t`` (s, not previewed), m; (NaN, NaN)
        if the trajectory fails (a broken user trajectory must not stop telemetry)."""
        r = self.fixed
        if r is not None:
            return r[0], r[1]
        try:
            r = self.sample(t)
            return r[0], r[1]
        except Exception:  # pragma: no cover - a user trajectory's bug
            return _NAN, _NAN
