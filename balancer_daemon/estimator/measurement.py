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
           "MEASUREMENT_MODEL", "make_measurement_model", "measurement_from_config",
           "cell_half_width",
           "cell_pseudo_measurement", "soft_cell_pseudo_measurement",
           "truncated_normal_moments", "steady_state_gain"]

#: The measurement model used when the config does not name one.
MEASUREMENT_MODEL = "cell"

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_sqrt, _exp, _erfc = math.sqrt, math.exp, math.erfc     # bound once: the per-tick path


def _mills(a: float) -> float:
    """Mills ratio ``Q(a) / phi(a)`` for ``a >= 4`` (continued fraction, 12 terms)."""
    f = a
    for k in range(12, 0, -1):
        f = a + k / f
    return 1.0 / f


def truncated_normal_moments(mu: float, var: float, a: float, b: float,
                             sd: float | None = None) -> tuple[float, float]:
    """Mean and variance of ``N(mu, var)`` restricted to ``[a, b]`` (``a < b``).

    Accurate in the tails (a cell many standard deviations away from the prior): there the
    one-sided limit with the Mills ratio is used.  ``sd``: ``sqrt(var)`` if the caller has
    it already (the per-tick path).
    """
    s = _sqrt(var) if sd is None else sd
    al, be = (a - mu) / s, (b - mu) / s
    if al >= 4.0 and be - al > 6.0:
        lam = 1.0 / _mills(al)                 # phi(al) / Q(al)
        return mu + s * lam, var * max(1.0 + al * lam - lam * lam, 1e-12)
    if be <= -4.0 and be - al > 6.0:
        lam = 1.0 / _mills(-be)
        return mu - s * lam, var * max(1.0 - be * lam - lam * lam, 1e-12)
    pa = _exp(-0.5 * al * al) * _INV_SQRT_2PI
    pb = _exp(-0.5 * be * be) * _INV_SQRT_2PI
    if al >= 0.0:
        Z = 0.5 * (_erfc(al / _SQRT2) - _erfc(be / _SQRT2))
    elif be <= 0.0:
        Z = 0.5 * (_erfc(-be / _SQRT2) - _erfc(-al / _SQRT2))
    else:
        Z = 1.0 - 0.5 * _erfc(-al / _SQRT2) - 0.5 * _erfc(be / _SQRT2)
    if not Z > 1e-300:                          # both far in one tail: a point at the edge
        edge = a if al > 0.0 else b
        return edge, var * 1e-12
    r = (pa - pb) / Z
    v = var * (1.0 + (al * pa - be * pb) / Z - r * r)
    floor = var * 1e-12
    # max(v, floor) without the builtin's call (per-tick path; a NaN v stays NaN as with max)
    return mu + s * r, (floor if floor > v else v)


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
    sd = _sqrt(P00)
    e = 5.0 * sd
    lo, hi = z - half_width, z + half_width
    if lo < mu - e and mu + e < hi:
        return None
    m, v = truncated_normal_moments(mu, P00, lo, hi, sd)
    k0 = 1.0 - v / P00
    if not k0 > 1e-9:
        return None
    return mu + (m - mu) / k0, P00 * v / (P00 - v)


def soft_cell_pseudo_measurement(mu: float, P00: float, z: float, half_width: float,
                                 noise_var: float) -> tuple[float, float] | None:
    r""":func:`cell_pseudo_measurement` for a reading that also carries Gaussian noise of
    variance ``noise_var`` (m^2): "the ball is in the cell ``[z - n - h, z - n + h]``, ``n ~
    N(0, noise_var)``", a cell with soft edges.

    With ``s^2 = P00 + noise_var`` and ``m_t, v_t`` the moments of ``N(mu, s^2)`` truncated
    to ``[z - h, z + h]`` (the reading of the noisy position ``x + n``), the posterior of
    ``x`` has the moments of conditioning a Gaussian on its noisy copy:

        m = mu + g (m_t - mu),   v = P00 - g^2 (s^2 - v_t),   g = P00 / s^2

    (``noise_var = 0`` is the hard cell).  A reading the noise put in the neighbouring
    cell moves the estimate by a share ``g`` of what the hard cell would, instead of pinning
    it to a wrong edge.  Matched by a linear update as in :func:`cell_pseudo_measurement`.
    """
    s2 = P00 + noise_var
    sd = _sqrt(s2)
    e = 5.0 * sd
    if z - half_width < mu - e and mu + e < z + half_width:
        return None
    mt, vt = truncated_normal_moments(mu, s2, z - half_width, z + half_width, sd)
    g = P00 / s2
    m = mu + g * (mt - mu)
    v = P00 - g * g * (s2 - vt)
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
        self.noise_var = 0.0

    def retune(self, R: float, half_width_m: float, noise_var: float) -> None:
        """The sensor is noisier than declared (:mod:`.noise`): the measurement variance
        ``R`` (m^2), the cell's half-width (m) and the variance of the soft edges of the
        cell (m^2, :func:`soft_cell_pseudo_measurement`; 0: hard edges)."""
        self.R = float(R)
        self.half_width_m = float(half_width_m)
        self.noise_var = float(noise_var)

    def update(self, kx, ky, zx: float, zy: float) -> tuple:
        """Update the filters ``kx``, ``ky`` with the readings ``zx``, ``zy`` (m); return per
        axis the ``(z, R)`` the filter's update used, or None when that axis was not updated
        (its posterior is the prior).  Both axes in one call: this is on the per-tick path."""
        raise NotImplementedError


