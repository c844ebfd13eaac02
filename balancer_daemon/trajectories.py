r"""Reference trajectories for the ball: position, velocity and acceleration, analytically.

Every trajectory has ``at(t) -> Reference`` with ``t`` in seconds from the trajectory's
start.  Times before 0 (and a non-finite ``t``) give the ``t = 0`` value, so a trajectory
can be installed a little before it starts.  Derivatives are exact (no finite differences):
the controller's feedforward uses ``r''`` through the inverse model and its derivative term
compares ``r'`` with the estimated velocity, so they must be consistent with ``r``.

Shapes
------
``Hold(x, y)``
    A fixed point.
``Step(t_step_s, x0, y0, x1, y1, shape_s=0.0)``
    From ``(x0, y0)`` to ``(x1, y1)`` at ``t_step_s``.  With ``shape_s > 0`` the transition
    is the minimum-jerk (quintic) rest-to-rest profile over ``shape_s`` seconds,

        s(u) = 10 u^3 - 15 u^4 + 6 u^5,   u = (t - t_step) / shape_s in [0, 1],

    whose peak acceleration is ``10 / sqrt(3) * D / shape_s^2 ~ 5.77 D / shape_s^2`` for a
    distance ``D`` (keep it well under the rig's ``g``-limited maximum,
    :attr:`~balancer_daemon.model.RigLimits.accel_max_m_s2`).  With ``shape_s = 0`` the reference
    jumps (its velocity and acceleration stay 0: a hard step's derivative is not usable).
``Circle(radius_m, period_s, cx=0.0, cy=0.0)``
    Counter-clockwise, starting at ``(cx + radius, cy)``.
``Figure8(size_m, period_s)``
    The 1:2 Lissajous ``x = size sin(w t)``, ``y = size/2 sin(2 w t)`` (``w = 2 pi /
    period``): spans ``[-size, size]`` in x and ``[-size/2, size/2]`` in y, starts at the
    centre.
``Square(side_m, period_s)``
    Centred on the origin, corners at ``(+-side/2, +-side/2)``, starting at the corner
    ``(-side/2, -side/2)`` and going counter-clockwise; each edge takes ``period/4`` as a
    minimum-jerk rest-to-rest move, so ``r''`` stays bounded (the ball stops at each corner).

``Move(t_start_s, x0, y0, x1, y1, limits, ...)``
    A planned move (:mod:`.planner`): the fastest within ``limits`` (per-axis acceleration
    and jerk), or a given duration.  From rest it is a straight line; from a moving state
    (re-targeting, :func:`retarget`) each axis is planned on its own.
``Waypoints(points, limits, ...)``
    Planned rest-to-rest moves through a list of points, with an optional dwell at each
    and an optional loop.

:func:`planning_limits` turns the rig's limits (:class:`~.model.RigLimits`) into the
limits planned moves use, keeping a margin for the feedback; :func:`min_move_time_s` is the
least time of a rest-to-rest move on the configured rig.

Units: m, m/s, m/s^2, s.  Pure floats, no numpy: ``at`` is called every control tick.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from . import planner as P

__all__ = ["Reference", "Trajectory", "Hold", "Step", "Circle", "Figure8", "Square",
           "min_jerk", "MIN_JERK_PEAK_ACCEL", "Move", "Waypoints", "retarget",
           "planning_limits", "reach_m", "min_move_time_s", "ACCEL_MARGIN", "RATE_MARGIN",
           "build", "kinds", "RIG_LIMITS"]

#: Fraction of the rig's acceleration limit a planned move may use: the rest is the
#: feedback's authority (docs/MOTION.md, "Margins").
ACCEL_MARGIN = 0.80
#: Fraction of the servo rate the servo can follow (PWM hold and lag) that a planned move's
#: feedforward may ask for, friction feedforward included.
RATE_MARGIN = 0.80

#: Peak of ``s''(u)`` of the minimum-jerk profile: ``10/sqrt(3)`` (at ``u = 1/2 -+ sqrt(3)/6``).
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class Reference:
    """Where the ball should be at one instant.

    Attributes
    ----------
    x, y : float
        Position, m.
    vx, vy : float
        Velocity, m/s.
    ax, ay : float
        Acceleration, m/s^2.
    """

    x: float
    y: float
    vx: float
    vy: float
    ax: float
    ay: float


class Trajectory:
    """Base class: subclasses implement :meth:`at`.

    Every subclass is known by its class name to :func:`build`, which is how a scenario of
    :mod:`balancer_daemon.sim.scenarios` names its trajectory.
    """

    __slots__ = ()
    _kinds: dict[str, type["Trajectory"]] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        Trajectory._kinds[cls.__name__] = cls

    def at(self, t: float) -> Reference:  # pragma: no cover - interface
        """Reference at ``t`` seconds from the start."""
        raise NotImplementedError

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        """``at(t)`` as a plain tuple ``(x, y, vx, vy, ax, ay)``: what the control loop reads
        every tick (building a frozen :class:`Reference` costs more than the maths)."""
        r = self.at(t)
        return (r.x, r.y, r.vx, r.vy, r.ax, r.ay)

    def jerk(self, t: float) -> tuple[float, float]:
        """The jerk ``(jx, jy)`` at ``t`` (m/s^3): by default a central difference of the
        acceleration over ``+-JERK_STEP_S`` (shapes with a closed form override it).  The
        feedforward uses it for the plate's rotation rate along the reference."""
        h = JERK_STEP_S
        a, b = self.sample(t + h), self.sample(t - h)
        return ((a[4] - b[4]) / (2.0 * h), (a[5] - b[5]) / (2.0 * h))


