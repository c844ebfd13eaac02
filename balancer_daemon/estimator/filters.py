r"""Both axes' filters as one part: predict, update, start, and the filterpy replay trace.

The estimator runs its two :class:`~.kalman.AxisKalman` filters in step (the same instants,
the same ``dt`` and process noise), so :class:`FilterPair` does each operation for both in
one call: :meth:`FilterPair.predict` is :meth:`~.kalman.AxisKalman.predict` of each,
:meth:`FilterPair.update` runs the measurement strategy and the guard against a numerically
broken state.

Trace: when :attr:`FilterPair.trace` is a list, every operation is appended to it, with
what it produced, so a test can replay it through filterpy: ``("predict", dt, ux, uy,
accel_var, prior_x, prior_y)``, ``("update", (zx, Rx) | None, (zy, Ry) | None, post_x,
post_y)`` (the measurement and variance actually used per axis, None when the cell told
nothing), ``("skip",)`` (gated out / missing: posterior = prior), ``("noise", Qx, Qy,
prior_x, prior_y)`` (a manoeuvre: predict with ``F = I`` and ``Q = [[q00, q01], [q01,
q11]]``) and ``("init", xi_x, xi_y, xi_vx, xi_vy, R, v_var)`` (the state the filters
started from).

Units: m, m/s, m/s^2, s.  No numpy on this path.
"""

from __future__ import annotations

from . import maneuver as _mv
from .kalman import AxisKalman

__all__ = ["FilterPair"]


def _snapshot(kf: AxisKalman, updated: bool):
    """What a test compares with filterpy after an update (None: the axis was skipped)."""
    if not updated:
        return None
    return (kf.x_post, kf.P_post, kf.K, kf.S, kf.y)


class FilterPair:
    """The x and y filters, run in step.

    Parameters
    ----------
    R : float
        Measurement variance of one coordinate, m^2.

    Attributes
    ----------
    kx, ky : AxisKalman
        The filters (the same objects for the filters' whole life).
    trace : list or None
        When a list, every operation is appended to it (see the module doc).
    maneuvers : int
        Covariance inflations on a large innovation (:meth:`widen`).
    """

    __slots__ = ("kx", "ky", "trace", "maneuvers")

    def __init__(self, R: float):
        self.kx = AxisKalman(R)
        self.ky = AxisKalman(R)
        self.trace: list | None = None
        self.maneuvers = 0

    def predict(self, dt: float, ux: float, uy: float, accel_var: float) -> None:
        """:meth:`AxisKalman.predict` of both filters by ``dt`` (s) under ``ux``, ``uy``
        (m/s^2), process noise ``accel_var`` ((m/s^2)^2), in one call."""
        kx, ky = self.kx, self.ky
        kx.predict(dt, ux, accel_var)
        ky.predict(dt, uy, accel_var)
        if self.trace is not None:
            self.trace.append(("predict", dt, ux, uy, accel_var,
                               (kx.x_prior, kx.P_prior), (ky.x_prior, ky.P_prior)))

    def skip(self) -> None:
        """No measurement (missing or gated out): the posteriors are the priors."""
        if self.trace is not None:
            self.trace.append(("skip",))

    def start(self, xi_x: float, xi_vx: float, xi_y: float, xi_vy: float, R: float,
              v_var: float) -> None:
        """Start both filters from a state (m, m/s), position variance ``R`` (m^2) and
        velocity variance ``v_var`` (m^2/s^2)."""
        kx, ky = self.kx, self.ky
        kx.initialize(xi_x, xi_vx, R, v_var)
        ky.initialize(xi_y, xi_vy, R, v_var)
        if self.trace is not None:
            self.trace.append(("init", kx.pos, ky.pos, kx.vel, ky.vel, R, v_var))

    def widen(self, yx: float, sx: float, yy: float, sy: float, on_x: bool, on_y: bool
              ) -> None:
        """A manoeuvre seen in the innovations (:func:`~.maneuver.widen`)."""
        _mv.widen(self.kx, self.ky, yx, sx, yy, sy, on_x, on_y, self.trace)
        self.maneuvers += 1

    def update(self, measurement, zx: float, zy: float) -> tuple | None:
        """Update both filters with the readings ``zx``, ``zy`` (m, the filters' coordinate)
        through the ``measurement`` strategy; its per-axis ``(z, R)`` (or None), or None
        when the result is not finite (the caller restarts the filters: never propagate a
        NaN)."""
        kx, ky = self.kx, self.ky
        used = measurement.update(kx, ky, zx, zy)
        if self.trace is not None:
            mx, my = used
            self.trace.append(("update", mx, my, _snapshot(kx, mx is not None),
                               _snapshot(ky, my is not None)))
        # AxisKalman.is_finite of both, inlined
        s = (kx.pos + kx.vel + kx.P00 + kx.P01 + kx.P11
             + ky.pos + ky.vel + ky.P00 + ky.P01 + ky.P11)
        if s - s == 0.0 and kx.P00 > 0.0 and kx.P11 > 0.0 and ky.P00 > 0.0 and ky.P11 > 0.0:
            return used
        return None
