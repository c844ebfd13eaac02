r"""Manoeuvre noise: widen the covariance when an innovation says the model missed a kick.

Optional (:data:`MANEUVER_SIGMA`, off by default).  A kicked ball is a velocity jump the
process model did not see; when a per-axis normalised innovation passes the threshold, the
covariance is widened as for such a jump, so the filter follows the kick at the first beam
crossing instead of trusting its prediction for several scans.

Units: m, m^2, s.
"""

from __future__ import annotations

import math

__all__ = ["MANEUVER_SIGMA", "MANEUVER_AGE_S", "maneuver_noise", "widen"]

#: Per-axis normalised innovation beyond which a manoeuvre (a velocity jump the model did
#: not see) is assumed and the covariance widened.  Off (inf) by default: with frame
#: dropouts, false alarms on the quantised readings cascade into a limit cycle (e.g. 3.0
#: suits a sensor with few dropouts).
MANEUVER_SIGMA = math.inf
#: Assumed age of a manoeuvre when it is first noticed, s: on a 2.5 mm grid a kicked ball
#: shows up at the next beam boundary, on average about three scans after the kick.
MANEUVER_AGE_S = 0.015


def maneuver_noise(y: float, S: float, on: bool) -> tuple[float, float, float]:
    """Process noise ``(q00, q01, q11)`` for a manoeuvre seen as the innovation ``y`` (m) of
    variance ``S`` (m^2) beyond :data:`MANEUVER_SIGMA` (``on``; zeros otherwise).

    The model missed something, typically a kick: a velocity jump ``dv`` some time ``T``
    ago, seen now as ``y ~ dv T``.  Its covariance ``sigma^2 [[T^2, T], [T, 1]]`` with
    ``sigma ~ |y| / T`` couples the position innovation into the velocity (``dv ~ y / T``)
    in this very update.  Only the excess over the threshold is blamed on a kick: noise that
    barely crosses it adds almost nothing, a real kick (``|y| >>`` threshold) nearly all of
    ``y / T``.
    """
    T = MANEUVER_AGE_S
    e = abs(y) - MANEUVER_SIGMA * math.sqrt(S)
    q = e * e / (T * T) if on else 0.0
    return (q * T * T, q * T, q)


def widen(kx, ky, yx: float, sx: float, yy: float, sy: float, on_x: bool, on_y: bool,
          trace: list | None = None) -> None:
    """Widen both filters' covariance for a kick seen in the innovations ``yx, yy`` (m) of
    variances ``sx, sy`` (m^2), on the axes flagged ``on_x, on_y`` (:func:`maneuver_noise`);
    the operation joins ``trace`` (the estimator's filterpy replay log) when there is one."""
    qx, qy = maneuver_noise(yx, sx, on_x), maneuver_noise(yy, sy, on_y)
    kx.add_noise(*qx)
    ky.add_noise(*qy)
    if trace is not None:
        trace.append(("noise", qx, qy, (kx.x_prior, kx.P_prior), (ky.x_prior, ky.P_prior)))
