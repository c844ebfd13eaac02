r"""Measurement updates: how one grid reading updates one axis' filter.

A strategy turns a reading ``z`` (the filter's coordinate, m) into an ordinary update of an
:class:`~.kalman.AxisKalman`, or none when the reading tells nothing.  It is chosen by name
from ``estimator.measurement_model`` through :data:`MEASUREMENT_MODELS`; a new one is one
class with ``name``, :meth:`~MeasurementModel.update` and registered in that dict.

* ``"cell"`` (:class:`CellMeasurement`): the IR grid reports which ``pitch``-wide cell the
  ball is in, so a reading truncates the prior to that cell (moment-matched, expressed as an
  ordinary update with a pseudo-measurement): a beam crossing pins the position, an
  unchanged reading does not drag the estimate to the cell centre.
* ``"gaussian"`` (:class:`GaussianMeasurement`): the textbook update with white noise of
  variance ``R = pitch^2/12 + measurement_std^2``.

``R`` gates and starts the filter with either (see :mod:`.track`).
"""

from __future__ import annotations

import math

__all__ = ["MeasurementModel", "CellMeasurement", "GaussianMeasurement", "MEASUREMENT_MODELS",
           "MEASUREMENT_MODEL", "make_measurement_model", "cell_pseudo_measurement",
           "truncated_normal_moments"]

#: The measurement model used when the config does not name one.
MEASUREMENT_MODEL = "cell"

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _mills(a: float) -> float:
    """Mills ratio ``Q(a) / phi(a)`` for ``a >= 4`` (continued fraction, 12 terms)."""
    f = a
    for k in range(12, 0, -1):
        f = a + k / f
    return 1.0 / f


def truncated_normal_moments(mu: float, var: float, a: float, b: float) -> tuple[float, float]:
    """Mean and variance of ``N(mu, var)`` restricted to ``[a, b]`` (``a < b``).

    Accurate in the tails (a cell many standard deviations away from the prior): there the
    one-sided limit with the Mills ratio is used.
    """
    s = math.sqrt(var)
    al, be = (a - mu) / s, (b - mu) / s
    if al >= 4.0 and be - al > 6.0:
        lam = 1.0 / _mills(al)                 # phi(al) / Q(al)
        return mu + s * lam, var * max(1.0 + al * lam - lam * lam, 1e-12)
    if be <= -4.0 and be - al > 6.0:
        lam = 1.0 / _mills(-be)
        return mu - s * lam, var * max(1.0 - be * lam - lam * lam, 1e-12)
    pa = math.exp(-0.5 * al * al) * _INV_SQRT_2PI
    pb = math.exp(-0.5 * be * be) * _INV_SQRT_2PI
    if al >= 0.0:
        Z = 0.5 * (math.erfc(al / _SQRT2) - math.erfc(be / _SQRT2))
    elif be <= 0.0:
        Z = 0.5 * (math.erfc(-be / _SQRT2) - math.erfc(-al / _SQRT2))
    else:
        Z = 1.0 - 0.5 * math.erfc(-al / _SQRT2) - 0.5 * math.erfc(be / _SQRT2)
    if not Z > 1e-300:                          # both far in one tail: a point at the edge
        edge = a if al > 0.0 else b
        return edge, var * 1e-12
    r = (pa - pb) / Z
    v = var * (1.0 + (al * pa - be * pb) / Z - r * r)
    return mu + s * r, max(v, var * 1e-12)


def cell_pseudo_measurement(mu: float, P00: float, z: float, half_width: float
                            ) -> tuple[float, float] | None:
    r"""The Gaussian pseudo-measurement ``(z_eff, R_eff)`` equivalent to "the ball is in the
    cell ``[z - half_width, z + half_width]``" for a prior ``N(mu, P00)`` of the position
    (m, m^2), or None if that tells nothing.

    The exact posterior of the position is the prior truncated to the cell; its mean ``m``
    and variance ``v`` (closed form) are matched by a linear update with ``K0 = 1 - v/P00``:
    ``R_eff = P00 v / (P00 - v)``, ``z_eff = mu + (m - mu) / K0``.  The velocity then moves
    by ``P01/P00 (m - mu)``, which is the exact conditional of the joint Gaussian prior.
    """
    # deep inside the cell (both edges beyond 5 sigma, 6e-7 of the mass outside): the
    # truncation changes nothing worth the arithmetic
    e = 5.0 * math.sqrt(P00)
    if z - half_width < mu - e and mu + e < z + half_width:
        return None
    m, v = truncated_normal_moments(mu, P00, z - half_width, z + half_width)
    k0 = 1.0 - v / P00
    if not k0 > 1e-9:
        return None
    return mu + (m - mu) / k0, P00 * v / (P00 - v)


class MeasurementModel:
    """A measurement update strategy (base class; subclasses set :attr:`name`).

    Parameters
    ----------
    R : float
        Measurement variance of one coordinate, m^2.
    half_width_m : float
        Half the width of the cell a reading stands for, m.
    """

    name = ""

    def __init__(self, R: float, half_width_m: float):
        self.R = float(R)
        self.half_width_m = float(half_width_m)

    def update(self, kf, z: float) -> tuple[float, float] | None:
        """Update ``kf`` with the reading ``z`` (m); return the ``(z, R)`` the filter's update
        used, or None when the axis was not updated (its posterior is the prior)."""
        raise NotImplementedError


class GaussianMeasurement(MeasurementModel):
    """The textbook update: ``z`` with white noise of variance :attr:`R`."""

    name = "gaussian"

    def update(self, kf, z: float) -> tuple[float, float]:
        kf.update(z)
        return (z, self.R)


class CellMeasurement(MeasurementModel):
    """The prior truncated to the reading's cell (see :func:`cell_pseudo_measurement`)."""

    name = "cell"

    def update(self, kf, z: float) -> tuple[float, float] | None:
        m = cell_pseudo_measurement(kf.pos, kf.P00, z, self.half_width_m)
        if m is None:
            kf.skip_update()
        else:
            kf.update(m[0], m[1])
        return m


#: name (``estimator.measurement_model``) -> strategy class.
MEASUREMENT_MODELS: dict[str, type[MeasurementModel]] = {
    cls.name: cls for cls in (CellMeasurement, GaussianMeasurement)}


def make_measurement_model(name: str, R: float, half_width_m: float) -> MeasurementModel:
    """The strategy registered under ``name``; ValueError (one line) for an unknown name."""
    try:
        cls = MEASUREMENT_MODELS[name]
    except KeyError:
        known = ", ".join(repr(k) for k in MEASUREMENT_MODELS)
        raise ValueError(f"estimator.measurement_model must be one of {known}, got {name!r}") from None
    return cls(R, half_width_m)