#: Half-step of the default numerical jerk, s.
JERK_STEP_S = 1e-4


def min_jerk(u: float) -> tuple[float, float, float]:
    """Minimum-jerk profile and its derivatives in normalised time ``u`` (clamped to [0, 1]).

    Returns
    -------
    (s, ds/du, d2s/du2)
        ``s`` goes from 0 to 1; both derivatives vanish at the ends.
    """
    if not u > 0.0:          # also catches NaN
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    # s = 10u^3 - 15u^4 + 6u^5 ; s' = 30u^2 (1-u)^2 ; s'' = 60u (1 - 3u + 2u^2)
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) * (1.0 - u)
    dds = 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u))
    return s, ds, dds


_INF = math.inf
_sin, _cos = math.sin, math.cos


def _clean_time(t: float) -> float:
    # before the start, and garbage (NaN, +-inf), -> the t = 0 value (inlined, as
    # ``t if 0.0 < t < _INF else 0.0``, in the per-tick ``sample`` and ``jerk``)
    return t if 0.0 < t < _INF else 0.0


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


class Hold(Trajectory):
    """Stay at ``(x, y)`` (m)."""

    __slots__ = ("x", "y", "_ref", "_sample")

    def __init__(self, x: float = 0.0, y: float = 0.0):
        self.x = _check_finite("x", x)
        self.y = _check_finite("y", y)
        # one shared immutable instance: Hold.at is on the per-tick path
        self._sample = (self.x, self.y, 0.0, 0.0, 0.0, 0.0)
        self._ref = Reference(*self._sample)

    def at(self, t: float) -> Reference:
        return self._ref

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        return self._sample

    def jerk(self, t: float) -> tuple[float, float]:
        return (0.0, 0.0)

    def __repr__(self) -> str:
        return f"Hold({self.x!r}, {self.y!r})"