class GaussianMeasurement(MeasurementModel):
    """The textbook update: ``z`` with white noise of variance :attr:`R`."""

    name = "gaussian"

    def update(self, kx, ky, zx: float, zy: float) -> tuple:
        kx.update(zx)
        ky.update(zy)
        return (zx, self.R), (zy, self.R)


class CellMeasurement(MeasurementModel):
    """The prior truncated to the reading's cell (see :func:`cell_pseudo_measurement`)."""

    name = "cell"

    def update(self, kx, ky, zx: float, zy: float) -> tuple:
        w = self.half_width_m
        nv = self.noise_var
        if nv > 0.0:
            mx = soft_cell_pseudo_measurement(kx.pos, kx.P00, zx, w, nv)
            my = soft_cell_pseudo_measurement(ky.pos, ky.P00, zy, w, nv)
        else:
            mx = cell_pseudo_measurement(kx.pos, kx.P00, zx, w)
            my = cell_pseudo_measurement(ky.pos, ky.P00, zy, w)
        # None: that axis' posterior is the prior (skip_update, a no-op: not called)
        if mx is not None:
            kx.update(mx[0], mx[1])
        if my is not None:
            ky.update(my[0], my[1])
        return mx, my


#: name (``estimator.measurement_model``) -> strategy class.
MEASUREMENT_MODELS: dict[str, type[MeasurementModel]] = {
    cls.name: cls for cls in (CellMeasurement, GaussianMeasurement)}


def cell_half_width(pitch_m: float, std_m: float) -> float:
    """Half the width of the cell a reading says the ball is in (m): half a pitch, widened
    by two standard deviations of the declared noise beyond quantisation ``std_m`` (m), so a
    reading the noise moved over a boundary still has the ball inside its cell."""
    return 0.5 * pitch_m + 2.0 * std_m


def measurement_from_config(cfg, R: float) -> MeasurementModel:
    """The strategy ``estimator.measurement_model`` names, with the measurement variance ``R``
    (m^2) and the cell of a reading (:func:`cell_half_width` of ``sensor.pitch_m`` and
    ``estimator.measurement_std_m``)."""
    est = cfg.estimator
    return make_measurement_model(str(getattr(est, "measurement_model", MEASUREMENT_MODEL)), R,
                                  cell_half_width(cfg.sensor.pitch_m, est.measurement_std_m))


def make_measurement_model(name: str, R: float, half_width_m: float) -> MeasurementModel:
    """The strategy registered under ``name``; ValueError (one line) for an unknown name."""
    try:
        cls = MEASUREMENT_MODELS[name]
    except KeyError:
        known = ", ".join(repr(k) for k in MEASUREMENT_MODELS)
        raise ValueError(f"estimator.measurement_model must be one of {known}, got {name!r}") from None
    return cls(R, half_width_m)


# --------------------------------------------------------------------------- steady state
# The gain design (offline, :mod:`balancer_daemon.design`) needs the filter's steady-state
# gain ``(K0, K1)`` at the scan period.  It is computed by running the filter's own predict
# and the strategy's own update, so it models the update the estimator really runs.

def _gaussian_steady_state(kf, dt: float, accel_var: float, iterations: int = 20000
                           ) -> tuple[float, float]:
    """The Riccati fixed point, by iterating predict + update until the gain settles."""
    prev = (math.nan, math.nan)
    for _ in range(iterations):
        kf.predict(dt, 0.0, accel_var)
        kf.update(0.0)
        if abs(kf.K0 - prev[0]) < 1e-15 and abs(kf.K1 - prev[1]) < 1e-13:
            break
        prev = (kf.K0, kf.K1)
    return kf.K0, kf.K1


def steady_state_gain(strategy: MeasurementModel, dt: float, accel_var: float,
                      warmup: int = 4000, steps: int = 8000) -> tuple[float, float]:
    r"""Effective steady-state gain ``(K0, K1)`` (1, 1/s) of one axis' filter with this update.

    ``"gaussian"``: the Riccati fixed point (the gain is the same at every step).

    Any other strategy (``"cell"``): the gain depends on where the prior sits in its cell (a
    prior far from the cell edges learns nothing, ``K = 0``; one reaching an edge gets a
    large gain), so there is no fixed point.  The design linearises around the ball held
    at its setpoint: there the reading stays on one cell, the filter runs its own predict
    (at ``dt``, process noise ``accel_var``) and the strategy's own update on that reading,
    its covariance grows until the cell edges bite and shrinks again, a cycle.  The gain (0
    on steps the update skipped) is averaged over ``steps`` scans after ``warmup``: the
    linear observer of the design with this mean gain takes in the same information per
    scan on average.  Deterministic (no random numbers).
    """
    from .kalman import AxisKalman          # local: the filter knows nothing of the strategies
    R = strategy.R
    kx, ky = AxisKalman(R), AxisKalman(R)
    kx.initialize(0.0, 0.0, R, 1.0)
    if isinstance(strategy, GaussianMeasurement):
        return _gaussian_steady_state(kx, dt, accel_var)
    ky.initialize(0.0, 0.0, R, 1.0)
    s0 = s1 = 0.0
    for k in range(warmup + steps):
        kx.predict(dt, 0.0, accel_var)
        ky.predict(dt, 0.0, accel_var)
        # both axes are the same filter on the same reading: one is enough, the strategy's
        # update takes two
        mx, _my = strategy.update(kx, ky, 0.0, 0.0)
        if k >= warmup and mx is not None:
            s0 += kx.K0
            s1 += kx.K1
    return s0 / steps, s1 / steps
