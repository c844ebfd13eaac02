"""The IR beam grid under the plate, as the firmware sees it.

Geometry
--------
Each axis has a row of beams: straight lines across the plate, parallel to the other axis,
at the positions ``k * pitch`` for every integer ``k`` with ``|k * pitch| <= L/2``.  So a
beam runs through the plate centre, the beams sit on the *edges* of the ``pitch``-wide cells
(not at their centres), and with the reference rig (L = 100 mm, pitch = 2.5 mm) there are
41 beams per axis, the outermost ones on the plate edges.

The beams are at the height of the ball's equator, so the ball shadows a beam when the
beam's line passes *strictly* within ``r_ball`` of the ball centre (a tangent beam is not
shadowed).  The firmware reports, per axis, the centroid of the shadowed beams: a run of
consecutive beams ``k_lo .. k_hi`` gives ``(k_lo + k_hi) / 2 * pitch``, a multiple of
``pitch / 2``.  A 20 mm ball on a 2.5 mm grid shadows 8 beams per axis at almost every
position (7 when its edges fall exactly on beams); near an edge of the plate the shadow is
cut by the end of the grid, so fewer beams are shadowed and the centroid is biased toward
the plate centre (as on the real grid).

Output
------
``scan(x, y, on_plate)`` returns ``(x_m, y_m, present, beam_count)`` or ``None`` for a
dropped frame.  ``beam_count`` is the number of shadowed beams of both axes together
(16 for the 20 mm ball in the interior).  When no beam of an axis is shadowed, or the ball
is off the plate, the frame says ball-absent: ``(0.0, 0.0, False, 0)``.

Imperfections (sim only): with probability ``dropout_prob`` a scan is lost (``None``),
with probability ``outlier_prob`` a present ball is reported at a spurious place (a
centroid drawn uniformly over the grid on each axis: a stray reflection, a flickering
beam), and ``noise_m`` adds zero-mean Gaussian noise of that standard deviation to each
reported coordinate of a present ball.  All draw from the injected random generator (a
``random.Random`` or a ``numpy.random.Generator``): first one uniform draw for the dropout
(only when ``dropout_prob > 0``), then, for a present ball, one uniform draw for the outlier
(only when ``outlier_prob > 0``) and two more for its place if it is one, then one normal
draw per axis (only when ``noise_m > 0``), so a seed reproduces a run exactly.

Axes: the grid's own axes need not be the plate's.  ``axes`` (``sensor.axes``: ``"x,y"``,
``"-x,y"``, ``"y,x"``, ...) says what the two reported coordinates are, see
:func:`~balancer_daemon.model.parse_axes`; the mapping is applied last, to the reading.
"""

from __future__ import annotations

import math
import random

from ..model import parse_axes, plate_to_sensor

__all__ = ["IRGrid"]