class Step(Trajectory):
    """Step from ``(x0, y0)`` to ``(x1, y1)`` (m) at ``t_step_s`` (s), optionally min-jerk shaped.

    Parameters
    ----------
    t_step_s : float
        When the move starts, s from the trajectory's start (>= 0).
    x0, y0, x1, y1 : float
        Start and end points, m.
    shape_s : float
        Without ``limits``: duration of the minimum-jerk transition, s; 0 is a hard step.
        With ``limits``: 0 for the fastest planned move, or its exact duration.
    limits : planner.MoveLimits, optional
        Plan the transition (:class:`Move`, time-optimal within these per-axis limits)
        instead of the minimum-jerk shape; ``shape_s`` is then the planned duration.
    """

    __slots__ = ("t_step_s", "x0", "y0", "x1", "y1", "shape_s", "_before", "_after",
                 "_before_s", "_after_s", "_move")

    def __init__(self, t_step_s: float, x0: float, y0: float, x1: float, y1: float,
                 shape_s: float = 0.0, limits: P.MoveLimits | None = None):
        self.t_step_s = _check_finite("t_step_s", t_step_s)
        self.x0 = _check_finite("x0", x0)
        self.y0 = _check_finite("y0", y0)
        self.x1 = _check_finite("x1", x1)
        self.y1 = _check_finite("y1", y1)
        self.shape_s = _check_finite("shape_s", shape_s)
        if self.shape_s < 0.0:
            raise ValueError(f"shape_s must be >= 0, got {shape_s!r}")
        self._before_s = (self.x0, self.y0, 0.0, 0.0, 0.0, 0.0)
        self._after_s = (self.x1, self.y1, 0.0, 0.0, 0.0, 0.0)
        self._before = Reference(*self._before_s)
        self._after = Reference(*self._after_s)
        self._move = None
        if limits is not None:
            self._move = Move(self.t_step_s, self.x0, self.y0, self.x1, self.y1, limits,
                              duration_s=self.shape_s if self.shape_s > 0.0 else None)
            self.shape_s = self._move.duration_s

    @property
    def planned(self) -> bool:
        """The transition is a planned (time-optimal) move, not the minimum-jerk shape."""
        return self._move is not None

    @property
    def peak_accel_m_s2(self) -> float:
        """Largest ``|r''|`` of the shaped transition, m/s^2 (inf for a hard step)."""
        if self._move is not None:
            return math.hypot(self._move.px.peak_accel_m_s2(), self._move.py.peak_accel_m_s2())
        d = math.hypot(self.x1 - self.x0, self.y1 - self.y0)
        if d == 0.0:
            return 0.0
        if self.shape_s == 0.0:
            return math.inf
        return MIN_JERK_PEAK_ACCEL * d / self.shape_s ** 2

    def jerk(self, t: float) -> tuple[float, float]:
        if self._move is not None:
            return self._move.jerk(t)
        return Trajectory.jerk(self, t)

    def at(self, t: float) -> Reference:
        tau = _clean_time(t) - self.t_step_s
        if tau < 0.0:
            return self._before
        if self.shape_s == 0.0 or tau >= self.shape_s:
            return self._after
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        tau = (t if 0.0 < t < _INF else 0.0) - self.t_step_s
        if tau < 0.0:
            return self._before_s
        T = self.shape_s
        if T == 0.0 or tau >= T:
            return self._after_s
        if self._move is not None:
            return self._move.sample(t)
        s, ds, dds = min_jerk(tau / T)
        dx, dy = self.x1 - self.x0, self.y1 - self.y0
        k1, k2 = ds / T, dds / (T * T)
        return (self.x0 + dx * s, self.y0 + dy * s, dx * k1, dy * k1, dx * k2, dy * k2)

    def __repr__(self) -> str:
        return (f"Step({self.t_step_s!r}, {self.x0!r}, {self.y0!r}, {self.x1!r}, {self.y1!r}, "
                f"shape_s={self.shape_s!r}{', planned' if self._move is not None else ''})")


class Circle(Trajectory):
    """Circle of ``radius_m`` (m) around ``(cx, cy)``, one turn per ``period_s`` (s)."""

    __slots__ = ("radius_m", "period_s", "cx", "cy", "_w", "_rw", "_rw2", "_rw3")

    def __init__(self, radius_m: float, period_s: float, cx: float = 0.0, cy: float = 0.0):
        self.radius_m = _check_finite("radius_m", radius_m)
        self.period_s = _check_positive("period_s", period_s)
        self.cx = _check_finite("cx", cx)
        self.cy = _check_finite("cy", cy)
        w = self._w = _TWO_PI / self.period_s
        # R w, R w^2, R w^3 (the same products the formulas below would form per call)
        r = self.radius_m
        self._rw, self._rw2, self._rw3 = r * w, r * w * w, r * w * w * w

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        th = self._w * (t if 0.0 < t < _INF else 0.0)
        c, s = _cos(th), _sin(th)
        r, rw, rw2 = self.radius_m, self._rw, self._rw2
        # r = c + R (cos wt, sin wt); r' = R w (-sin, cos); r'' = -R w^2 (cos, sin)
        return (self.cx + r * c, self.cy + r * s, -rw * s, rw * c, -rw2 * c, -rw2 * s)

    def jerk(self, t: float) -> tuple[float, float]:
        th = self._w * (t if 0.0 < t < _INF else 0.0)
        rw3 = self._rw3
        # jerk = R w^3 (sin wt, -cos wt)
        return (rw3 * _sin(th), -rw3 * _cos(th))

    def ahead(self, t: float) -> tuple[float, float, float, float, float, float]:
        """``(x, y, ax, ay, jx, jy)`` at ``t``: :meth:`sample`'s position and acceleration and
        :meth:`jerk` from one ``cos``/``sin`` (what the loop's feedforward reads each tick,
        :class:`~.reference.LoopReference`; the same floats as the two calls)."""
        th = self._w * (t if 0.0 < t < _INF else 0.0)
        c, s = _cos(th), _sin(th)
        r, rw2, rw3 = self.radius_m, self._rw2, self._rw3
        return (self.cx + r * c, self.cy + r * s, -rw2 * c, -rw2 * s, rw3 * s, -rw3 * c)

    def __repr__(self) -> str:
        return f"Circle({self.radius_m!r}, {self.period_s!r}, cx={self.cx!r}, cy={self.cy!r})"


