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
    distance ``D`` (keep it well under the rig's ``g``-limited maximum, ~1.5 m/s^2 on the
    reference rig: 30 mm needs ``shape_s >= ~0.35 s``).  With ``shape_s = 0`` the reference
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

Units: m, m/s, m/s^2, s.  Pure floats, no numpy: ``at`` is called every control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Reference", "Trajectory", "Hold", "Step", "Circle", "Figure8", "Square",
           "min_jerk", "MIN_JERK_PEAK_ACCEL", "build", "kinds"]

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


def _clean_time(t: float) -> float:
    # before the start, and garbage (NaN, +-inf), -> the t = 0 value
    return t if 0.0 < t < math.inf else 0.0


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
        Duration of the minimum-jerk transition, s; 0 is a hard step.
    """

    __slots__ = ("t_step_s", "x0", "y0", "x1", "y1", "shape_s", "_before", "_after",
                 "_before_s", "_after_s")

    def __init__(self, t_step_s: float, x0: float, y0: float, x1: float, y1: float,
                 shape_s: float = 0.0):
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

    @property
    def peak_accel_m_s2(self) -> float:
        """Largest ``|r''|`` of the shaped transition, m/s^2 (inf for a hard step)."""
        d = math.hypot(self.x1 - self.x0, self.y1 - self.y0)
        if d == 0.0:
            return 0.0
        if self.shape_s == 0.0:
            return math.inf
        return MIN_JERK_PEAK_ACCEL * d / self.shape_s ** 2

    def at(self, t: float) -> Reference:
        tau = _clean_time(t) - self.t_step_s
        if tau < 0.0:
            return self._before
        if self.shape_s == 0.0 or tau >= self.shape_s:
            return self._after
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        tau = _clean_time(t) - self.t_step_s
        if tau < 0.0:
            return self._before_s
        T = self.shape_s
        if T == 0.0 or tau >= T:
            return self._after_s
        s, ds, dds = min_jerk(tau / T)
        dx, dy = self.x1 - self.x0, self.y1 - self.y0
        k1, k2 = ds / T, dds / (T * T)
        return (self.x0 + dx * s, self.y0 + dy * s, dx * k1, dy * k1, dx * k2, dy * k2)

    def __repr__(self) -> str:
        return (f"Step({self.t_step_s!r}, {self.x0!r}, {self.y0!r}, {self.x1!r}, {self.y1!r}, "
                f"shape_s={self.shape_s!r})")


class Circle(Trajectory):
    """Circle of ``radius_m`` (m) around ``(cx, cy)``, one turn per ``period_s`` (s)."""

    __slots__ = ("radius_m", "period_s", "cx", "cy", "_w")

    def __init__(self, radius_m: float, period_s: float, cx: float = 0.0, cy: float = 0.0):
        self.radius_m = _check_finite("radius_m", radius_m)
        self.period_s = _check_positive("period_s", period_s)
        self.cx = _check_finite("cx", cx)
        self.cy = _check_finite("cy", cy)
        self._w = _TWO_PI / self.period_s

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = self._w
        th = w * _clean_time(t)
        c, s = math.cos(th), math.sin(th)
        r = self.radius_m
        rw, rw2 = r * w, r * w * w
        # r = c + R (cos wt, sin wt); r' = R w (-sin, cos); r'' = -R w^2 (cos, sin)
        return (self.cx + r * c, self.cy + r * s, -rw * s, rw * c, -rw2 * c, -rw2 * s)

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
        th = w * _clean_time(t)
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

    Each edge is a minimum-jerk move of ``period_s / 4``: the ball stops at every corner,
    so velocity is continuous and acceleration bounded (``5.77 side / (period/4)^2``).
    """

    __slots__ = ("side_m", "period_s", "_corners", "_edge_s")

    def __init__(self, side_m: float, period_s: float):
        self.side_m = _check_finite("side_m", side_m)
        self.period_s = _check_positive("period_s", period_s)
        h = 0.5 * self.side_m
        # counter-clockwise from the lower-left corner
        self._corners = ((-h, -h), (h, -h), (h, h), (-h, h))
        self._edge_s = self.period_s / 4.0

    def at(self, t: float) -> Reference:
        return Reference(*self.sample(t))

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        t = _clean_time(t)
        T = self._edge_s
        # position within the lap; floor keeps the edge index exact at the corners
        n = math.floor(t / T)
        k = int(n % 4)
        u = t / T - n
        (xa, ya), (xb, yb) = self._corners[k], self._corners[(k + 1) % 4]
        s, ds, dds = min_jerk(u)
        dx, dy = xb - xa, yb - ya
        k1, k2 = ds / T, dds / (T * T)
        return (xa + dx * s, ya + dy * s, dx * k1, dy * k1, dx * k2, dy * k2)

    def __repr__(self) -> str:
        return f"Square({self.side_m!r}, {self.period_s!r})"


def kinds() -> tuple[str, ...]:
    """Names :func:`build` knows: every :class:`Trajectory` subclass."""
    return tuple(Trajectory._kinds)


def build(kind: str, args=None) -> Trajectory:
    """The trajectory class named ``kind``, built with keyword arguments ``args``.

    Raises
    ------
    ValueError
        No trajectory class has that name.
    """
    cls = Trajectory._kinds.get(kind)
    if cls is None:
        raise ValueError(f"unknown trajectory {kind!r}; known: {', '.join(kinds())}")
    return cls(**dict(args or {}))
