"""The ball on the plate: fixed-step RK4 of :func:`balancer_daemon.model.plant_derivatives`.

This is the simulator's hot path, so :meth:`Plant.step` does not call the model function.
It evaluates the *same* right-hand side with the arithmetic inlined, in plain floats
(``_make_rk4``):

* the linkage (tilts, their sines and cosines, ``dtheta/dphi``) depends on the servo angles
  only; RK4 needs it at three angles per step (start, midpoint, end), and the end of one
  step is usually the start of the next, so it is cached;
* the linkage's ``sin theta``, ``cos theta`` and ``dtheta/dphi`` without a trig call:
  :func:`balancer_daemon.model.linkage_sin_cos`, the model's one home of that formula;
* the plate's angular velocity, ``g`` along the plate and the rolling-resistance scale are
  computed once per stage input (three per step), not per derivative;
* in ``P'`` the Coriolis, spin-coupling and ``-5/7 Omega_z v`` terms collapse,
  ``5/7 (2 + 2/5 - 1) = 1``; the world velocity is ``q' + Omega x q``; friction is divided
  by the ball mass once.

``tests/test_sim_plant.py`` checks one step against an RK4 over ``model.plant_derivatives``
to 1e-12 (and ``Plant(..., reference=True)`` integrates through ``model.plant_derivatives``
itself, slowly): if the model changes, that test fails and ``_make_rk4`` must follow.

Servo input over a step
-----------------------
:meth:`Plant.step` takes the servo angles at the two ends of the step and makes them linear
in time, so the rate ``(u1 - u0) / h`` is constant over the step; the RK4 stages see ``u0``,
the midpoint (twice) and ``u1``.  :meth:`Plant.step_sampled` takes the servo's own angles
*and* rates at the start, midpoint and end of the step instead.  The simulated rig uses the
latter: linear interpolation of the servo's exponential costs an ``O(h^2)`` error in the
angle that adds up in the ball position (``benchmarks/bench_sim.py`` prints how much),
whereas with the sampled input RK4 keeps its fourth
order as long as the servo's rate is smooth inside each step (the rig splits a step where it
is not).

Leaving the plate
-----------------
The ball leaves the plate when its centre is past an edge, ``|x| > L/2`` or ``|y| > L/2``.
The plant then freezes it where it was at the end of that step (off the plate, velocity
zero), records the crossing time (linearly interpolated inside the step) in
:attr:`Plant.fell_off_at`, and integrates no more.
"""

from __future__ import annotations

import math
from typing import Sequence

from ..model import RigParams, linkage_sin_cos, plant_derivatives

__all__ = ["Plant"]

_K = 5.0 / 7.0


def _linkage(p: RigParams, phx: float, phy: float
             ) -> tuple[float, float, float, float, float, float]:
    """``(sin tx, cos tx, sin ty, cos ty, dtx/dphi_x, dty/dphi_y)`` at the servo angles."""
    kl = p.r_p / p.d
    sx, cx, lx = linkage_sin_cos(phx, kl)
    sy, cy, ly = linkage_sin_cos(phy, kl)
    return (sx, cx, sy, cy, lx, ly)