class Figure8(Trajectory):
    """Figure eight ``x = A sin(w t)``, ``y = A/2 sin(2 w t)`` with ``A = size_m`` (m)."""

    __slots__ = ("size_m", "period_s", "_w")

    def __init__(self, size_m: float, period_s: float):
        self.size_m = _check_finite("size_m", size_m)
        self.period_s = _check_positive("period_s", period_s)
        self._w = _TWO_PI / self.period_s

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = self._w
        th = w * (t if 0.0 < t < _INF else 0.0)
        a = self.size_m
        s1, c1 = math.sin(th), math.cos(th)
        s2, c2 = math.sin(2.0 * th), math.cos(2.0 * th)
        # y = a/2 sin 2wt -> y' = a w cos 2wt, y'' = -2 a w^2 sin 2wt
        return (a * s1, 0.5 * a * s2, a * w * c1, a * w * c2,
                -a * w * w * s1, -2.0 * a * w * w * s2)

    def __repr__(self) -> str:
        return f"Figure8({self.size_m!r}, {self.period_s!r})"


class Square(Trajectory):
    """Square of side ``side_m`` (m) around the origin, one lap per ``period_s`` (s).

    Each edge is a rest-to-rest move of ``period_s / 4``: the ball stops at every corner,
    so velocity is continuous and acceleration bounded.  Without ``limits`` the edge is the
    minimum-jerk profile (peak acceleration ``5.77 side / (period/4)^2``); with ``limits``
    (:class:`~.planner.MoveLimits`) it is the planned time-optimal profile stretched to
    ``period_s / 4`` (:func:`~.planner.rest_to_rest`), which stays within the limits, and a
    period too short for them raises :class:`~.planner.PlanError`.
    """

    __slots__ = ("side_m", "period_s", "_corners", "_edge_s", "_edge")

    def __init__(self, side_m: float, period_s: float, limits: P.MoveLimits | None = None):
        self.side_m = _check_finite("side_m", side_m)
        self.period_s = _check_positive("period_s", period_s)
        h = 0.5 * self.side_m
        # counter-clockwise from the lower-left corner
        self._corners = ((-h, -h), (h, -h), (h, h), (-h, h))
        self._edge_s = self.period_s / 4.0
        # the planned edge as a normalised profile 0 -> 1 (times in s, s(t) in [0, 1])
        self._edge = None
        if limits is not None and self.side_m != 0.0:
            prof = P.rest_to_rest(0.0, abs(self.side_m), limits, duration_s=self._edge_s)
            k = 1.0 / abs(self.side_m)
            self._edge = P.AxisProfile(0.0, 0.0, 0.0, tuple(j * k for j in prof.jerks),
                                       prof.durations, 1.0)

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        t = t if 0.0 < t < _INF else 0.0
        T = self._edge_s
        # position within the lap; floor keeps the edge index exact at the corners
        n = math.floor(t / T)
        k = int(n % 4)
        u = t / T - n
        (xa, ya), (xb, yb) = self._corners[k], self._corners[(k + 1) % 4]
        dx, dy = xb - xa, yb - ya
        if self._edge is not None:
            s, k1, k2 = self._edge.at(u * T)
            return (xa + dx * s, ya + dy * s, dx * k1, dy * k1, dx * k2, dy * k2)
        s, ds, dds = min_jerk(u)
        k1, k2 = ds / T, dds / (T * T)
        return (xa + dx * s, ya + dy * s, dx * k1, dy * k1, dx * k2, dy * k2)

    def __repr__(self) -> str:
        return f"Square({self.side_m!r}, {self.period_s!r}, planned={self._edge is not None})"


