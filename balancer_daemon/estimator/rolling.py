r"""The rolling geometry: where the ball is relative to the plate, from the rolling centre.

Tilting the plate by ``theta`` rolls it under the ball, which moves the ball by
``-r_ball theta`` relative to the plate, so the filter runs on the rolling centre
``xi = x + r_ball theta(phi)`` (whose acceleration is the still-plate forward model) and

    x = xi - r_ball theta(phi),   x' = xi' - r_ball theta'(phi, phi')

with the servo's rate ``phi' = (c - phi) / tau`` of its first-order lag towards the command
``c``.  The linkage itself is :func:`balancer_daemon.model.linkage_tilts`.
"""

from __future__ import annotations

from ..model import linkage_tilts

__all__ = ["RollingGeometry"]


class RollingGeometry:
    """``r_ball theta`` and ``r_ball theta'`` of both axes for a servo state.

    Parameters
    ----------
    r_ball : float
        Rolling radius, m (0 turns the geometry off: ``xi = x``).
    r_p, d : float
        Linkage lengths, m.
    tau_s : float
        Servo lag time constant, s (0: the servo is at its command, no rate).
    """

    __slots__ = ("r_ball", "r_p", "d", "tau_s")

    def __init__(self, r_ball: float, r_p: float, d: float, tau_s: float):
        self.r_ball, self.r_p, self.d = float(r_ball), float(r_p), float(d)
        self.tau_s = float(tau_s)

    def offsets(self, px: float, py: float, cx: float, cy: float
                ) -> tuple[float, float, float, float]:
        """``(r theta_x, r theta_x', r theta_y, r theta_y')`` (m, m/s) for the servo angles
        ``px, py`` and commands ``cx, cy`` in effect (rad): ``xi - x`` and ``xi' - x'``."""
        tau = self.tau_s
        if tau > 0.0:
            return linkage_tilts(px, (cx - px) / tau, py, (cy - py) / tau, self.r_p, self.d,
                                 self.r_ball)
        return linkage_tilts(px, 0.0, py, 0.0, self.r_p, self.d, self.r_ball)
