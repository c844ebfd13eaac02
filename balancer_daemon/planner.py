r"""Time-optimal moves of the ball under acceleration and jerk limits (per axis).

The ball's acceleration is set by the plate tilt (``|a| <= A``, the tilt limit through the
linkage) and its jerk by the servo rate (``|j| <= J``, the servo slew through the linkage);
see :class:`balancer_daemon.model.RigLimits` and docs/MOTION.md.  A move is planned per
axis as a sequence of constant-jerk segments, so ``|a| <= A`` and ``|j| <= J`` hold *by
construction* (every segment's jerk is ``0`` or ``+-J``, and ``a`` is piecewise linear, so
its extremes are at the segment boundaries, where they are checked).

Structure of a move to rest at ``x1`` from any state ``(x0, v0, a0)``
-------------------------------------------------------------------
Two velocity changes, meeting at a peak velocity ``v_p`` with ``a = 0``:

1. ``(v0, a0) -> (v_p, 0)`` in the least time: jerk ``s J`` until ``a`` reaches the peak
   ``s a_p``, a hold at ``s A`` if the peak is clipped, then ``-s J`` back to ``a = 0``
   (``s`` = the sign of ``v_p - v_stop``, ``v_stop = v0 + a0 |a0| / (2 J)``);
   with ``dv = s (v_p - v0)``, ``a = s a0``:

       a_p = sqrt((2 J dv + a^2) / 2)        (no hold; if a_p > A: a_p = A and
       t_hold = (dv - (2 A^2 - a^2) / (2 J)) / A)

2. ``(v_p, 0) -> (0, 0)`` the same way.

The displacement ``S(v_p)`` of the pair is continuous in ``v_p``; the move solves
``S(v_p) = x1 - x0`` (every root is found on a bracketing grid and refined by bisection;
the fastest is kept).  From rest this is the textbook time-optimal rest-to-rest profile
(jerk ``+J, 0, -J, 0, +J`` with a constant-acceleration phase when the distance exceeds
``2 A^3 / J^2``), whose duration :func:`min_move_time_s` gives in closed form:

    D >= 2 A^3/J^2:  T = 4 A/J + 2 t_a,  t_a = (-3 A/J + sqrt((A/J)^2 + 4 D/A)) / 2
    D <  2 A^3/J^2:  T = 4 (D / (2 J))^(1/3)

Units: m, m/s, m/s^2, m/s^3, s.  Pure math (no numpy): :meth:`AxisProfile.at` runs every
control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MoveLimits", "AxisProfile", "plan_axis", "rest_to_rest", "min_move_time_s",
           "time_to_band_s", "PlanError"]

#: Relative tolerance of the limit checks on planned segments (rounding only).
LIMIT_RTOL = 1e-9


class PlanError(ValueError):
    """A move cannot be planned within the limits (bad input, or asked faster than possible)."""


@dataclass(frozen=True)
class MoveLimits:
    """Per-axis bounds a planned move stays within.

    Attributes
    ----------
    accel_m_s2 : float
        ``A``: largest ``|a|``, m/s^2.
    jerk_m_s3 : float
        ``J``: largest ``|j|``, m/s^3.
    cross_accel_m_s2 : float
        What the *other* axis turning at full jerk can add to one axis' acceleration demand,
        m/s^2 (the 2-D cross terms of the plate's rotation, see ``trajectories``): a straight
        move whose short axis turns at ``k J`` plans its long axis with ``A - k`` times this.
    """

    accel_m_s2: float
    jerk_m_s3: float
    cross_accel_m_s2: float = 0.0

    def __post_init__(self):
        for name in ("accel_m_s2", "jerk_m_s3"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0.0 and math.isfinite(v)):
                raise PlanError(f"{name} must be a finite number > 0, got {v!r}")
        c = self.cross_accel_m_s2
        if not (isinstance(c, (int, float)) and 0.0 <= c < self.accel_m_s2):
            raise PlanError(f"cross_accel_m_s2 must be in [0, accel_m_s2), got {c!r}")

    def scaled(self, accel_fraction: float, jerk_fraction: float | None = None) -> "MoveLimits":
        """The limits times ``accel_fraction`` (and ``jerk_fraction``, default the same)."""
        jf = accel_fraction if jerk_fraction is None else jerk_fraction
        return MoveLimits(self.accel_m_s2 * accel_fraction, self.jerk_m_s3 * jf,
                          self.cross_accel_m_s2 * accel_fraction)

    def for_straight_move(self, ratio: float) -> "MoveLimits":
        """The limits of the long axis of a straight move whose short axis moves ``ratio``
        (in [0, 1]) times as far: ``A - ratio * cross_accel``, same ``J``."""
        r = min(1.0, abs(float(ratio)))
        if r == 0.0 or self.cross_accel_m_s2 == 0.0:
            return self
        return MoveLimits(self.accel_m_s2 - r * self.cross_accel_m_s2, self.jerk_m_s3)


# --------------------------------------------------------------------------- closed forms

def min_move_time_s(distance_m: float, limits: MoveLimits) -> float:
    """Least duration of a rest-to-rest move of ``distance_m`` (see the module doc), s."""
    D = abs(float(distance_m))
    if not math.isfinite(D):
        raise PlanError(f"distance must be finite, got {distance_m!r}")
    A, J = limits.accel_m_s2, limits.jerk_m_s3
    tj = A / J
    if D >= 2.0 * A ** 3 / J ** 2:
        # D = A (tj + ta)(2 tj + ta): accelerate (tj, ta, tj), then the mirror image
        ta = 0.5 * (-3.0 * tj + math.sqrt(tj * tj + 4.0 * D / A))
        return 4.0 * tj + 2.0 * ta
    # the peak acceleration J t stays below A: D = 2 J t^3
    return 4.0 * (D / (2.0 * J)) ** (1.0 / 3.0)


# --------------------------------------------------------------------------- profiles

@dataclass(frozen=True)
class AxisProfile:
    """One axis' motion: constant-jerk segments from ``(x0, v0, a0)``, then rest at the end.

    Attributes
    ----------
    x0, v0, a0 : float
        Initial state, m, m/s, m/s^2.
    jerks, durations : tuple of float
        Segment jerks (m/s^3) and durations (s, >= 0).
    x1 : float
        Final position, m: the profile rests there after its last segment.
    """

    x0: float
    v0: float
    a0: float
    jerks: tuple
    durations: tuple
    x1: float

    def __post_init__(self):
        # boundary states, integrated exactly segment by segment
        t, x, v, a = 0.0, self.x0, self.v0, self.a0
        starts = []
        for j, d in zip(self.jerks, self.durations):
            starts.append((t, x, v, a, j))
            x, v, a = _advance(x, v, a, j, d)
            t += d
        object.__setattr__(self, "_starts", tuple(starts))
        object.__setattr__(self, "duration_s", t)
        object.__setattr__(self, "end_state", (x, v, a))

    def at(self, t: float) -> tuple[float, float, float]:
        """``(x, v, a)`` at ``t`` s from the profile's start (the start before 0)."""
        if not t > 0.0:                  # also NaN
            return self.x0, self.v0, self.a0
        if t >= self.duration_s:
            return self.x1, 0.0, 0.0
        seg = self._starts[0]
        for s in self._starts:
            if s[0] > t:
                break
            seg = s
        t0, x, v, a, j = seg
        return _advance(x, v, a, j, t - t0)

    def jerk_at(self, t: float) -> float:
        """The segment jerk in effect at ``t`` (0 outside the move), m/s^3."""
        if not 0.0 < t < self.duration_s:
            return 0.0
        j = 0.0
        for s in self._starts:
            if s[0] > t:
                break
            j = s[4]
        return j

    def boundaries(self) -> list[tuple[float, float, float, float]]:
        """``(t, x, v, a)`` at every segment boundary, the end included."""
        out = [(s[0], s[1], s[2], s[3]) for s in self._starts]
        out.append((self.duration_s, *self.end_state))
        return out

    def peak_accel_m_s2(self) -> float:
        """Largest ``|a|`` (a is piecewise linear: its extremes are boundary values)."""
        return max(abs(b[3]) for b in self.boundaries())

    def peak_jerk_m_s3(self) -> float:
        """Largest ``|j|`` of a segment that lasts."""
        return max((abs(j) for j, d in zip(self.jerks, self.durations) if d > 0.0), default=0.0)

    def peak_speed_m_s(self) -> float:
        """Largest ``|v|``: at a boundary or where ``a`` crosses zero inside a segment."""
        best = max(abs(b[2]) for b in self.boundaries())
        for (t0, x, v, a, j), d in zip(self._starts, self.durations):
            if j != 0.0:
                tz = -a / j
                if 0.0 < tz < d:
                    best = max(best, abs(v + a * tz + 0.5 * j * tz * tz))
        return best

    def extent_m(self) -> tuple[float, float]:
        """``(min x, max x)`` over the move: at a boundary or where ``v`` crosses zero."""
        xs = [b[1] for b in self.boundaries()] + [self.x1]
        for (t0, x, v, a, j), d in zip(self._starts, self.durations):
            for tz in _roots_quadratic(0.5 * j, a, v):
                if 0.0 < tz < d:
                    xs.append(_advance(x, v, a, j, tz)[0])
        return min(xs), max(xs)


def _advance(x: float, v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    # x + v t + a t^2/2 + j t^3/6 ; v + a t + j t^2/2 ; a + j t
    return (x + t * (v + t * (0.5 * a + t * j / 6.0)), v + t * (a + 0.5 * j * t), a + j * t)


def _roots_quadratic(c2: float, c1: float, c0: float) -> list[float]:
    """Real roots of ``c2 t^2 + c1 t + c0``."""
    if c2 == 0.0:
        return [-c0 / c1] if c1 != 0.0 else []
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0.0:
        return []
    r = math.sqrt(disc)
    return [(-c1 - r) / (2.0 * c2), (-c1 + r) / (2.0 * c2)]


# --------------------------------------------------------------------------- planning

def _velocity_change(v0: float, a0: float, v1: float, A: float, J: float
                     ) -> list[tuple[float, float]]:
    """Least-time ``(v0, a0) -> (v1, 0)``: ``[(jerk, duration), ...]`` (see the module doc)."""
    v_stop = v0 + a0 * abs(a0) / (2.0 * J)
    s = 1.0 if v1 >= v_stop else -1.0
    dv, a = s * (v1 - v0), s * a0
    # a_p^2 = (2 J dv + a^2) / 2: up from a to a_p, down from a_p to 0
    ap = math.sqrt(max(0.0, 0.5 * (2.0 * J * dv + a * a)))
    hold = 0.0
    if ap > A:
        ap = A
        hold = max(0.0, (dv - (2.0 * A * A - a * a) / (2.0 * J)) / A)
    return [(s * J, max(0.0, (ap - a) / J)), (0.0, hold), (-s * J, ap / J)]


def _segments_for(v_p: float, v0: float, a0: float, A: float, J: float):
    return _velocity_change(v0, a0, v_p, A, J) + _velocity_change(v_p, 0.0, 0.0, A, J)


def _displacement(segs, v0: float, a0: float) -> tuple[float, float]:
    x, v, a, t = 0.0, v0, a0, 0.0
    for j, d in segs:
        x, v, a = _advance(x, v, a, j, d)
        t += d
    return x, t


def plan_axis(x0: float, v0: float, a0: float, x1: float, limits: MoveLimits) -> AxisProfile:
    """Fastest move of one axis from ``(x0, v0, a0)`` to rest at ``x1`` within ``limits``.

    ``|a0|`` beyond the limit is clipped to it (the reference's acceleration then jumps;
    the controller's slew limit smooths the command).  Raises :class:`PlanError` on a
    non-finite input.
    """
    vals = (float(x0), float(v0), float(a0), float(x1))
    if not all(math.isfinite(v) for v in vals):
        raise PlanError(f"a move needs finite states, got x0={x0!r}, v0={v0!r}, a0={a0!r}, "
                        f"x1={x1!r}")
    x0, v0, a0, x1 = vals
    A, J = limits.accel_m_s2, limits.jerk_m_s3
    a0 = max(-A, min(A, a0))
    D = x1 - x0

    def f(vp: float) -> float:
        return _displacement(_segments_for(vp, v0, a0, A, J), v0, a0)[0] - D

    # bracket: the peak velocity of a rest-to-rest move of |D| + the stopping distance
    v_stop = v0 + a0 * abs(a0) / (2.0 * J)
    span = abs(v_stop) + math.sqrt(A * (abs(D) + 1e-9)) + A * A / J + 1e-6
    lo, hi = v_stop - span, v_stop + span
    while f(hi) < 0.0:
        hi += 2.0 * (hi - lo)
    while f(lo) > 0.0:
        lo -= 2.0 * (hi - lo)
    # every sign change on a grid, refined: keep the fastest root
    n = 64
    grid = [lo + (hi - lo) * k / n for k in range(n + 1)]
    vals_f = [f(v) for v in grid]
    best = None
    for k in range(n):
        fa, fb = vals_f[k], vals_f[k + 1]
        if fa == 0.0 or (fa < 0.0) != (fb < 0.0) or fb == 0.0:
            root = _bisect(f, grid[k], grid[k + 1], fa)
            segs = _segments_for(root, v0, a0, A, J)
            dur = sum(d for _j, d in segs)
            if best is None or dur < best[0]:
                best = (dur, segs)
    assert best is not None          # f(lo) <= 0 <= f(hi) always gives one
    segs: list[tuple[float, float]] = []
    for j, d in best[1]:
        if d <= 0.0:
            continue
        if segs and segs[-1][0] == j:         # the two halves' jerks often continue
            segs[-1] = (j, segs[-1][1] + d)
        else:
            segs.append((j, d))
    return AxisProfile(x0, v0, a0, tuple(j for j, _ in segs), tuple(d for _, d in segs), x1)


def _bisect(f, a: float, b: float, fa: float) -> float:
    if fa == 0.0:
        return a
    for _ in range(200):
        m = 0.5 * (a + b)
        if m == a or m == b:
            break
        fm = f(m)
        if fm == 0.0:
            return m
        if (fm < 0.0) == (fa < 0.0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


def rest_to_rest(x0: float, x1: float, limits: MoveLimits, duration_s: float | None = None
                 ) -> AxisProfile:
    """Rest-to-rest move ``x0 -> x1``: the fastest within ``limits``, or exactly
    ``duration_s`` long (the fastest profile stretched in time by ``k = duration / T_min``,
    which divides its acceleration by ``k^2`` and its jerk by ``k^3``: still within).

    Raises :class:`PlanError` when ``duration_s`` is shorter than the fastest move.
    """
    fast = plan_axis(x0, 0.0, 0.0, x1, limits)
    if duration_s is None or fast.duration_s == 0.0:
        return fast
    T = float(duration_s)
    if not (T > 0.0 and math.isfinite(T)):
        raise PlanError(f"duration must be a finite number > 0 s, got {duration_s!r}")
    if T < fast.duration_s * (1.0 - 1e-12):
        raise PlanError(f"a {abs(x1 - x0) * 1e3:.1f} mm move needs at least "
                        f"{fast.duration_s:.3f} s within the limits, asked {T:.3f} s")
    k = T / fast.duration_s
    return AxisProfile(x0, 0.0, 0.0, tuple(j / k ** 3 for j in fast.jerks),
                       tuple(d * k for d in fast.durations), x1)


def time_to_band_s(profile: AxisProfile, band_m: float) -> float:
    """When a profile comes within ``band_m`` of its end for good, s from its start.

    For a rest-to-rest move this is the least settling time a perfect tracker could show.
    """
    end = profile.x1
    T = profile.duration_s
    if T == 0.0:
        return 0.0
    # the last time outside the band: scan finely, then bisect the crossing
    n = 2000
    last_out = None
    for k in range(n, -1, -1):
        t = T * k / n
        if abs(profile.at(t)[0] - end) > band_m:
            last_out = t
            break
    if last_out is None:
        return 0.0
    a, b = last_out, min(T, last_out + T / n)
    for _ in range(60):
        m = 0.5 * (a + b)
        if abs(profile.at(m)[0] - end) > band_m:
            a = m
        else:
            b = m
    return b