# --------------------------------------------------------------------------- planned moves

def reach_m(cfg) -> float:
    """How far from the plate centre (per axis) a reference may take the ball, m:
    ``limits.x_max - rig.r_ball`` (the ball's edge stays on the grid)."""
    return float(cfg.limits.x_max - cfg.rig.r_ball)


def planning_limits(cfg, accel_margin: float = ACCEL_MARGIN, rate_margin: float = RATE_MARGIN
                    ) -> P.MoveLimits:
    r"""The per-axis limits planned moves use on the rig of ``cfg`` (docs/MOTION.md §3).

    * ``J``: the feedforward's servo rate ``alpha J + f A`` (``f`` =
      :attr:`~.model.RigLimits.friction_rate_per_accel`) is ``rate_margin`` of the
      followable rate, and ``J`` is never beyond ``rate_margin`` of the slew-limited
      ``jerk_max``;
    * ``A``: ``accel_margin a_max`` less what the feedforward must add against the plate's
      rotation at that jerk, at the farthest the ball may be from the hinge,
      ``c = 5/7 (L/2 + reach) ((r_p/d) alpha J)^2`` (:func:`~.model.plate_rate_accel` on
      one axis), so that ``A + c <= accel_margin a_max``.  Should ``c`` exceed half the
      budget, ``J`` is lowered until it is half;
    * ``cross_accel_m_s2``: the cross term ``5/7 tx' ty' cos(ty) v`` of the other axis turning
      at the same jerk, at most ``c`` (capped at half of ``A``): a straight diagonal move plans
      its long axis with ``A - k c`` (:meth:`~.planner.MoveLimits.for_straight_move`).
    """
    from .model import RigLimits, RigParams, plate_rate_accel

    rl = RigLimits.from_config(cfg)
    p = RigParams.from_config(cfg)
    budget = accel_margin * rl.accel_max_m_s2
    # alpha J + f A = rate_margin * follow_rate  (A <= budget: take the budget, conservative)
    J = (rate_margin * rl.follow_rate_rad_s - rl.friction_rate_per_accel * budget) / rl.alpha
    J = min(J, rate_margin * rl.jerk_max_m_s3)
    if not J > 0.0:
        raise P.PlanError("the servo rate left after the friction feedforward is not positive: "
                          "no move can be planned")
    # the fling when the feedforward slews at alpha J, at the reach farthest from the hinge:
    # c = c1 J^2, c1 the fling of a level plate turning at the servo rate alpha (J = 1)
    c1 = -plate_rate_accel(-reach_m(cfg), 0.0, 0.0, 0.0, rl.alpha, 0.0, p)[0]
    # c <= budget / 2
    J = min(J, math.sqrt(0.5 * budget / c1))
    c = c1 * J * J
    # the cross term 5/7 tx' ty' cos(ty) v is at most c when both axes turn at J
    return P.MoveLimits(budget - c, J, cross_accel_m_s2=min(c, 0.5 * (budget - c)))


def min_move_time_s(cfg, distance_m: float, accel_margin: float = ACCEL_MARGIN,
                    rate_margin: float = RATE_MARGIN) -> float:
    """Least duration (s) of a rest-to-rest move of ``distance_m`` (m, along one axis) on
    the rig of ``cfg`` with the given margins (1.0, 1.0: at the limits themselves)."""
    return P.min_move_time_s(distance_m, planning_limits(cfg, accel_margin, rate_margin))


