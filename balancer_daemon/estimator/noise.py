r"""Sensor noise the config does not declare, measured from the readings themselves.

The beam grid reports the centroid of the shadowed beams: a multiple of half its pitch
``p`` (``sensor.pitch_m``), nothing in between.  Noise beyond that quantisation (electrical
noise, a sensor that interpolates, a grid with a finer pitch than declared) puts readings
*off* that lattice, and how far off tells how large the noise is, without any model of the
ball: the offset of a reading from the lattice of period ``T = p / 2`` is the noise
``n ~ N(0, s^2)`` wrapped onto ``[-T/2, T/2)``.  For a wrapped normal

    E[exp(i 2 pi z / T)] = exp(i 2 pi c / T) exp(-2 pi^2 s^2 / T^2)

(``c`` the lattice offset, unknown and irrelevant), so the mean resultant length ``R`` of
the phases ``2 pi z / T`` gives the noise directly:

    s^2 = -T^2 / (2 pi^2) ln R

``R`` is an exponentially weighted mean over the readings of both axes (time constant
``window_s``); a sensor without extra noise keeps ``R = 1`` exactly (its readings are
integer multiples of ``T``), so ``s = 0`` and nothing changes.  The estimator then uses

    measurement_std = sqrt(declared^2 + s^2),  clipped to ``max_std_m``

for its measurement variance ``R`` (gate, start) and the cell model's cell (wider, and with
soft edges, :func:`cell_for_noise`), and
only once it differs from what it uses now by more than :data:`HYSTERESIS` (relative, or of
``T / 100`` when that is larger), so the filter is not retuned at every scan.  The declared value is a floor: the adaptation
never trusts the sensor more than the config says.

Beyond ``s ~ T / 2`` the phases are nearly uniform and ``R`` is lost in its own sampling
noise (about ``1 / sqrt(n)`` for ``n`` readings): the estimate then saturates, which the
clip at ``max_std_m`` bounds.  Noise that stays on the lattice (a flickering beam that
moves the centroid by a whole half-pitch) is not seen here; outliers are the gate's.

Units: SI (m, s).  No numpy on this path.
"""

from __future__ import annotations

import math

from .measurement import cell_half_width

__all__ = ["LatticeNoise", "cell_for_noise", "HYSTERESIS", "MIN_RESULTANT", "MIN_WEIGHT",
           "RETUNE_EVERY", "WIDEN_SIGMAS", "SOFT_SHARE"]

#: Relative change of the effective measurement std below which the filter keeps its own.
HYSTERESIS = 0.05
#: The estimate counts once the readings weigh this much of the window (``1 - e^-0.7``:
#: about 0.7 of ``window_s`` of readings).
MIN_WEIGHT = 0.5
#: The estimate is re-evaluated every this many scans (the average moves slowly; the
#: logarithm need not run on every tick).
RETUNE_EVERY = 10
#: The cell model's cell grows by this many standard deviations of the noise found beyond
#: the declared one (the declared noise widens it by two, as always) ...
WIDEN_SIGMAS = 1.0
#: ... and its edges are softened by this share of that noise (a Gaussian edge of that
#: standard deviation, :func:`~.measurement.soft_cell_pseudo_measurement`).
SOFT_SHARE = 0.5
#: ``R`` is floored here before the logarithm (a uniform phase: no information).
MIN_RESULTANT = 1e-6

_TWO_PI = 2.0 * math.pi
_RETUNE_READINGS = 2 * RETUNE_EVERY          # two readings (x, y) per scan
_cos, _sin, _sqrt, _log = math.cos, math.sin, math.sqrt, math.log


def cell_for_noise(pitch_m: float, declared_std_m: float, extra_std_m: float
                   ) -> tuple[float, float]:
    """The cell model's ``(half_width_m, soft_edge_var_m2)`` for a reading with the declared
    noise and ``extra_std_m`` more (m): the declared cell ``pitch / 2 + 2 declared``, wider by
    :data:`WIDEN_SIGMAS` ``extra`` and with edges softened by :data:`SOFT_SHARE` ``extra``.

    Neither alone: a hard cell wide enough to hold the noise pins the estimate to a wrong
    edge on the readings that still fall outside it (the ball was lost from such velocity
    jumps); edges softened by all of the noise let every flicker move the estimate, which
    costs the hold.
    """
    soft = SOFT_SHARE * extra_std_m
    return cell_half_width(pitch_m, declared_std_m) + WIDEN_SIGMAS * extra_std_m, soft * soft