def _make_rk4(p: RigParams):
    """``rk4(state..., h, input...)``: one RK4 step of ``model.plant_derivatives``.

    The four stages are written out (a function call per stage would cost more).  Each
    stage block is the same right-hand side; the plate block before it sets the plate's
    angular velocity ``Omega = (ox, oy, oz)`` and ``g`` along the plate for the stage's
    servo input, from the linkage ``(sx, cx, sy, cy, lx, ly)`` = (sin, cos of the tilts,
    dtheta/dphi).  Notation of a stage block (see ``model.plant_derivatives``):
    ``xd, yd`` velocity relative to the plate; ``czz = (Omega x q)_z``; ``wx, wy`` the
    tangential world velocity ``q' + Omega x q``; ``bm`` viscous plus rolling resistance
    per unit mass and velocity; ``air`` drag per unit velocity; ``fx, fy`` the tangential
    right-hand side ``g_t - centrifugal + 2/5 r w_n Omega_t + F/m``.
    """
    K = _K
    K2 = 1.0 - _K                         # 2/7: xd + (Omega x q)_x = px - 2/7 Omega_z v
    r = p.r_ball
    half = 0.5 * p.L
    g = p.g
    kl = p.r_p / p.d
    bm0 = p.b / p.m_ball
    km = p.k_drag / p.m_ball
    mug = p.mu_r * p.g
    inv_eps = 1.0 / p.epsilon
    r04 = 0.4 * r
    inv_r = 1.0 / r
    linkage = linkage_sin_cos
    hypot = math.hypot
    tanh = math.tanh

    def rk4(x, y, px, py, s, h, lk0, pd0x, pd0y, pmx, pmy, pdmx, pdmy, p1x, p1y, pd1x, pd1y):
        # ---- stage 1: input at the start (linkage lk0 cached from the last step's end)
        sx, cx, sy, cy, lx, ly = lk0
        txd = lx * pd0x
        ox = -ly * pd0y
        oy = txd * cy
        oz = txd * sy
        koz = K * oz
        rox = r * ox
        roy = r * oy
        gsx = g * sx
        gsy = g * sy * cx
        rollc = mug * cx * cy
        uu = x - half
        vv = y - half
        ozu = oz * uu
        ozv = oz * vv
        xd = px - roy + koz * vv
        yd = py + rox - koz * uu
        czz = ox * vv - oy * uu
        wx = px - K2 * ozv
        wy = py + K2 * ozu
        vrel = hypot(xd, yd)
        bm = bm0 + rollc * tanh(vrel * inv_eps) / vrel if vrel > 0.0 else bm0
        air = km * hypot(wx, wy, czz)
        rwn = r04 * (s - oz)
        fx = gsx - oy * czz + oz * (ozu - rox) + rwn * ox - bm * xd - air * wx
        fy = gsy - oz * (roy - ozv) + ox * czz + rwn * oy - bm * yd - air * wy
        a1 = xd
        a2 = yd
        a3 = K * fx + oz * yd
        a4 = K * fy - oz * xd
        a5 = -(ox * xd + oy * yd) * inv_r
        # ---- stages 2 and 3: input at the midpoint
        sx, cx, lx = linkage(pmx, kl)
        sy, cy, ly = linkage(pmy, kl)
        txd = lx * pdmx
        ox = -ly * pdmy
        oy = txd * cy
        oz = txd * sy
        koz = K * oz
        rox = r * ox
        roy = r * oy
        gsx = g * sx
        gsy = g * sy * cx
        rollc = mug * cx * cy
        hh = 0.5 * h
        x2 = x + hh * a1
        y2 = y + hh * a2
        px2 = px + hh * a3
        py2 = py + hh * a4
        s2 = s + hh * a5
        uu = x2 - half
        vv = y2 - half
        ozu = oz * uu
        ozv = oz * vv
        xd = px2 - roy + koz * vv
        yd = py2 + rox - koz * uu
        czz = ox * vv - oy * uu
        wx = px2 - K2 * ozv
        wy = py2 + K2 * ozu
        vrel = hypot(xd, yd)
        bm = bm0 + rollc * tanh(vrel * inv_eps) / vrel if vrel > 0.0 else bm0
        air = km * hypot(wx, wy, czz)
        rwn = r04 * (s2 - oz)
        fx = gsx - oy * czz + oz * (ozu - rox) + rwn * ox - bm * xd - air * wx
        fy = gsy - oz * (roy - ozv) + ox * czz + rwn * oy - bm * yd - air * wy
        b1 = xd
        b2 = yd
        b3 = K * fx + oz * yd
        b4 = K * fy - oz * xd
        b5 = -(ox * xd + oy * yd) * inv_r
        x2 = x + hh * b1
        y2 = y + hh * b2
        px2 = px + hh * b3
        py2 = py + hh * b4
        s2 = s + hh * b5
        uu = x2 - half
        vv = y2 - half
        ozu = oz * uu
        ozv = oz * vv
        xd = px2 - roy + koz * vv
        yd = py2 + rox - koz * uu
        czz = ox * vv - oy * uu
        wx = px2 - K2 * ozv
        wy = py2 + K2 * ozu
        vrel = hypot(xd, yd)
        bm = bm0 + rollc * tanh(vrel * inv_eps) / vrel if vrel > 0.0 else bm0
        air = km * hypot(wx, wy, czz)
        rwn = r04 * (s2 - oz)
        fx = gsx - oy * czz + oz * (ozu - rox) + rwn * ox - bm * xd - air * wx
        fy = gsy - oz * (roy - ozv) + ox * czz + rwn * oy - bm * yd - air * wy
        c1 = xd
        c2 = yd
        c3 = K * fx + oz * yd
        c4 = K * fy - oz * xd
        c5 = -(ox * xd + oy * yd) * inv_r
        # ---- stage 4: input at the end
        sx, cx, lx = linkage(p1x, kl)
        sy, cy, ly = linkage(p1y, kl)
        lk1 = (sx, cx, sy, cy, lx, ly)
        txd = lx * pd1x
        ox = -ly * pd1y
        oy = txd * cy
        oz = txd * sy
        koz = K * oz
        rox = r * ox
        roy = r * oy
        gsx = g * sx
        gsy = g * sy * cx
        rollc = mug * cx * cy
        x2 = x + h * c1
        y2 = y + h * c2
        px2 = px + h * c3
        py2 = py + h * c4
        s2 = s + h * c5
        uu = x2 - half
        vv = y2 - half
        ozu = oz * uu
        ozv = oz * vv
        xd = px2 - roy + koz * vv
        yd = py2 + rox - koz * uu
        czz = ox * vv - oy * uu
        wx = px2 - K2 * ozv
        wy = py2 + K2 * ozu
        vrel = hypot(xd, yd)
        bm = bm0 + rollc * tanh(vrel * inv_eps) / vrel if vrel > 0.0 else bm0
        air = km * hypot(wx, wy, czz)
        rwn = r04 * (s2 - oz)
        fx = gsx - oy * czz + oz * (ozu - rox) + rwn * ox - bm * xd - air * wx
        fy = gsy - oz * (roy - ozv) + ox * czz + rwn * oy - bm * yd - air * wy
        d1 = xd
        d2 = yd
        d3 = K * fx + oz * yd
        d4 = K * fy - oz * xd
        d5 = -(ox * xd + oy * yd) * inv_r
        h6 = h / 6.0
        return (x + h6 * (a1 + 2.0 * (b1 + c1) + d1), y + h6 * (a2 + 2.0 * (b2 + c2) + d2),
                px + h6 * (a3 + 2.0 * (b3 + c3) + d3), py + h6 * (a4 + 2.0 * (b4 + c4) + d4),
                s + h6 * (a5 + 2.0 * (b5 + c5) + d5), (ox, oy, oz), lk1)

    return rk4