class Move(Trajectory):
    """A planned move from ``(x0, y0)`` to rest at ``(x1, y1)`` (m), starting at ``t_start_s``.

    Parameters
    ----------
    t_start_s : float
        When the move starts, s from the trajectory's start.
    x0, y0, x1, y1 : float
        Start and end, m.
    limits : planner.MoveLimits
        Per-axis acceleration and jerk bounds.
    v0, a0 : tuple of 2 floats
        Initial velocity (m/s) and acceleration (m/s^2); a move from rest is a straight
        line (the longer axis at its limits, the other scaled), from a moving state each
        axis is planned on its own (:func:`~.planner.plan_axis`); before ``t_start_s``
        the trajectory reports the initial state, so start such a move at 0.
    duration_s : float, optional
        From rest only: take exactly this long (>= the fastest; PlanError otherwise).

    Attributes
    ----------
    px, py : planner.AxisProfile
    duration_s : float
        Length of the move (the slower axis), s.
    """

    __slots__ = ("t_start_s", "x0", "y0", "x1", "y1", "limits", "px", "py", "duration_s",
                 "_after_s")

    def __init__(self, t_start_s: float, x0: float, y0: float, x1: float, y1: float,
                 limits: P.MoveLimits, v0=(0.0, 0.0), a0=(0.0, 0.0),
                 duration_s: float | None = None):
        self.t_start_s = _check_finite("t_start_s", t_start_s)
        self.x0, self.y0 = _check_finite("x0", x0), _check_finite("y0", y0)
        self.x1, self.y1 = _check_finite("x1", x1), _check_finite("y1", y1)
        self.limits = limits
        vx, vy = (_check_finite("v0", v) for v in v0)
        ax, ay = (_check_finite("a0", a) for a in a0)
        if vx == vy == ax == ay == 0.0:
            self.px, self.py = _straight(self.x0, self.y0, self.x1, self.y1, limits, duration_s)
        else:
            if duration_s is not None:
                raise P.PlanError("a move from a moving state takes the fastest time only")
            self.px = P.plan_axis(self.x0, vx, ax, self.x1, limits)
            self.py = P.plan_axis(self.y0, vy, ay, self.y1, limits)
        self.duration_s = max(self.px.duration_s, self.py.duration_s)
        self._after_s = (self.x1, self.y1, 0.0, 0.0, 0.0, 0.0)

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        tau = (t if 0.0 < t < _INF else 0.0) - self.t_start_s
        if tau >= self.duration_s:
            return self._after_s
        x, vx, ax = self.px.at(tau)
        y, vy, ay = self.py.at(tau)
        return (x, y, vx, vy, ax, ay)

    def jerk(self, t: float) -> tuple[float, float]:
        tau = (t if 0.0 < t < _INF else 0.0) - self.t_start_s
        return (self.px.jerk_at(tau), self.py.jerk_at(tau))

    def __repr__(self) -> str:
        return (f"Move({self.t_start_s!r}, {self.x0!r}, {self.y0!r}, {self.x1!r}, {self.y1!r}, "
                f"duration_s={self.duration_s:.4f})")


def _straight(x0: float, y0: float, x1: float, y1: float, limits: P.MoveLimits,
              duration_s: float | None) -> tuple[P.AxisProfile, P.AxisProfile]:
    """Rest-to-rest along the line: the longer axis planned, the other its scaled copy
    (same durations, jerks times ``D_short / D_long``: within the limits too)."""
    dx, dy = x1 - x0, y1 - y0
    if abs(dx) >= abs(dy):
        k = dy / dx if dx != 0.0 else 0.0
        lead = P.rest_to_rest(x0, x1, limits.for_straight_move(k), duration_s)
        other = P.AxisProfile(y0, 0.0, 0.0, tuple(j * k for j in lead.jerks), lead.durations, y1)
        return lead, other
    k = dx / dy
    lead = P.rest_to_rest(y0, y1, limits.for_straight_move(k), duration_s)
    other = P.AxisProfile(x0, 0.0, 0.0, tuple(j * k for j in lead.jerks), lead.durations, x1)
    return other, lead


def retarget(trajectory, t: float, x1: float, y1: float, limits: P.MoveLimits) -> Move:
    """A :class:`Move` from where ``trajectory`` is at ``t`` (its position, velocity and
    acceleration) to rest at ``(x1, y1)``; the new move's time 0 is ``t``."""
    r = trajectory.at(t)
    return Move(0.0, r.x, r.y, x1, y1, limits, v0=(r.vx, r.vy), a0=(r.ax, r.ay))