class LatticeNoise:
    """Online estimate of the noise on the grid's readings beyond quantisation.

    Parameters
    ----------
    pitch_m : float
        Beam pitch, m; the readings' lattice has period ``pitch / 2``.
    declared_std_m : float
        The config's ``estimator.measurement_std_m`` (m): the floor of :attr:`std_m`.
    window_s : float
        Time constant of the phase average, s; 0 switches the estimate off.
    max_std_m : float
        Ceiling of :attr:`std_m`, m.
    period_s : float
        Time between two readings (the scan period), s.

    Attributes
    ----------
    std_m : float
        The measurement std the estimator should use now, m (``declared_std_m`` until the
        readings show more noise).
    noise_m : float
        The last estimate of the extra noise ``s``, m (0 before any reading).
    readings : int
        Readings taken in.
    """

    __slots__ = ("period_T", "declared", "max_std", "_alpha", "_beta", "_k", "_c", "_s", "_w",
                 "std_m", "noise_m", "_taken", "_due")

    def __init__(self, pitch_m: float, declared_std_m: float, window_s: float,
                 max_std_m: float, period_s: float = 0.005):
        self.period_T = 0.5 * float(pitch_m)
        self.declared = float(declared_std_m)
        self.max_std = max(float(max_std_m), self.declared)
        w, per = float(window_s), float(period_s)
        # one pooled reading per axis per scan: 2 readings per scan period
        self._alpha = (1.0 - math.exp(-per / (2.0 * w))) if (w > 0.0 and per > 0.0) else 0.0
        # what observe() needs, computed once (per-tick path)
        self._beta = 1.0 - self._alpha
        self._k = _TWO_PI / self.period_T if self.period_T > 0.0 else 0.0
        self.reset()

    @classmethod
    def from_config(cls, cfg) -> "LatticeNoise":
        """From ``sensor.pitch_m``, ``estimator.measurement_std_m``,
        ``estimator.noise_window_s``, ``estimator.noise_max_std_m`` and the scan rate."""
        est = cfg.estimator
        return cls(cfg.sensor.pitch_m, est.measurement_std_m, getattr(est, "noise_window_s", 0.0),
                   getattr(est, "noise_max_std_m", 0.0), 1.0 / cfg.sensor.scan_rate_hz)

    @property
    def enabled(self) -> bool:
        """The estimate runs at all (``window_s > 0``)."""
        return self._alpha > 0.0

    def reset(self) -> None:
        """Forget the readings (a new sensor): back to the declared noise."""
        self._c = self._s = self._w = 0.0
        self.std_m = self.declared
        self.noise_m = 0.0
        self._taken = 0                     # readings up to the last retune point
        self._due = RETUNE_EVERY

    def observe(self, zx: float, zy: float) -> bool:
        """Take in one reading ``(zx, zy)`` (m, sensor frame, finite); return True when
        :attr:`std_m` changed (the estimator should retune its measurement update)."""
        a = self._alpha
        if a == 0.0:
            return False
        k = self._k
        px, py = k * zx, k * zy
        b = self._beta
        # exponentially weighted sums of the phasors and of the weights (unbiased early on)
        self._c = b * (b * self._c + a * _cos(px)) + a * _cos(py)
        self._s = b * (b * self._s + a * _sin(px)) + a * _sin(py)
        self._w = b * (b * self._w + a) + a
        due = self._due - 1                 # scans to the next retune (a small int)
        if due:
            self._due = due
            return False
        self._due = RETUNE_EVERY
        self._taken += _RETUNE_READINGS
        return self._retune()

    @property
    def readings(self) -> int:
        """Readings taken in (two per :meth:`observe`)."""
        return self._taken + 2 * (RETUNE_EVERY - self._due)

    def _retune(self) -> bool:
        w = self._w
        if w < MIN_WEIGHT:              # too few readings yet for a figure
            return False
        c, s = self._c / w, self._s / w
        r = _sqrt(c * c + s * s)
        r = MIN_RESULTANT if r < MIN_RESULTANT else (1.0 if r > 1.0 else r)
        T = self.period_T
        # s^2 = -T^2 / (2 pi^2) ln R
        var = -T * T / (2.0 * math.pi * math.pi) * _log(r)
        self.noise_m = _sqrt(var)
        # measurement_std = sqrt(declared^2 + s^2), clipped to [declared, max]
        std = _sqrt(self.declared * self.declared + var)
        std = self.max_std if std > self.max_std else std
        cur = self.std_m
        if abs(std - cur) <= HYSTERESIS * max(cur, 0.01 * T):
            return False
        self.std_m = std
        return True
