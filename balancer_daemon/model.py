r"""Physics of the rig: linkage kinematics, per-axis forward/inverse model, coupled 2-D dynamics.

Geometry (see docs/MODEL.md for the derivation and every place it differs from the seed)
----------------------------------------------------------------------------------------
Each axis is a plate of side ``L`` hinged along one edge; a rack, driven by a pinion of
radius ``r_p`` on the servo, lifts the plate at the horizontal distance ``d = L - OS`` from
the hinge through a pin in a slot, so that

    tan(theta) = r_p * phi / d                      (arctan linkage, seed eq. 3)

Plate coordinates ``x, y`` are measured from the plate centre in the sensor's frame; the
hinges are the edges ``x = +L/2`` (tilt ``theta_x``) and ``y = +L/2`` (tilt ``theta_y``), so
the ball centre sits at ``u = x - L/2``, ``v = y - L/2``, ``r_ball`` above the plate in
hinge-centred plate coordinates.  Positive ``phi_x`` lifts the ``-x`` side: the ball
accelerates towards ``+x``.

Per-axis equation of motion (ball rolling without slipping, plate angle prescribed):

    x'' = 5/7 * (g sin(theta) + (x - L/2) theta'^2 + Q/m_ball) - r_ball theta''

which in the small-angle, slow-plate limit is the textbook ``x'' = (5/7) g theta`` of a
solid sphere on an incline.  ``Q`` collects viscous damping, rolling resistance and drag.

Units: SI everywhere (m, kg, rad, s).  Hot-path functions take and return plain floats:
one RK4 step of the plant is on the simulator's critical path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

__all__ = [
    "parse_axes",
    "format_axes",
    "plate_to_sensor",
    "sensor_to_plate",
    "per_axis",
    "estimator_dead_time_s",
    "RigParams",
    "InverseModel",
    "tilt_from_servo",
    "servo_from_tilt",
    "tilt_rate",
    "linkage_tilt",
    "linkage_tilts",
    "linkage_sin_cos",
    "friction_phi_2d",
    "tilt_accel",
    "inverse_model",
    "inverse_model_exact",
    "forward_model",
    "forward_model_exact",
    "axis_acceleration",
    "servo_torque",
    "plant_derivatives",
    "plant_state",
    "ball_velocity",
    "ball_height",
    "ball_energy",
    "plate_orientation",
    "RigLimits",
    "plate_rate_accel",
    "feedforward_accel",
]

#: Rolling solid sphere: m x'' (1 + I/(m r^2)) with I = 2/5 m r^2  ->  7/5.
ROLLING_FACTOR = 7.0 / 5.0


@dataclass(frozen=True)
class RigParams:
    """Rig constants in SI units, flattened from the ``rig`` and ``friction`` config sections.

    Parameters
    ----------
    L : float
        Plate side length, m.
    OS : float
        Rack attachment offset from the far plate edge, m (``d = L - OS``).
    r_p : float
        Pinion pitch radius, m.  With ``d`` it sets the tilt per servo radian.
    r_ball, m_ball : float
        Ball radius (m) and mass (kg); a solid sphere.
    m_platform, m_rack, m_pinion : float
        Masses (kg).  They only enter the servo torque, never the ball's motion: the servo
        is position-controlled, so the plate angle is an input of the ball dynamics.
    g : float
        Gravitational acceleration, m/s^2.
    b : float
        Viscous damping on the ball, N s/m.
    mu_r : float
        Rolling-resistance coefficient (force = mu_r * normal force).
    rho, C_d : float
        Air density (kg/m^3) and drag coefficient on the frontal area ``pi r_ball^2``.
    epsilon : float
        Velocity (m/s) of the tanh that smooths sign(x') in rolling resistance.
    """

    L: float
    OS: float
    r_p: float
    r_ball: float
    m_ball: float
    m_platform: float
    m_rack: float
    m_pinion: float
    g: float = 9.81
    b: float = 0.0
    mu_r: float = 0.0
    rho: float = 0.0
    C_d: float = 0.0
    epsilon: float = 1e-3

    @classmethod
    def from_config(cls, cfg) -> "RigParams":
        """Build from a :class:`balancer_daemon.config.Config` (or anything with .rig/.friction)."""
        r, f = cfg.rig, cfg.friction
        return cls(L=r.L, OS=r.OS, r_p=r.r_p, r_ball=r.r_ball, m_ball=r.m_ball,
                   m_platform=r.m_platform, m_rack=r.m_rack, m_pinion=r.m_pinion, g=r.g,
                   b=f.b, mu_r=f.mu_r, rho=f.rho, C_d=f.C_d, epsilon=f.epsilon)

    def without_friction(self) -> "RigParams":
        """The same rig with every dissipative term switched off (energy checks)."""
        from dataclasses import replace

        return replace(self, b=0.0, mu_r=0.0, rho=0.0, C_d=0.0)

    @property
    def d(self) -> float:
        """Horizontal lever from hinge to rack, m (seed eq. 2)."""
        return self.L - self.OS

    @property
    def D(self) -> float:
        """Dimensionless ``((L - OS)/r_p)^2``: phi^2/D = (tan theta)^2 measures nonlinearity."""
        return (self.d / self.r_p) ** 2

    @property
    def k_drag(self) -> float:
        """Quadratic drag constant ``rho C_d pi r_ball^2 / 2``, kg/m (force = k |v| v)."""
        return 0.5 * self.rho * self.C_d * math.pi * self.r_ball ** 2

    @property
    def I_ball(self) -> float:
        """Solid sphere about its centre, kg m^2."""
        return 0.4 * self.m_ball * self.r_ball ** 2

    @property
    def I_platform(self) -> float:
        """Thin square plate about its hinge edge, kg m^2: m L^2/12 + m (L/2)^2 = m L^2/3."""
        return self.m_platform * self.L ** 2 / 3.0

    @property
    def I_pinion(self) -> float:
        """Pinion as a solid cylinder, kg m^2."""
        return 0.5 * self.m_pinion * self.r_p ** 2

    @cached_property
    def _exact_constants(self) -> tuple[float, float, float]:
        """``(g, d, r_p)`` of the feedforward's exact inverse, computed once per (frozen)
        instance (it is on the loop's per-tick path)."""
        return self.g, self.d, self.r_p

    @cached_property
    def _rate_constants(self) -> tuple[float, float]:
        """``(r_p / d, L / 2)`` of :func:`plate_rate_accel`, computed once per (frozen)
        instance (it is on the estimator's per-tick path)."""
        return self.r_p / self.d, 0.5 * self.L

    @cached_property
    def _plant_constants(self) -> tuple:
        """Constants of :func:`plant_derivatives`, computed once per (frozen) instance."""
        return (self.d, self.r_p, self.r_ball, self.g, self.m_ball, 0.5 * self.L, self.b,
                self.mu_r * self.m_ball * self.g, self.epsilon, self.k_drag)


# --------------------------------------------------------------------------- linkage

def linkage_tilt(phi_rad: float, phidot_rad_s: float, r_p: float, d: float
                 ) -> tuple[float, float]:
    """Plate tilt and tilt rate ``(theta, theta')`` (rad, rad/s) for a servo angle and rate.

    One axis of :func:`linkage_tilts`, which is the linkage formula's one home; it takes the
    lengths ``r_p`` and ``d`` (m) as plain floats so the per-tick callers can pass cached
    values (see :func:`tilt_from_servo`, :func:`tilt_rate` for the :class:`RigParams` forms).
    """
    return linkage_tilts(phi_rad, phidot_rad_s, 0.0, 0.0, r_p, d)[:2]


def linkage_tilts(phi_x: float, phidot_x: float, phi_y: float, phidot_y: float, r_p: float,
                  d: float, scale: float = 1.0) -> tuple[float, float, float, float]:
    """``(theta_x, theta_x', theta_y, theta_y')`` (rad, rad/s) for both axes' servo angles
    and rates: the one home of the linkage formula, both axes in one call because the
    per-tick callers (the estimator's rolling geometry, the plant) need both.

    Each result is multiplied by ``scale`` (exact for the default 1): the rolling geometry
    wants ``r_ball theta`` and ``r_ball theta'``, and multiplying here is cheaper on its
    per-tick path than unpacking the tuple and building another.
    """
    # theta = atan(r_p phi / d),  theta' = r_p d phi' / (d^2 + r_p^2 phi^2)
    atan = math.atan
    rpd, dd, rr = r_p * d, d * d, r_p * r_p
    return (scale * atan(r_p * phi_x / d), scale * (rpd * phidot_x / (dd + rr * phi_x * phi_x)),
            scale * atan(r_p * phi_y / d), scale * (rpd * phidot_y / (dd + rr * phi_y * phi_y)))


def linkage_sin_cos(phi_rad: float, kl: float) -> tuple[float, float, float]:
    """``(sin theta, cos theta, dtheta/dphi)`` for a servo angle, ``kl = r_p / d``.

    The same linkage as :func:`linkage_tilt` without a trig call:
    ``sin(atan(a)) = a / sqrt(1 + a^2)``, ``cos(atan(a)) = 1 / sqrt(1 + a^2)``,
    ``dtheta/dphi = kl cos^2(theta)`` with ``a = tan(theta) = kl phi``.
    """
    a = kl * phi_rad                      # tan(theta)
    c2 = 1.0 / (1.0 + a * a)              # cos^2(theta)
    c = math.sqrt(c2)
    return a * c, c, kl * c2


def tilt_from_servo(phi_rad: float, p: RigParams) -> float:
    """Plate tilt for a servo angle: ``theta = arctan(r_p phi / d)`` (rad)."""
    return linkage_tilt(phi_rad, 0.0, p.r_p, p.d)[0]


def servo_from_tilt(theta_rad: float, p: RigParams) -> float:
    """Servo angle for a plate tilt: ``phi = d tan(theta) / r_p`` (rad)."""
    return p.d * math.tan(theta_rad) / p.r_p


def tilt_rate(phi_rad: float, phidot_rad_s: float, p: RigParams) -> float:
    """``theta' = r_p d phi' / (d^2 + r_p^2 phi^2)`` (rad/s)."""
    return linkage_tilt(phi_rad, phidot_rad_s, p.r_p, p.d)[1]


def tilt_accel(phi_rad: float, phidot_rad_s: float, phiddot_rad_s2: float, p: RigParams) -> float:
    """``theta''`` from the chain rule through the arctan linkage (rad/s^2)."""
    d, rp = p.d, p.r_p
    den = d * d + rp * rp * phi_rad * phi_rad
    return rp * d * phiddot_rad_s2 / den - 2.0 * rp ** 3 * d * phi_rad * phidot_rad_s ** 2 / den ** 2


# --------------------------------------------------------------------------- per-axis model

@dataclass(frozen=True)
class InverseModel:
    r"""Coefficients of the simplified inverse model (seed eq. 11, corrected)

        phi = alpha x'' + gamma x' + eta |x'| x' + beta tanh(x'/epsilon)

    obtained from ``A x'' = B phi - b x' - mu_r m g sgn(x') - k |x'| x'`` (small angle,
    slow plate) with ``A = 7/5 m_ball`` (kg) and ``B = m_ball g r_p / d`` (N/rad), so that
    ``alpha = A / B > 0``: positive phi accelerates the ball towards +x.

    Attributes
    ----------
    alpha : float
        rad per m/s^2: ``7 d / (5 g r_p)``.
    gamma : float
        rad per m/s: ``b d / (m_ball g r_p)``.
    eta : float
        rad per (m/s)^2: ``k_drag d / (m_ball g r_p)``.
    beta : float
        rad: ``mu_r d / r_p``.
    epsilon : float
        m/s, the tanh smoothing velocity.
    A : float
        kg, effective rolling mass ``7/5 m_ball``.
    B : float
        N/rad, gravity force per servo radian ``m_ball g r_p / d`` (magnitude).
    """

    alpha: float
    beta: float
    gamma: float
    eta: float
    epsilon: float
    A: float
    B: float

    @classmethod
    def from_params(cls, p: RigParams) -> "InverseModel":
        A = ROLLING_FACTOR * p.m_ball
        # small angle: m g sin(theta) ~ m g theta ~ m g r_p phi / d
        B = p.m_ball * p.g * p.r_p / p.d
        return cls(alpha=A / B, beta=p.mu_r * p.m_ball * p.g / B, gamma=p.b / B,
                   eta=p.k_drag / B, epsilon=p.epsilon, A=A, B=B)

    def friction_phi(self, xdot: float) -> float:
        """The servo angle that cancels friction at velocity ``xdot`` (rad)."""
        return (self.gamma * xdot + self.eta * abs(xdot) * xdot
                + self.beta * math.tanh(xdot / self.epsilon))


def friction_phi_2d(vx: float, vy: float, m: InverseModel) -> tuple[float, float]:
    r"""Per-axis servo angles (rad) that cancel friction on a ball moving at ``(vx, vy)``.

    The 2-D form of :meth:`InverseModel.friction_phi`: rolling resistance and drag act along
    the velocity, so each axis gets ``gamma v_i + eta |v| v_i + beta tanh(|v|/eps) v_i/|v|``.
    Applying the 1-D ``beta tanh(v_i/eps)`` to each axis separately would put almost full
    rolling resistance on an axis the ball barely moves along (a 2-D limit cycle, turning
    points of a circle) and 41 % too much on a diagonal.
    """
    speed = math.sqrt(vx * vx + vy * vy)
    if speed == 0.0:
        return 0.0, 0.0
    k = m.gamma + m.eta * speed + m.beta * math.tanh(speed / m.epsilon) / speed
    return k * vx, k * vy


def inverse_model(xddot: float, xdot: float, m: InverseModel) -> float:
    """Simplified inverse model: servo angle (rad) for a wanted ball acceleration (m/s^2)."""
    # phi = alpha x'' + gamma x' + eta |x'| x' + beta tanh(x'/eps)
    return m.alpha * xddot + m.friction_phi(xdot)


def forward_model(phi_rad: float, xdot: float, m: InverseModel) -> float:
    """Simplified forward model: ball acceleration for a servo angle (inverse of eq. 11)."""
    return (phi_rad - m.friction_phi(xdot)) / m.alpha


def _friction_accel(xdot: float, cos_theta: float, p: RigParams) -> float:
    """Friction force per unit mass on a ball rolling on a still plate, m/s^2 (sign included)."""
    return -(p.b * xdot + p.k_drag * abs(xdot) * xdot) / p.m_ball \
        - p.mu_r * p.g * cos_theta * math.tanh(xdot / p.epsilon)


def forward_model_exact(phi_rad: float, xdot: float, p: RigParams) -> float:
    """Large-angle forward model on a still plate: ``x'' = 5/7 (g sin theta + Q/m)``."""
    th = tilt_from_servo(phi_rad, p)
    return (p.g * math.sin(th) + _friction_accel(xdot, math.cos(th), p)) / ROLLING_FACTOR


def inverse_model_exact(xddot: float, xdot: float, p: RigParams) -> float:
    r"""Large-angle inverse through the arctan linkage (still plate).

    Solves ``7/5 x'' = g sin(theta) - mu_r g cos(theta) s - (b x' + k|x'|x')/m`` with
    ``s = tanh(x'/eps)`` for theta: ``g (sin(theta) - c cos(theta)) = rhs`` with
    ``c = mu_r s`` is ``g sqrt(1 + c^2) sin(theta - atan(c)) = rhs``; then
    ``phi = d tan(theta) / r_p``.  Accelerations beyond what gravity can give saturate at
    the +/-90 degree tilt (the caller's limits clamp long before).
    """
    s = math.tanh(xdot / p.epsilon)
    c = p.mu_r * s
    rhs = ROLLING_FACTOR * xddot + (p.b * xdot + p.k_drag * abs(xdot) * xdot) / p.m_ball
    ratio = rhs / (p.g * math.sqrt(1.0 + c * c))
    ratio = max(-1.0, min(1.0, ratio))
    theta = math.asin(ratio) + math.atan(c)
    theta = max(-0.5 * math.pi + 1e-9, min(0.5 * math.pi - 1e-9, theta))
    return servo_from_tilt(theta, p)


def axis_acceleration(x: float, xdot: float, theta: float, thetadot: float, thetaddot: float,
                      p: RigParams) -> float:
    r"""Full per-axis ball acceleration on a moving plate (m/s^2).

    From the Euler-Lagrange equation of
    ``T = 7/10 m (u' + r theta')^2 + 1/2 m u^2 theta'^2``, ``V = m g (r cos theta - u sin theta)``
    with ``u = x - L/2`` the distance along the plate from the hinge, plus the generalised
    friction force ``Q`` (viscous and rolling resistance on the velocity relative to the
    plate, drag on the velocity relative to the air):

        x'' = 5/7 (g sin theta + u theta'^2 + Q/m) - r theta''
    """
    u = x - 0.5 * p.L
    r = p.r_ball
    # world velocity of the ball centre along the plate and normal to it (drag sees the air)
    v_along = xdot + r * thetadot
    v_normal = -u * thetadot
    speed = math.hypot(v_along, v_normal)
    q = (-p.b * xdot - p.mu_r * p.m_ball * p.g * math.cos(theta) * math.tanh(xdot / p.epsilon)
         - p.k_drag * speed * v_along)
    return (p.g * math.sin(theta) + u * thetadot ** 2 + q / p.m_ball) / ROLLING_FACTOR \
        - r * thetaddot


def servo_torque(phi: float, phidot: float, phiddot: float, x: float, xdot: float, xddot: float,
                 p: RigParams) -> float:
    r"""Torque (N m) the servo must deliver on one axis (conservative terms only).

    Euler-Lagrange in phi of the whole axis: ball (rolling, on the moving plate), plate
    about its hinge (``I = m_platform L^2 / 3``), rack (``1/2 m_rack (r_p phi')^2``,
    ``V = m_rack g r_p phi``) and pinion (``1/4 m_pinion r_p^2 phi'^2``).  Written through
    the plate-angle torque ``tau_theta`` and the linkage Jacobian ``dtheta/dphi``.
    """
    th = tilt_from_servo(phi, p)
    thd = tilt_rate(phi, phidot, p)
    thdd = tilt_accel(phi, phidot, phiddot, p)
    dth_dphi = tilt_rate(phi, 1.0, p)
    m, r, u = p.m_ball, p.r_ball, x - 0.5 * p.L
    # d/dt dT/dtheta' - dT/dtheta + dV/dtheta for ball + plate
    tau_theta = (ROLLING_FACTOR * m * r * (xddot + r * thdd) + 2.0 * m * u * xdot * thd
                 + m * u * u * thdd + p.I_platform * thdd
                 - m * p.g * (u * math.cos(th) + r * math.sin(th))
                 + p.m_platform * p.g * 0.5 * p.L * math.cos(th))
    rack_pinion = (p.m_rack * p.r_p ** 2 + p.I_pinion) * phiddot + p.m_rack * p.g * p.r_p
    return tau_theta * dth_dphi + rack_pinion


# --------------------------------------------------------------------------- coupled 2-D plant
#
# State (plate coordinates, floats):  (x, y, P_x, P_y, s)
#   x, y    ball position from the plate centre, m
#   P_x,P_y generalised velocities that absorb the plate's angular acceleration, m/s:
#             P_x = x' + r Omega_y - 5/7 Omega_z v,   P_y = y' - r Omega_x + 5/7 Omega_z u
#           so the right-hand side needs theta and theta' only, never theta'' (the servo's
#           rate jumps at every PWM update would otherwise be impulses).
#   s       the ball's absolute spin about the plate normal, rad/s (free for a rolling ball).
# Input u = (phi_x, phi_y, phidot_x, phidot_y) servo angles and rates.
#
# Plate orientation R = R_Y(theta_x) R_X(-theta_y) (gimbal: x-hinge outer, y-hinge inner);
# its angular velocity in plate axes is Omega = (-theta_y', theta_x' cos theta_y,
# theta_x' sin theta_y); gravity in plate axes is g (sin tx, sin ty cos tx, -cos tx cos ty).

def plate_orientation(phi_x: float, phi_y: float, phidot_x: float, phidot_y: float,
                      p: RigParams) -> tuple[float, float, float, float, float, float, float]:
    """Tilts and plate angular velocity: (theta_x, theta_y, Omega_x, Omega_y, Omega_z, tx', ty')."""
    d, rp = p.d, p.r_p
    tx, txd, ty, tyd = linkage_tilts(phi_x, phidot_x, phi_y, phidot_y, rp, d)
    return tx, ty, -tyd, txd * math.cos(ty), txd * math.sin(ty), txd, tyd


def ball_velocity(state: Sequence[float], u: Sequence[float], p: RigParams) -> tuple[float, float]:
    """Ball velocity relative to the plate (x', y') in m/s, from the plant state."""
    x, y, px, py, _s = state
    _tx, _ty, ox, oy, oz, _txd, _tyd = plate_orientation(u[0], u[1], u[2], u[3], p)
    uu, vv, r = x - 0.5 * p.L, y - 0.5 * p.L, p.r_ball
    return (px - r * oy + (5.0 / 7.0) * oz * vv, py + r * ox - (5.0 / 7.0) * oz * uu)


def plant_state(x: float, y: float, xdot: float, ydot: float, u: Sequence[float], p: RigParams,
                spin: float = 0.0) -> tuple[float, float, float, float, float]:
    """Plant state for a ball at (x, y) moving at (x', y') relative to the plate."""
    _tx, _ty, ox, oy, oz, _txd, _tyd = plate_orientation(u[0], u[1], u[2], u[3], p)
    uu, vv, r = x - 0.5 * p.L, y - 0.5 * p.L, p.r_ball
    return (x, y, xdot + r * oy - (5.0 / 7.0) * oz * vv, ydot - r * ox + (5.0 / 7.0) * oz * uu,
            spin)


def plant_derivatives(t: float, state: Sequence[float], u: Sequence[float], p: RigParams
                      ) -> tuple[float, float, float, float, float]:
    r"""Right-hand side of the coupled 2-D ball-on-tilting-plate model, ``updfcn(t, x, u, params)``.

    Newton-Euler for a rolling sphere in the rotating plate frame (contact force eliminated):

        7/5 q'' = g_t - [2 Omega x q' + Omega' x q + Omega x (Omega x q)]_t
                  + 2/5 r [n x Omega' + w_n Omega_t - Omega_z w_t] + F_t/m

    with ``q = (u, v, r_ball)`` the ball centre from the hinge corner, ``w = omega - Omega``
    the ball's spin relative to the plate (``w_t = n x q'/r``), and ``F`` the friction forces.

    Parameters
    ----------
    t : float
        Time, s (unused: the model is autonomous; kept for the updfcn signature).
    state : sequence of 5 floats
        ``(x, y, P_x, P_y, s)``, see the module comment.
    u : sequence of 4 floats
        ``(phi_x, phi_y, phidot_x, phidot_y)``: servo angles (rad) and rates (rad/s).
    p : RigParams

    Returns
    -------
    tuple of 5 floats
        ``(x', y', P_x', P_y', s')``.
    """
    x, y, px, py, s = state
    d, rp, r, g, m, half_L, b, mu_mg, eps, k_drag = p._plant_constants
    tx, txd, ty, tyd = linkage_tilts(u[0], u[2], u[1], u[3], rp, d)
    ctx, stx, cty, sty = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    ox, oy, oz = -tyd, txd * cty, txd * sty
    uu = x - half_L
    vv = y - half_L
    # velocity relative to the plate from the generalised velocities
    k = 5.0 / 7.0
    xd = px - r * oy + k * oz * vv
    yd = py + r * ox - k * oz * uu
    wn = s - oz                           # spin about the normal relative to the plate
    # c = Omega x q, q = (u, v, r); centrifugal = Omega x c
    cx = oy * r - oz * vv
    cy = oz * uu - ox * r
    cz = ox * vv - oy * uu
    cenx = oy * cz - oz * cy
    ceny = oz * cx - ox * cz
    # friction: viscous + rolling resistance on the relative velocity, drag on the air velocity
    # (rolling resistance uses the static normal force m g cos tx cos ty)
    vrel = math.hypot(xd, yd)
    roll = mu_mg * ctx * cty * math.tanh(vrel / eps) / vrel if vrel > 0.0 else 0.0
    ax_, ay_ = xd + cx, yd + cy            # world velocity, tangential part (plate axes)
    air = math.sqrt(ax_ * ax_ + ay_ * ay_ + cz * cz)
    fx = -b * xd - roll * xd - k_drag * air * ax_
    fy = -b * yd - roll * yd - k_drag * air * ay_
    # tangential right-hand sides (Coriolis 2 Omega x q' = 2 Omega_z (-y', x') in-plane)
    rhs_x = g * stx + 2.0 * oz * yd - cenx + 0.4 * (r * wn * ox + oz * yd) + fx / m
    rhs_y = g * sty * ctx - 2.0 * oz * xd - ceny + 0.4 * (r * wn * oy - oz * xd) + fy / m
    return (xd, yd, k * rhs_x - k * oz * yd, k * rhs_y + k * oz * xd, -(ox * xd + oy * yd) / r)


def ball_height(x: float, y: float, u: Sequence[float], p: RigParams) -> float:
    """Height of the ball centre above the hinge corner, m: z = -sx u - cx sy v + cx cy r."""
    tx = tilt_from_servo(u[0], p)
    ty = tilt_from_servo(u[1], p)
    uu, vv = x - 0.5 * p.L, y - 0.5 * p.L
    return (-math.sin(tx) * uu - math.cos(tx) * math.sin(ty) * vv
            + math.cos(tx) * math.cos(ty) * p.r_ball)


def ball_energy(state: Sequence[float], u: Sequence[float], p: RigParams) -> float:
    """Kinetic plus potential energy of the ball (J), inertial frame; conserved on a still,
    frictionless plate."""
    x, y, _px, _py, s = state
    xd, yd = ball_velocity(state, u, p)
    _tx, _ty, ox, oy, oz, _a, _b = plate_orientation(u[0], u[1], u[2], u[3], p)
    uu, vv, r = x - 0.5 * p.L, y - 0.5 * p.L, p.r_ball
    # centre velocity in the inertial frame, plate axes: q' + Omega x q
    vx = xd + oy * r - oz * vv
    vy = yd + oz * uu - ox * r
    vz = ox * vv - oy * uu
    # ball angular velocity: omega = Omega + w, w = (-y'/r, x'/r, s - Omega_z)
    wx, wy, wz = ox - yd / r, oy + xd / r, s
    kin = 0.5 * p.m_ball * (vx * vx + vy * vy + vz * vz) + 0.5 * p.I_ball * (wx * wx + wy * wy
                                                                             + wz * wz)
    return kin + p.m_ball * p.g * ball_height(x, y, u, p)


# --------------------------------------------------------------------------- rig bring-up: axes, per-axis keys, dead time

def parse_axes(spec: str) -> tuple[tuple[int, float], tuple[int, float]]:
    """``sensor.axes`` -> ``((index, sign), (index, sign))``: reported coordinate ``i`` is
    ``sign_i * plate[index_i]`` (``plate = (x, y)``).

    ``"x,y"`` is the identity, ``"-x,y"`` reports ``-x`` first, ``"y,x"`` swaps the axes.
    Raises ValueError on anything else.
    """
    out = []
    for part in (p.strip() for p in str(spec).split(",")):
        sign, name = (-1.0, part[1:].strip()) if part.startswith("-") else (1.0, part)
        if name not in ("x", "y"):
            raise ValueError(f"{spec!r} is not like 'x,y', '-x,y' or 'y,-x'")
        out.append(("xy".index(name), sign))
    if len(out) != 2 or out[0][0] == out[1][0]:
        raise ValueError(f"{spec!r} must name x and y once each, like 'x,y' or 'y,-x'")
    return (out[0], out[1])


def format_axes(mapping: tuple[tuple[int, float], tuple[int, float]]) -> str:
    """Inverse of :func:`parse_axes`: ``((1, 1.0), (0, -1.0)) -> "y,-x"``."""
    return ",".join(("-" if sign < 0 else "") + "xy"[idx] for idx, sign in mapping)


def plate_to_sensor(mapping, x: float, y: float) -> tuple[float, float]:
    """What a sensor with axes ``mapping`` (:func:`parse_axes`) reports for the plate point
    ``(x, y)``: ``reported_i = sign_i * plate[index_i]``."""
    plate = (x, y)
    (i0, s0), (i1, s1) = mapping
    return (s0 * plate[i0], s1 * plate[i1])


def sensor_to_plate(mapping, a: float, b: float) -> tuple[float, float]:
    """Undo :func:`plate_to_sensor`: the plate point a reading ``(a, b)`` means."""
    (i0, s0), (i1, s1) = mapping
    out = [0.0, 0.0]
    out[i0] = s0 * a
    out[i1] = s1 * b
    return (out[0], out[1])


def per_axis(value) -> tuple[float, float]:
    """``(x, y)`` of a per-axis key (``servo.time_constant_s``, ``servo.zero_offset_rad``)."""
    if isinstance(value, (tuple, list)):
        return (float(value[0]), float(value[1]))
    return (float(value), float(value))


def estimator_dead_time_s(cfg) -> float:
    """Delay from a scan to the servo moving that the estimator predicts across, s.

    ``estimator.dead_time_s`` if set (an explicit total), else the sum of what each part of
    the rig declares once: sensor latency (``latency_scans / scan_rate_hz``) + the mean wait
    of a command for its PWM frame (``1 / (2 pwm_rate_hz)``) + ``servo.dead_time_s``.
    """
    if cfg.estimator.dead_time_s is not None:
        return float(cfg.estimator.dead_time_s)
    s = cfg.sensor
    # d = latency + 1/(2 f_pwm) + d_servo
    return s.latency_scans / s.scan_rate_hz + 0.5 / cfg.servo.pwm_rate_hz + cfg.servo.dead_time_s


# --------------------------------------------------------------------------- motion limits

@dataclass(frozen=True)
class RigLimits:
    r"""How fast the ball can be moved: the rig's limits, from the config (docs/MOTION.md).

    * Acceleration: the tilt limit ``theta_max = atan(r_p phi_max / d)`` through the
      still-plate model, ``a_max = 5/7 g sin(theta_max)``.
    * Jerk: ``a = 5/7 g sin(theta)`` and ``theta' = (r_p / d) cos^2(theta) phi'`` give
      ``j = 5/7 g (r_p / d) cos^3(theta) phi'``; with the servo at its slew
      ``phidot = min(limits.phidot_max, servo.slew_max_rad_s)`` the jerk reachable at every
      tilt up to ``theta_max`` is ``jerk_max = 5/7 g (r_p/d) cos^3(theta_max) phidot``.
    * Rate the servo can *follow*: the servo latches a command every ``T = 1/pwm_rate``
      and lags it by ``tau``; a command ramp of rate ``w`` becomes a staircase of steps
      ``w T``, after which the lag moves at ``e0 / tau`` with the periodic error
      ``e0 = w T / (1 - exp(-T/tau))``.  That stays within the slew (so the servo is the
      first-order lag the estimator models) while ``w <= follow_rate``:

          follow_rate = slew tau (1 - exp(-T/tau)) / T        (slew for tau = 0)

      and the commanded rate of the inverse-model feedforward is ``alpha j``, so the jerk a
      followable reference may ask for is ``jerk_follow = follow_rate / alpha``.
    * Delays: sensor latency, mean PWM wait ``T/2``, the control period's hold (half a
      period) and the servo lag ``tau``; an unannounced target starts moving the ball
      about ``reaction_s = hold + PWM wait + tau`` after it is given.

    Attributes
    ----------
    theta_max_rad, accel_max_m_s2, slew_rad_s, jerk_max_m_s3, jerk_level_m_s3 : float
        Tilt limit (rad), acceleration (m/s^2), servo slew (rad/s), jerk at every tilt and
        at level (m/s^3).
    follow_rate_rad_s, jerk_follow_m_s3 : float
        Followable servo rate (rad/s) and the jerk it gives through ``alpha`` (m/s^3).
    alpha : float
        Inverse-model gain, rad per m/s^2.
    servo_lag_s, sensor_latency_s, pwm_wait_s, control_hold_s, dead_time_s, reaction_s : float
        Servo lag (the slower axis); sensor latency; mean PWM wait (plus any
        ``servo.dead_time_s``); half the control period; dead time of the
        loop (latency + PWM wait + hold); reaction of an unannounced move (hold + PWM wait +
        lag), all s.
    friction_rate_per_accel : float
        ``gamma + 2 eta v_ref`` (rad/s of servo rate per m/s^2 of ball acceleration): what
        the smooth friction feedforward adds to the servo rate at speeds up to
        ``v_ref = sqrt(4 a_max x_max)`` (``d/dt (gamma v + eta |v| v) = (gamma + 2 eta |v|) a``).
    """

    theta_max_rad: float
    accel_max_m_s2: float
    slew_rad_s: float
    jerk_max_m_s3: float
    jerk_level_m_s3: float
    follow_rate_rad_s: float
    jerk_follow_m_s3: float
    alpha: float
    servo_lag_s: float
    sensor_latency_s: float
    pwm_wait_s: float
    control_hold_s: float
    dead_time_s: float
    reaction_s: float
    friction_rate_per_accel: float

    @classmethod
    def from_config(cls, cfg) -> "RigLimits":
        """From ``rig``, ``friction``, ``limits``, ``servo``, ``sensor``, ``controller``."""
        p = RigParams.from_config(cfg)
        im = InverseModel.from_params(p)
        lim, sv = cfg.limits, cfg.servo
        th = tilt_from_servo(lim.phi_max, p)
        k = p.g / ROLLING_FACTOR
        slew = min(float(lim.phidot_max), float(sv.slew_max_rad_s))
        # j = 5/7 g (r_p/d) cos^3(theta) phi'
        j_level = k * p.r_p / p.d * slew
        # the slower servo sets the limits (a lag may be given per axis as [x, y])
        tc = sv.time_constant_s
        tau = float(max(tc) if isinstance(tc, (tuple, list)) else tc)
        T = 1.0 / sv.pwm_rate_hz
        servo_dead = float(getattr(sv, "dead_time_s", 0.0) or 0.0)
        # follow_rate = slew tau (1 - exp(-T/tau)) / T
        follow = slew * tau * -math.expm1(-T / tau) / T if tau > 0.0 else slew
        follow = min(follow, float(lim.phidot_max))
        latency = cfg.sensor.latency_scans / cfg.sensor.scan_rate_hz
        hold = 0.5 / cfg.controller.rate_hz
        accel = k * math.sin(th)
        # the fastest ball on the plate: edge to edge at full acceleration, sqrt(4 a x_max)
        v_ref = math.sqrt(4.0 * accel * lim.x_max)
        return cls(theta_max_rad=th, accel_max_m_s2=accel, slew_rad_s=slew,
                   jerk_max_m_s3=j_level * math.cos(th) ** 3, jerk_level_m_s3=j_level,
                   follow_rate_rad_s=follow, jerk_follow_m_s3=follow / im.alpha, alpha=im.alpha,
                   servo_lag_s=tau, sensor_latency_s=latency, pwm_wait_s=0.5 * T + servo_dead,
                   control_hold_s=hold, dead_time_s=latency + 0.5 * T + servo_dead + hold,
                   reaction_s=hold + 0.5 * T + servo_dead + tau,
                   friction_rate_per_accel=im.gamma + 2.0 * im.eta * v_ref)


def plate_rate_accel(x: float, y: float, phi_x: float, phi_y: float, phidot_x: float,
                     phidot_y: float, p: RigParams) -> tuple[float, float]:
    r"""The ball's acceleration from the plate's *rotation rate* (m/s^2, plate axes).

    The centrifugal terms of the 2-D model (docs/MODEL.md §3, ``analysis.accel_terms_2d``
    ``centrifugal``, ``cross_centrifugal``, ``centrifugal_coupling``), with
    ``u = x - L/2``, ``v = y - L/2`` and ``k = 5/7``:

        a_x = k (tx'^2 u + tx' ty' cos(ty) v)
        a_y = k (ty'^2 v + tx' ty' cos(ty) u + tx'^2 sin^2(ty) v)

    They do not depend on the ball's velocity and are never positive towards the hinges:
    a fast tilt flings the ball away from the hinge edges (docs/MOTION.md gives its size on a
    planned move).  The still-plate inverse model leaves them out;
    a feedforward and a predictor that know the plate rate can put them back.
    """
    kl, half_L = p._rate_constants         # r_p / d, L / 2
    # theta' = kl cos^2(theta) phi' and sin/cos of theta_y without a trig call (the linkage)
    ax_ = kl * phi_x
    txd = kl * phidot_x / (1.0 + ax_ * ax_)
    sty, cty, sly = linkage_sin_cos(phi_y, kl)
    tyd = sly * phidot_y
    u, v = x - half_L, y - half_L
    k = 5.0 / 7.0
    cross = txd * tyd * cty
    tx2 = txd * txd
    return (k * (tx2 * u + cross * v),
            k * (tyd * tyd * v + cross * u + tx2 * sty * sty * v))


def feedforward_accel(x: float, y: float, ax: float, ay: float, jx: float, jy: float,
                      p: RigParams, m: InverseModel) -> tuple[float, float]:
    r"""The acceleration to feed the linear inverse model so that the ball really follows a
    reference with acceleration ``(ax, ay)`` and jerk ``(jx, jy)`` at ``(x, y)`` (m/s^2).

    Two corrections of ``phi = alpha a`` (the friction part is added by the controller):

    * the plate's rotation: along the reference the servo turns at ``phi' = alpha j``, which
      flings the ball by :func:`plate_rate_accel`; ask for ``a - a_rate`` instead;
    * the large angle: ``5/7 g sin(theta)`` falls short of ``phi / alpha = 5/7 g tan(theta)``;
      the still-plate exact inverse (:func:`inverse_model_exact`, frictionless) gives
      ``phi``, returned as ``phi / alpha``.
    """
    al = m.alpha
    if jx == 0.0 and jy == 0.0:           # the plate is not turning (constant acceleration)
        cx = cy = 0.0
    else:
        cx, cy = plate_rate_accel(x, y, al * ax, al * ay, al * jx, al * jy, p)
    return _exact_linear(ax - cx, ay - cy, p, al)


def _exact_linear(ax: float, ay: float, p: RigParams, alpha: float) -> tuple[float, float]:
    """``d tan(asin(7/5 a / g)) / (r_p alpha)`` of each axis: the exact still-plate angles,
    in m/s^2 (both axes in one call: the loop's feedforward runs it every tick)."""
    g, d, r_p = p._exact_constants
    den = r_p * alpha
    # theta = asin(7/5 a / g); phi = d tan(theta) / r_p; s = sin(theta) within
    # max(-0.999, min(0.999, s)) without the builtins' calls (NaN -> 0.999 alike)
    s = ROLLING_FACTOR * ax / g
    s = s if s < 0.999 else 0.999
    s = s if s > -0.999 else -0.999
    t = ROLLING_FACTOR * ay / g
    t = t if t < 0.999 else 0.999
    t = t if t > -0.999 else -0.999
    sqrt = math.sqrt
    return d * s / sqrt(1.0 - s * s) / den, d * t / sqrt(1.0 - t * t) / den