class Waypoints(Trajectory):
    """Planned rest-to-rest moves through ``points`` (m), each followed by ``dwell_s`` at rest.

    Parameters
    ----------
    points : sequence of (x, y)
        Where to go, in order; the trajectory starts at ``start`` (default the first point).
    limits : planner.MoveLimits
    t_start_s : float
        When the first move starts, s.
    dwell_s : float
        Rest at each point before the next move, s (>= 0).
    start : (x, y), optional
        Where the ball is at the start; the first move goes from there to ``points[0]``.
    loop : bool
        Go round again from the last point to the first, forever.

    Attributes
    ----------
    moves : list of Move
    duration_s : float
        Time of one pass (the loop period when ``loop``), dwell included, s.
    """

    __slots__ = ("moves", "duration_s", "loop", "t_start_s", "_starts", "_end_s", "_offset")

    def __init__(self, points, limits: P.MoveLimits, t_start_s: float = 0.0, dwell_s: float = 0.0,
                 start=None, loop: bool = False):
        pts = [(_check_finite("x", p[0]), _check_finite("y", p[1])) for p in points]
        if not pts:
            raise ValueError("Waypoints needs at least one point")
        dwell = _check_finite("dwell_s", dwell_s)
        if dwell < 0.0:
            raise ValueError(f"dwell_s must be >= 0, got {dwell_s!r}")
        self.t_start_s = _check_finite("t_start_s", t_start_s)
        self.loop = bool(loop)
        here = pts[0] if start is None else (_check_finite("x", start[0]),
                                             _check_finite("y", start[1]))
        legs = list(pts) + ([pts[0]] if self.loop else [])
        self.moves, t = [], 0.0
        for p in legs:
            m = Move(t, here[0], here[1], p[0], p[1], limits)
            self.moves.append(m)
            t += m.duration_s + dwell
            here = p
        self.duration_s = t
        self._starts = [m.t_start_s for m in self.moves]
        self._end_s = (here[0], here[1], 0.0, 0.0, 0.0, 0.0)
        # a loop repeats from its second pass on without the lead-in from `start`
        self._offset = self.moves[0].duration_s + dwell if self.loop else 0.0

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        tau = (t if 0.0 < t < _INF else 0.0) - self.t_start_s
        if tau < 0.0:
            return self.moves[0].sample(0.0)
        if self.loop and tau >= self.duration_s:
            lap = self.duration_s - self._offset
            tau = self._offset + (tau - self._offset) % lap if lap > 0.0 else self.duration_s
        elif tau >= self.duration_s:
            return self._end_s
        k = bisect.bisect_right(self._starts, tau) - 1
        return self.moves[max(0, k)].sample(tau)

    def jerk(self, t: float) -> tuple[float, float]:
        tau = (t if 0.0 < t < _INF else 0.0) - self.t_start_s
        if tau < 0.0 or (tau >= self.duration_s and not self.loop):
            return (0.0, 0.0)
        if self.loop and tau >= self.duration_s:
            lap = self.duration_s - self._offset
            tau = self._offset + (tau - self._offset) % lap if lap > 0.0 else self.duration_s
        k = bisect.bisect_right(self._starts, tau) - 1
        return self.moves[max(0, k)].jerk(tau)

    def __repr__(self) -> str:
        return f"Waypoints({len(self.moves)} moves, duration_s={self.duration_s:.3f}, loop={self.loop})"


def kinds() -> tuple[str, ...]:
    """Names :func:`build` knows: every :class:`Trajectory` subclass."""
    return tuple(Trajectory._kinds)


#: The value of a ``limits`` argument in a trajectory spec that means "this rig's planning
#: limits" (:func:`planning_limits` of the config :func:`build` is given).
RIG_LIMITS = "rig"


def build(kind: str, args=None, cfg=None) -> Trajectory:
    """The trajectory class named ``kind``, built with keyword arguments ``args``.

    ``args["limits"] == "rig"`` (:data:`RIG_LIMITS`) is replaced by
    :func:`planning_limits` of ``cfg``: a spec stays plain data and a planned move is
    planned for the rig it runs on.

    Raises
    ------
    ValueError
        No trajectory class has that name, or ``"rig"`` limits without a ``cfg``.
    planner.PlanError
        A planned shape that the limits cannot fit (e.g. a square edge too fast).
    """
    cls = Trajectory._kinds.get(kind)
    if cls is None:
        raise ValueError(f"unknown trajectory {kind!r}; known: {', '.join(kinds())}")
    kwargs = dict(args or {})
    if kwargs.get("limits") == RIG_LIMITS:
        if cfg is None:
            raise ValueError(f"{kind} with limits={RIG_LIMITS!r} needs the rig's config")
        kwargs["limits"] = planning_limits(cfg)
    return cls(**kwargs)