class Plant:
    """Ball on the tilting plate, integrated with fixed-step RK4.

    Parameters
    ----------
    params : RigParams
    x, y : float
        Initial ball position from the plate centre, m.
    vx, vy : float
        Initial ball velocity relative to the plate, m/s (the plate starts level and still).
    reference : bool
        Integrate through ``model.plant_derivatives`` (slow) instead of the inlined copy.

    Attributes
    ----------
    t : float
        Integrated time, s (the sum of the step lengths).
    u : tuple of 4 floats
        ``(phi_x, phi_y, phidot_x, phidot_y)`` the last step ended with (zero at first).
    fell_off_at : float or None
        When the ball's centre crossed the plate edge, s (plant time).
    """

    def __init__(self, params: RigParams, x: float = 0.0, y: float = 0.0, vx: float = 0.0,
                 vy: float = 0.0, *, reference: bool = False):
        self.params = params
        self.reference = bool(reference)
        self.t = 0.0
        self.fell_off_at: float | None = None
        self.u: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
        # level, still plate: Omega = 0, so P = velocity relative to the plate
        self._x, self._y = float(x), float(y)
        self._px, self._py, self._s = float(vx), float(vy), 0.0
        self._half = 0.5 * params.L
        self._r = params.r_ball
        self._omega = (0.0, 0.0, 0.0)     # plate angular velocity the last step ended with
        self._rk4 = _make_rk4(params)
        self._lk_phi = (0.0, 0.0)         # linkage cache: angles of the last step's end
        self._lk = _linkage(params, 0.0, 0.0)
        self._check_edge(None, None, 0.0)

    # ------------------------------------------------------------------ read-out

    @property
    def on_plate(self) -> bool:
        return self.fell_off_at is None

    @property
    def x(self) -> float:
        return self._x

    @property
    def y(self) -> float:
        return self._y

    @property
    def velocity(self) -> tuple[float, float]:
        """``(x', y')`` relative to the plate, m/s: ``model.ball_velocity`` of the state and
        the input the last step ended with; zero once the ball has left the plate."""
        if self.fell_off_at is not None:
            return (0.0, 0.0)
        ox, oy, oz = self._omega
        r = self._r
        return (self._px - r * oy + _K * oz * (self._y - self._half),
                self._py + r * ox - _K * oz * (self._x - self._half))

    @property
    def vx(self) -> float:
        return self.velocity[0]

    @property
    def vy(self) -> float:
        return self.velocity[1]

    @property
    def state(self) -> tuple[float, float, float, float, float]:
        """The model state ``(x, y, P_x, P_y, s)`` (see ``balancer_daemon.model``)."""
        return (self._x, self._y, self._px, self._py, self._s)

    # ------------------------------------------------------------------ disturbances

    def kick(self, dvx: float, dvy: float) -> None:
        """Change the ball's velocity relative to the plate instantly by (dvx, dvy) m/s.

        ``P`` differs from the relative velocity by terms of position and plate motion
        only, so the kick adds to ``P``; the spin about the plate normal is untouched.
        Nothing happens once the ball is off the plate.
        """
        if self.fell_off_at is None:
            self._px += float(dvx)
            self._py += float(dvy)

    # ------------------------------------------------------------------ integration

    def step(self, h: float, u0: Sequence[float], u1: Sequence[float]) -> None:
        """One RK4 step of ``h`` s, servo angles linear in time from ``u0`` to ``u1`` (rad)."""
        p0x, p0y = u0[0], u0[1]
        p1x, p1y = u1[0], u1[1]
        pdx = (p1x - p0x) / h
        pdy = (p1y - p0y) / h
        self.step_sampled(h, (p0x, p0y, pdx, pdy),
                          (0.5 * (p0x + p1x), 0.5 * (p0y + p1y), pdx, pdy), (p1x, p1y, pdx, pdy))

    def step_sampled(self, h: float, ua: Sequence[float], um: Sequence[float],
                     ub: Sequence[float]) -> None:
        """One RK4 step of ``h`` s given the servo input ``(phi_x, phi_y, phidot_x, phidot_y)``
        at the step's start ``ua``, midpoint ``um`` and end ``ub`` (the rates just inside
        the step: at a PWM edge on the end, the rate before the edge)."""
        t0 = self.t
        self.t = t0 + h
        self.u = ub
        if self.fell_off_at is not None:
            return
        x0, y0 = self._x, self._y
        if self.reference:
            self._advance_reference(h, ua, um, ub, t0)
        else:
            p0x, p0y = ua[0], ua[1]
            lk_phi = self._lk_phi
            lk0 = (self._lk if lk_phi[0] == p0x and lk_phi[1] == p0y
                   else _linkage(self.params, p0x, p0y))
            p1x, p1y = ub[0], ub[1]
            (self._x, self._y, self._px, self._py, self._s, self._omega, self._lk) = self._rk4(
                x0, y0, self._px, self._py, self._s, h, lk0, ua[2], ua[3],
                um[0], um[1], um[2], um[3], p1x, p1y, ub[2], ub[3])
            self._lk_phi = (p1x, p1y)
        half = self._half
        x1, y1 = self._x, self._y
        if x1 > half or x1 < -half or y1 > half or y1 < -half:
            self._check_edge(x0, y0, t0)

    def _advance_reference(self, h, ua, um, ub, t0) -> None:
        p = self.params
        st = self.state
        k1 = plant_derivatives(t0, st, ua, p)
        k2 = plant_derivatives(t0 + 0.5 * h, [a + 0.5 * h * b for a, b in zip(st, k1)], um, p)
        k3 = plant_derivatives(t0 + 0.5 * h, [a + 0.5 * h * b for a, b in zip(st, k2)], um, p)
        k4 = plant_derivatives(t0 + h, [a + h * b for a, b in zip(st, k3)], ub, p)
        (self._x, self._y, self._px, self._py, self._s) = (
            a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(st, k1, k2, k3, k4))
        _sx, _cx, sy, cy, lx, ly = _linkage(p, ub[0], ub[1])
        self._omega = (-ly * ub[3], lx * ub[2] * cy, lx * ub[2] * sy)

    def _check_edge(self, x0: float | None, y0: float | None, t0: float) -> None:
        """Freeze the ball if its centre is past an edge; interpolate the crossing time."""
        half = self._half
        x1, y1 = self._x, self._y
        if abs(x1) <= half and abs(y1) <= half:
            return
        frac = 0.0
        if x0 is not None:
            # first crossing along the straight segment from (x0, y0) to (x1, y1)
            frac = 1.0
            for a0, a1 in ((x0, x1), (y0, y1)):
                if abs(a1) > half and a1 != a0:
                    edge = half if a1 > 0.0 else -half
                    frac = min(frac, max(0.0, (edge - a0) / (a1 - a0)))
        self.fell_off_at = t0 + frac * (self.t - t0)
        self._px = self._py = self._s = 0.0
        self._omega = (0.0, 0.0, 0.0)