class IRGrid:
    """IR beam grid: quantised centroid of the shadowed beams, optional noise and dropouts.

    Parameters
    ----------
    plate_size_m : float
        Plate side ``L``, m; the beams cover ``[-L/2, L/2]`` on each axis.
    pitch_m : float
        Beam spacing, m.
    ball_radius_m : float
        Ball radius, m (beams at the equator: the shadow is the full diameter).
    noise_m : float
        Standard deviation of extra Gaussian noise on each coordinate, m.
    dropout_prob : float
        Probability that a scan's frame is lost.
    outlier_prob : float
        Probability that a present ball is reported at a random place on the grid.
    axes : str
        How the reported coordinates map onto the plate's (``"x,y"``: as they are).
    rng : random.Random or numpy.random.Generator, optional
        Source of the noise and dropouts; ``random.Random(0)`` when omitted.

    Attributes
    ----------
    beams_x, beams_y : int
        Beams per axis (``beams_x`` measure x: lines ``x = k * pitch``).
    """

    def __init__(self, plate_size_m: float, pitch_m: float, ball_radius_m: float,
                 noise_m: float = 0.0, dropout_prob: float = 0.0, rng=None,
                 outlier_prob: float = 0.0, axes: str = "x,y"):
        if not plate_size_m > 0.0 or not pitch_m > 0.0 or not ball_radius_m > 0.0:
            raise ValueError("plate size, pitch and ball radius must be > 0")
        if not noise_m >= 0.0:
            raise ValueError(f"noise_m must be >= 0, got {noise_m!r}")
        if not 0.0 <= dropout_prob <= 1.0:
            raise ValueError(f"dropout_prob must be in [0, 1], got {dropout_prob!r}")
        self.plate_size = float(plate_size_m)
        self.pitch = float(pitch_m)
        self.radius = float(ball_radius_m)
        if not 0.0 <= outlier_prob <= 1.0:
            raise ValueError(f"outlier_prob must be in [0, 1], got {outlier_prob!r}")
        self.noise = float(noise_m)
        self.dropout = float(dropout_prob)
        self.outlier = float(outlier_prob)
        self.axes = parse_axes(axes)
        self._identity = self.axes == ((0, 1.0), (1, 1.0))
        half = 0.5 * self.plate_size
        # largest k with k * pitch <= L/2 (the tolerance keeps an edge beam that rounding
        # would otherwise drop, e.g. 0.05 / 0.0025)
        self._k_max = int(math.floor(half / self.pitch * (1.0 + 1e-12)))
        self.beams_x = self.beams_y = 2 * self._k_max + 1
        self._half = half
        self.rng = rng if rng is not None else random.Random(0)
        if hasattr(self.rng, "gauss"):          # random.Random
            self._uniform, self._normal = self.rng.random, self.rng.gauss
        else:                                   # numpy.random.Generator
            gen = self.rng
            self._uniform = lambda: float(gen.random())
            self._normal = lambda mu, sigma: float(gen.normal(mu, sigma))

    @classmethod
    def from_config(cls, cfg, rng=None) -> "IRGrid":
        """From a whole Config: ``rig.L``, ``rig.r_ball`` and the ``sensor`` section."""
        s = cfg.sensor
        if rng is None:
            rng = random.Random(cfg.sim.seed)
        return cls(cfg.rig.L, s.pitch_m, cfg.rig.r_ball, s.noise_m, s.dropout_prob, rng,
                   s.outlier_prob, s.axes)

    def beam_positions(self) -> list[float]:
        """Positions of the beams of one axis, m (the same on both axes)."""
        return [k * self.pitch for k in range(-self._k_max, self._k_max + 1)]

    def shadowed(self, c: float) -> tuple[int, int]:
        """Index range ``(k_lo, k_hi)`` of the beams shadowed on one axis by a ball centred at
        ``c``; empty when ``k_lo > k_hi``."""
        p, r, km = self.pitch, self.radius, self._k_max
        # |k p - c| < r  <=>  (c - r)/p < k < (c + r)/p
        lo = math.floor((c - r) / p) + 1
        hi = math.ceil((c + r) / p) - 1
        return (lo if lo > -km else -km, hi if hi < km else km)

    def scan(self, x: float, y: float, on_plate: bool = True
             ) -> tuple[float, float, bool, int] | None:
        """One full-grid scan of a ball centred at (x, y) (plate frame, m)."""
        if self.dropout > 0.0 and self._uniform() < self.dropout:
            return None
        half = self._half
        if not on_plate or not (-half <= x <= half and -half <= y <= half):
            return (0.0, 0.0, False, 0)
        xlo, xhi = self.shadowed(x)
        ylo, yhi = self.shadowed(y)
        if xlo > xhi or ylo > yhi:
            return (0.0, 0.0, False, 0)
        hp = 0.5 * self.pitch
        xm = (xlo + xhi) * hp
        ym = (ylo + yhi) * hp
        if self.outlier > 0.0 and self._uniform() < self.outlier:
            # a centroid anywhere on the grid: a multiple of pitch/2 within the beams
            span = 4 * self._k_max + 1
            xm = (int(self._uniform() * span) - 2 * self._k_max) * hp
            ym = (int(self._uniform() * span) - 2 * self._k_max) * hp
        if self.noise > 0.0:
            xm += self._normal(0.0, self.noise)
            ym += self._normal(0.0, self.noise)
        if not self._identity:
            xm, ym = plate_to_sensor(self.axes, xm, ym)
        return (xm, ym, True, xhi - xlo + yhi - ylo + 2)
