r"""The per-axis Kalman filter: state ``[x, x']``, position measured, in plain floats.

This is the textbook linear Kalman filter of :class:`filterpy.kalman.KalmanFilter`, written
out for the 2x2 case: filterpy's numpy path is far too slow on these tiny matrices for the
lock-step simulator.  The equations are filterpy's, line by line (the Joseph-form covariance
update included); ``tests/test_estimator.py`` replays every predict/update of the estimator
through ``filterpy.kalman.KalmanFilter`` and filterpy's procedural ``predict``/``update`` and
requires agreement to 1e-12.  How a reading becomes ``(z, R)`` is the measurement model's
business (:mod:`.measurement`), not the filter's.
"""

from __future__ import annotations

import math

__all__ = ["AxisKalman", "measurement_variance"]


def measurement_variance(pitch_m: float, measurement_std_m: float = 0.0) -> float:
    """Measurement noise variance of one coordinate, m^2: quantisation ``pitch^2/12`` plus
    any extra white noise ``measurement_std^2``."""
    return pitch_m * pitch_m / 12.0 + measurement_std_m * measurement_std_m


class AxisKalman:
    r"""Kalman filter of one axis, state ``[x, x']`` (m, m/s), position measured.

    The same algebra as :class:`filterpy.kalman.KalmanFilter` with ``dim_x=2, dim_z=1``,
    ``H = [[1, 0]]``, hand-unrolled.  Attributes mirror filterpy's so a test can compare
    them one to one (the 2x2 views are built on access; the hot path stores flat floats).

    Attributes
    ----------
    pos, vel : float
        Current state estimate, m and m/s (filterpy's ``x``, see :attr:`x`).
    P00, P01, P11 : float
        Covariance (symmetric), m^2, m^2/s, m^2/s^2 (filterpy's ``P``, see :attr:`P`).
    R : float
        Measurement variance, m^2.
    x_prior, P_prior : tuple
        State ``(pos, vel)`` and covariance ``((P00, P01), (P01, P11))`` after the last
        predict.
    x_post, P_post : tuple
        The same after the last update (or the prior when the frame was missing/gated):
        always the present state, which only these methods change.
    y : float
        Innovation (residual) of the last update, m.
    S : float
        Innovation variance ``H P H' + R`` of the last update, m^2.
    K : tuple
        Kalman gain ``(K0, K1)`` of the last update (1, 1/s).
    dt, u, accel_var : float
        Step, control input (m/s^2) and process-noise variance ((m/s^2)^2) of the last
        predict: ``F``, ``B`` and ``Q`` follow from them.
    """

    __slots__ = ("pos", "vel", "P00", "P01", "P11", "R", "_pri", "y", "S", "K0", "K1",
                 "dt", "u", "accel_var")

    def __init__(self, R: float):
        self.R = float(R)
        self.initialize(0.0, 0.0, self.R, 1.0)

    def initialize(self, pos: float, vel: float, P00: float, P11: float, P01: float = 0.0) -> None:
        """Start from a state and a covariance (m, m/s; m^2, m^2/s^2, m^2/s)."""
        self.pos, self.vel = float(pos), float(vel)
        self.P00, self.P01, self.P11 = float(P00), float(P01), float(P11)
        self._pri = (self.pos, self.vel, self.P00, self.P01, self.P11)
        self.y = 0.0
        self.S = 0.0
        self.K0 = self.K1 = 0.0
        self.dt = 0.0
        self.u = 0.0
        self.accel_var = 0.0

    # filterpy-shaped views (not on the hot path)
    @property
    def x(self) -> tuple[float, float]:
        """State ``(pos, vel)``."""
        return (self.pos, self.vel)

    @property
    def P(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Covariance as nested tuples."""
        return ((self.P00, self.P01), (self.P01, self.P11))

    @property
    def x_prior(self) -> tuple[float, float]:
        return self._pri[0], self._pri[1]

    @property
    def P_prior(self) -> tuple[tuple[float, float], tuple[float, float]]:
        p = self._pri
        return ((p[2], p[3]), (p[3], p[4]))

    @property
    def x_post(self) -> tuple[float, float]:
        return (self.pos, self.vel)

    @property
    def P_post(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return self.P

    @property
    def K(self) -> tuple[float, float]:
        return (self.K0, self.K1)

    @property
    def F(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """State transition of the last predict."""
        return ((1.0, self.dt), (0.0, 1.0))

    @property
    def B(self) -> tuple[tuple[float], tuple[float]]:
        """Control matrix of the last predict (input: acceleration)."""
        return ((0.5 * self.dt * self.dt,), (self.dt,))

    @property
    def Q(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Process noise of the last predict: filterpy's ``Q_discrete_white_noise(2, dt, var)``."""
        dt, q = self.dt, self.accel_var
        return ((0.25 * dt ** 4 * q, 0.5 * dt ** 3 * q), (0.5 * dt ** 3 * q, dt ** 2 * q))

    @property
    def mahalanobis(self) -> float:
        """Mahalanobis distance of the last innovation, ``|y| / sqrt(S)`` (0 before any)."""
        return abs(self.y) / math.sqrt(self.S) if self.S > 0.0 else 0.0

    def predict(self, dt: float, u: float, accel_var: float) -> None:
        """Propagate by ``dt`` seconds under the mean acceleration ``u`` (m/s^2).

        ``accel_var`` is the variance of the white, piecewise-constant acceleration noise
        ((m/s^2)^2), as in filterpy's ``Q_discrete_white_noise(dim=2, dt, var)``.
        """
        self.dt, self.u, self.accel_var = dt, u, accel_var
        dt2 = dt * dt
        P01, P11 = self.P01, self.P11
        # x = F x + B u
        pos = self.pos + dt * self.vel + 0.5 * dt2 * u
        vel = self.vel + dt * u
        # P = F P F' + Q
        p11dt = dt * P11
        P00 = self.P00 + dt * P01 + dt * (P01 + p11dt) + 0.25 * dt2 * dt2 * accel_var
        P01 = P01 + p11dt + 0.5 * dt2 * dt * accel_var
        P11 = P11 + dt2 * accel_var
        # (one store a line: a 4+ target assignment builds and unpacks a tuple)
        self.pos = pos
        self.vel = vel
        self.P00 = P00
        self.P01 = P01
        self.P11 = P11
        self._pri = (pos, vel, P00, P01, P11)

    def update(self, z: float, R: float | None = None) -> None:
        """Measurement update with the position ``z`` (m); ``R`` overrides :attr:`R` for
        this call (filterpy's ``update(z, R=...)``)."""
        P00, P01, P11 = self.P00, self.P01, self.P11
        if R is None:
            R = self.R
        x0 = self.pos
        # y = z - H x
        y = z - x0
        # S = H P H' + R
        S = P00 + R
        # K = P H' inv(S)
        SI = 1.0 / S
        K0 = P00 * SI
        K1 = P01 * SI
        # x = x + K y
        pos = x0 + K0 * y
        vel = self.vel + K1 * y
        # P = (I - K H) P (I - K H)' + K R K'      (Joseph form, as filterpy; the shared
        # P01 - K1 P00 computed once)
        a = 1.0 - K0
        c = P01 - K1 * P00
        n00 = a * a * P00 + K0 * K0 * R
        n01 = a * c + K0 * K1 * R
        n11 = P11 - K1 * P01 - K1 * c + K1 * K1 * R
        # (one store a line: a 4+ target assignment builds and unpacks a tuple)
        self.pos = pos
        self.vel = vel
        self.P00 = n00
        self.P01 = n01
        self.P11 = n11
        self.y = y
        self.S = S
        self.K0 = K0
        self.K1 = K1

    def add_noise(self, q00: float, q01: float, q11: float) -> None:
        """``P = P + Q``: a predict with ``F = I`` and this ``Q`` (no time passes).  Used for
        manoeuvres: a velocity jump the model did not see."""
        # P = F P F' + Q  with F = I
        self.P00 = self.P00 + q00
        self.P01 = self.P01 + q01
        self.P11 = self.P11 + q11
        self._pri = (self.pos, self.vel, self.P00, self.P01, self.P11)

    def skip_update(self) -> None:
        """No measurement (missing or gated out): the posterior is the prior (filterpy's
        ``update(None)``): nothing to do, the state stays as the predict left it."""

    def is_finite(self) -> bool:
        """State and covariance are finite and the covariance is positive."""
        s = self.pos + self.vel + self.P00 + self.P01 + self.P11
        return s - s == 0.0 and self.P00 > 0.0 and self.P11 > 0.0

