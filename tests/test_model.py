"""The rig model against independent derivations.

* Per axis: sympy forms T and V of ball + plate + rack + pinion from positions (the rolling
  constraint is derived here from the contact-point velocity, not copied), applies
  Euler-Lagrange and checks ``axis_acceleration`` (x equation solved for x'') and
  ``servo_torque`` (phi equation) at seeded random states and rigs.
* 2-D: the ball centre is ``p = R q`` in the WORLD frame (sympy differentiates R(t) twice);
  rolling (contact point moves with the plate material) and Newton-Euler for the sphere give
  an 8x8 linear system for (x'', y'', omega', F_contact); ``plant_derivatives`` must agree.
  No rotating-frame formula of model.py is reused.
* Energy conservation on a still, frictionless plate (RK4 written here), per-axis agreement
  with one axis level, the 5/7 g theta limit, the sign convention, linkage round trips,
  inverse o forward = identity, and the coefficients against hand formulas.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from balancer_daemon import model as M
from balancer_daemon.model import RigParams


@pytest.fixture(scope="module")
def ref(cfg) -> RigParams:
    return RigParams.from_config(cfg)


def random_rig(rng: random.Random) -> RigParams:
    """A plausible but non-reference rig (friction on)."""
    L = rng.uniform(0.08, 0.4)
    return RigParams(L=L, OS=rng.uniform(0.0, 0.3) * L, r_p=rng.uniform(0.01, 0.1),
                     r_ball=rng.uniform(0.005, 0.03), m_ball=rng.uniform(0.005, 0.2),
                     m_platform=rng.uniform(0.05, 1.0), m_rack=rng.uniform(0.0, 0.05),
                     m_pinion=rng.uniform(0.0, 0.02), g=rng.uniform(9.7, 9.9),
                     b=rng.uniform(0.0, 0.02), mu_r=rng.uniform(0.0, 0.01),
                     rho=rng.uniform(1.0, 1.3), C_d=rng.uniform(0.3, 0.6),
                     epsilon=rng.uniform(1e-3, 1e-2))


def rigs(ref: RigParams):
    rng = random.Random(20260)
    return [ref] + [random_rig(rng) for _ in range(3)]


def close(a: float, b: float, rel: float = 1e-9, floor: float = 1e-12) -> bool:
    return abs(a - b) <= rel * max(abs(a), abs(b)) + floor


# =========================================================================== per axis: sympy EL

PARAM_NAMES = ("L", "OS", "r_p", "r_ball", "m_ball", "m_platform", "m_rack", "m_pinion", "g",
               "b", "mu_r", "k_drag", "epsilon")


@pytest.fixture(scope="module")
def axis_el():
    """Euler-Lagrange of one axis, lambdified: (x_accel(...), tau_phi(...), constraint residual)."""
    t = sp.Symbol("t")
    (L, OS, rp, r, m, mp, mr, mpin, g, b, mu_r, kd, eps) = sp.symbols(PARAM_NAMES, positive=True)
    x = sp.Function("x")(t)
    ph = sp.Function("phi")(t)
    d = L - OS
    th = sp.atan(rp * ph / d)                      # pin-in-slot linkage: tan th = r_p phi / d
    e_u = sp.Matrix([sp.cos(th), -sp.sin(th)])     # along the plate, (horizontal, vertical)
    e_n = sp.Matrix([sp.sin(th), sp.cos(th)])      # plate normal
    u = x - L / 2                                  # along the plate from the hinge
    c = u * e_u + r * e_n                          # ball centre
    cdot = c.diff(t)

    # rolling without slipping, derived: contact point of the ball moves with the plate there
    w = sp.Symbol("w")                             # ball angular velocity (scalar, CCW)
    cross = lambda wz, v: sp.Matrix([-wz * v[1], wz * v[0]])  # noqa: E731
    v_contact_ball = cdot + cross(w, -r * e_n)
    v_contact_plate = u * e_u.diff(t)              # material point of the plate at u
    slip = v_contact_ball - v_contact_plate
    w_roll = _linear_solve(slip.dot(e_u), w)
    normal_slip = sp.simplify(slip.dot(e_n))       # must vanish identically (ball stays on)

    # plate: thin uniform plate, hinge along one edge, integrated here
    s = sp.Symbol("s")
    I_plate = sp.integrate(s ** 2 * mp / L, (s, 0, L))
    plate_com = (-L / 2) * e_u
    I_pin = sp.Rational(1, 2) * mpin * rp ** 2     # solid cylinder
    I_ball = sp.Rational(2, 5) * m * r ** 2        # solid sphere
    thd = th.diff(t)

    T = (sp.Rational(1, 2) * m * cdot.dot(cdot) + sp.Rational(1, 2) * I_ball * w_roll ** 2
         + sp.Rational(1, 2) * I_plate * thd ** 2
         + sp.Rational(1, 2) * mr * (rp * ph.diff(t)) ** 2
         + sp.Rational(1, 2) * I_pin * ph.diff(t) ** 2)
    V = m * g * c[1] + mp * g * plate_com[1] + mr * g * rp * ph

    xd, phd, xdd, phdd, x0, ph0 = sp.symbols("xd phd xdd phdd x0 ph0")
    to_sym = [(x.diff(t, 2), xdd), (ph.diff(t, 2), phdd), (x.diff(t), xd), (ph.diff(t), phd),
              (x, x0), (ph, ph0)]
    to_fun = [(xd, x.diff(t)), (phd, ph.diff(t))]

    Lag = (T - V).subs(to_sym)

    def euler_lagrange(q, qd):
        p_q = sp.diff(Lag, qd).subs(to_fun).subs([(x0, x), (ph0, ph)])
        return (p_q.diff(t).subs(to_sym) - sp.diff(Lag, q))

    E_x = euler_lagrange(x0, xd)
    E_phi = euler_lagrange(ph0, phd)

    # generalised friction force on x: forces at the ball centre, Q_x = F . dc/dx
    cdot_s = cdot.subs(to_sym)
    th_s = th.subs(to_sym)
    e_u_s = e_u.subs(to_sym)
    F = (-b * xd - mu_r * m * g * sp.cos(th_s) * sp.tanh(xd / eps)) * e_u_s \
        - kd * sp.sqrt(cdot_s.dot(cdot_s)) * cdot_s
    Q_x = F.dot(c.diff(x).subs(to_sym))
    xdd_sol = _linear_solve(E_x - Q_x, xdd)

    params = sp.symbols(PARAM_NAMES, positive=True)
    args = (x0, xd, ph0, phd, phdd) + params
    f_xdd = sp.lambdify(args, xdd_sol, "math")
    f_tau = sp.lambdify((x0, xd, xdd, ph0, phd, phdd) + params, E_phi, "math")
    f_w = sp.lambdify((x0, xd, ph0, phd) + params, w_roll.subs(to_sym), "math")
    return f_xdd, f_tau, normal_slip, f_w


def _linear_solve(expr, s):
    """Root of an expression linear in the symbol s (sp.solve is far slower on these)."""
    return -expr.subs(s, 0) / sp.diff(expr, s)


def _pvals(p: RigParams):
    return (p.L, p.OS, p.r_p, p.r_ball, p.m_ball, p.m_platform, p.m_rack, p.m_pinion, p.g,
            p.b, p.mu_r, p.k_drag, p.epsilon)


def test_rolling_constraint_derived_is_omega_minus_xdot_over_r_minus_thetadot(axis_el, ref):
    _f, _t, normal_slip, f_w = axis_el
    assert normal_slip == 0          # the contact constraint has no normal component left
    rng = random.Random(0)
    for p in rigs(ref):
        for _ in range(10):
            x, xd = rng.uniform(-p.L / 2, p.L / 2), rng.uniform(-0.6, 0.6)
            ph, phd = rng.uniform(-0.8, 0.8), rng.uniform(-8, 8)
            want = -xd / p.r_ball - M.tilt_rate(ph, phd, p)      # omega = -x'/r - theta'
            assert close(f_w(x, xd, ph, phd, *_pvals(p)), want)


def test_axis_acceleration_matches_sympy_euler_lagrange(axis_el, ref):
    f_xdd, _f_tau, _n, _w = axis_el
    rng = random.Random(1)
    for p in rigs(ref):
        for friction in (False, True):
            q = p if friction else p.without_friction()
            for _ in range(20):
                x, xd = rng.uniform(-q.L / 2, q.L / 2), rng.uniform(-0.6, 0.6)
                ph, phd, phdd = rng.uniform(-0.8, 0.8), rng.uniform(-8, 8), rng.uniform(-300, 300)
                th = M.tilt_from_servo(ph, q)
                thd = M.tilt_rate(ph, phd, q)
                thdd = M.tilt_accel(ph, phd, phdd, q)
                want = f_xdd(x, xd, ph, phd, phdd, *_pvals(q))
                got = M.axis_acceleration(x, xd, th, thd, thdd, q)
                assert close(got, want), (got, want)


def test_servo_torque_matches_sympy_euler_lagrange_phi_equation(axis_el, ref):
    _f_xdd, f_tau, _n, _w = axis_el
    rng = random.Random(2)
    for p in rigs(ref):
        for _ in range(20):
            x, xd, xdd = rng.uniform(-p.L / 2, p.L / 2), rng.uniform(-0.6, 0.6), rng.uniform(-5, 5)
            ph, phd, phdd = rng.uniform(-0.8, 0.8), rng.uniform(-8, 8), rng.uniform(-300, 300)
            want = f_tau(x, xd, xdd, ph, phd, phdd, *_pvals(p))
            got = M.servo_torque(ph, phd, phdd, x, xd, xdd, p)
            assert close(got, want), (got, want)


def test_servo_torque_at_rest_is_the_static_moment(ref):
    p = ref
    # level plate, ball at the centre: ball at lever L/2 from the hinge, plate CoM at L/2
    dth = M.tilt_rate(0.0, 1.0, p)
    want = (p.m_ball * p.g * (p.L / 2) + p.m_platform * p.g * (p.L / 2)) * dth \
        + p.m_rack * p.g * p.r_p
    assert close(M.servo_torque(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p), want)


# =========================================================================== 2-D: world frame

@pytest.fixture(scope="module")
def world_rotation():
    """R(t) = R_Y(theta_x) R_X(-theta_y) and its first two time derivatives, lambdified."""
    t = sp.Symbol("t")
    tx, ty = sp.Function("tx")(t), sp.Function("ty")(t)

    def RY(a):
        return sp.Matrix([[sp.cos(a), 0, sp.sin(a)], [0, 1, 0], [-sp.sin(a), 0, sp.cos(a)]])

    def RX(a):
        return sp.Matrix([[1, 0, 0], [0, sp.cos(a), -sp.sin(a)], [0, sp.sin(a), sp.cos(a)]])

    R = RY(tx) * RX(-ty)
    syms = sp.symbols("a0 a1 a2 b0 b1 b2")
    a0, a1, a2, b0, b1, b2 = syms
    rep = [(tx.diff(t, 2), a2), (ty.diff(t, 2), b2), (tx.diff(t), a1), (ty.diff(t), b1),
           (tx, a0), (ty, b0)]
    mats = [R, R.diff(t), R.diff(t, 2)]
    return [sp.lambdify(syms, mm.subs(rep), "numpy") for mm in mats]


def world_accelerations(x, y, xd, yd, spin, tilts, p, world_rotation, friction):
    """(x'', y'', d/dt spin) from Newton-Euler + rolling in the world frame.

    ``tilts = (tx, tx', tx'', ty, ty', ty'')``.  Unknowns: x'', y'', omega' (3), F_contact (3).
    Equations: m p'' = m g + F + F_fric;  I omega' = (-r n) x F;  the plate-tangential parts
    of d/dt [p' + omega x (-r n) - R' c] = 0 (the normal part is an identity).
    """
    R, R1, R2 = (np.array(f(*tilts), dtype=float) for f in world_rotation)
    r, m, g = p.r_ball, p.m_ball, p.g
    I = 0.4 * m * r * r
    uu, vv = x - p.L / 2, y - p.L / 2
    q = np.array([uu, vv, r])
    qd = np.array([xd, yd, 0.0])
    c0 = np.array([uu, vv, 0.0])                  # contact point, plate coordinates
    n, nd = R[:, 2], R1[:, 2]
    pd = R1 @ q + R @ qd                          # centre velocity, world
    # omega from rolling (tangential) and the given spin about the normal
    w_x_n = (pd - R1 @ c0) / r                    # omega x n
    w = np.cross(n, w_x_n) + spin * n
    nx = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    base = R2 @ q + 2.0 * R1 @ qd                 # p'' = base + R (x'', y'', 0)
    F_fric = np.zeros(3)
    if friction:                                  # the model's force law, applied at the centre
        v_rel = R @ qd
        speed = math.hypot(xd, yd)
        N = m * g * math.cos(tilts[0]) * math.cos(tilts[3])
        roll = p.mu_r * N * math.tanh(speed / p.epsilon) / speed if speed > 0 else 0.0
        F_fric = -p.b * v_rel - roll * v_rel - p.k_drag * np.linalg.norm(pd) * (pd - n * (n @ pd))
    A = np.zeros((8, 8))
    rhs = np.zeros(8)
    # Newton
    A[0:3, 0], A[0:3, 1], A[0:3, 5:8] = m * R[:, 0], m * R[:, 1], -np.eye(3)
    rhs[0:3] = m * np.array([0.0, 0.0, -g]) + F_fric - m * base
    # Euler about the centre: I omega' + r n x F = 0
    A[3:6, 2:5], A[3:6, 5:8] = I * np.eye(3), r * nx
    # rolling, differentiated: p'' - r omega' x n - r omega x n' = R'' c0 + R' c0'
    roll_rows = np.zeros((3, 8))
    roll_rows[:, 0], roll_rows[:, 1], roll_rows[:, 2:5] = R[:, 0], R[:, 1], r * nx
    roll_rhs = R2 @ c0 + R1 @ qd + r * np.cross(w, nd) - base
    for k in range(2):                           # plate-tangential components only
        e = R[:, k]
        A[6 + k] = e @ roll_rows
        rhs[6 + k] = e @ roll_rhs
    z = np.linalg.solve(A, rhs)
    spin_dot = z[2:5] @ n + w @ nd
    return z[0], z[1], spin_dot


def q_accel_from_plant(state, phis, p):
    """(x'', y'') from plant_derivatives: P' -> q'' through the definitions of P (needs theta'')."""
    (phx, phy, phdx, phdy, phddx, phddy) = phis
    der = M.plant_derivatives(0.0, state, (phx, phy, phdx, phdy), p)
    tx, ty = M.tilt_from_servo(phx, p), M.tilt_from_servo(phy, p)
    txd, tyd = M.tilt_rate(phx, phdx, p), M.tilt_rate(phy, phdy, p)
    txdd, tydd = M.tilt_accel(phx, phdx, phddx, p), M.tilt_accel(phy, phdy, phddy, p)
    oz = txd * math.sin(ty)
    oxd = -tydd
    oyd = txdd * math.cos(ty) - txd * tyd * math.sin(ty)
    ozd = txdd * math.sin(ty) + txd * tyd * math.cos(ty)
    xd, yd = der[0], der[1]
    uu, vv, r = state[0] - p.L / 2, state[1] - p.L / 2, p.r_ball
    k = 5.0 / 7.0
    # P_x = x' + r Om_y - 5/7 Om_z v ;  P_y = y' - r Om_x + 5/7 Om_z u
    xdd = der[2] - r * oyd + k * (ozd * vv + oz * yd)
    ydd = der[3] + r * oxd - k * (ozd * uu + oz * xd)
    return xdd, ydd, der


def test_plant_matches_world_frame_newton_euler(ref, world_rotation):
    rng = random.Random(3)
    for p in rigs(ref):
        for friction in (False, True):
            q = p if friction else p.without_friction()
            for _ in range(20):
                phis = (rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7), rng.uniform(-8, 8),
                        rng.uniform(-8, 8), rng.uniform(-300, 300), rng.uniform(-300, 300))
                x, y = rng.uniform(-q.L / 2, q.L / 2), rng.uniform(-q.L / 2, q.L / 2)
                xd, yd, spin = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-80, 80)
                u = phis[:4]
                state = M.plant_state(x, y, xd, yd, u, q, spin=spin)
                xdd, ydd, der = q_accel_from_plant(state, phis, q)
                assert close(der[0], xd, 1e-12) and close(der[1], yd, 1e-12)
                assert close(M.ball_velocity(state, u, q)[0], xd, 1e-12)
                tilts = (M.tilt_from_servo(phis[0], q), M.tilt_rate(phis[0], phis[2], q),
                         M.tilt_accel(phis[0], phis[2], phis[4], q),
                         M.tilt_from_servo(phis[1], q), M.tilt_rate(phis[1], phis[3], q),
                         M.tilt_accel(phis[1], phis[3], phis[5], q))
                wx, wy, ws = world_accelerations(x, y, xd, yd, spin, tilts, q, world_rotation,
                                                 friction)
                assert close(xdd, wx, 1e-8, 1e-10), (xdd, wx)
                assert close(ydd, wy, 1e-8, 1e-10), (ydd, wy)
                assert close(der[4], ws, 1e-8, 1e-9), (der[4], ws)


def test_plant_returns_plain_floats(ref):
    out = M.plant_derivatives(0.0, (0.01, -0.02, 0.1, 0.2, 1.0), (0.1, -0.1, 1.0, 2.0), ref)
    assert isinstance(out, tuple) and len(out) == 5
    assert all(type(v) is float for v in out)


# =========================================================================== energy

def rk4(f, t, y, h):
    k1 = f(t, y)
    k2 = f(t + h / 2, [a + h / 2 * b for a, b in zip(y, k1)])
    k3 = f(t + h / 2, [a + h / 2 * b for a, b in zip(y, k2)])
    k4 = f(t + h, [a + h * b for a, b in zip(y, k3)])
    return [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]


@pytest.mark.parametrize("u, xy, vel, spin", [
    ((0.02, -0.015, 0.0, 0.0), (0.02, -0.03), (0.05, 0.12), 7.0),
    ((-0.03, 0.01, 0.0, 0.0), (-0.04, 0.01), (-0.1, -0.02), -20.0),
])
def test_energy_is_conserved_on_a_still_frictionless_plate(ref, u, xy, vel, spin):
    p = ref.without_friction()
    y = list(M.plant_state(xy[0], xy[1], vel[0], vel[1], u, p, spin=spin))
    f = lambda t, s: M.plant_derivatives(t, s, u, p)  # noqa: E731
    e0 = M.ball_energy(y, u, p)
    h, worst, ke_max = 1e-3, 0.0, 0.0
    for i in range(10_000):                          # 10 s at 1 kHz
        y = rk4(f, i * h, y, h)
        e = M.ball_energy(y, u, p)
        worst = max(worst, abs(e - e0))
        xd, yd = M.ball_velocity(y, u, p)
        ke_max = max(ke_max, 0.7 * p.m_ball * (xd * xd + yd * yd))
    assert worst / abs(e0) < 1e-6
    assert worst / ke_max < 1e-6                     # also against the energy actually exchanged
    assert math.hypot(y[0] - xy[0], y[1] - xy[1]) > 0.05   # the ball really moved


def test_energy_on_a_level_plate_is_pure_kinetic(ref):
    p = ref.without_friction()
    u = (0.0, 0.0, 0.0, 0.0)
    st_ = M.plant_state(0.0, 0.0, 0.1, -0.2, u, p, spin=5.0)
    want = 0.5 * p.m_ball * 0.05 + 0.5 * p.I_ball * (0.05 / p.r_ball ** 2 + 25.0) \
        + p.m_ball * p.g * p.r_ball
    assert close(M.ball_energy(st_, u, p), want)


# =========================================================================== 2-D vs per axis

def test_plant_with_y_level_agrees_with_per_axis_model_instantaneously(ref):
    rng = random.Random(4)
    for p in rigs(ref):
        for _ in range(20):
            phx, phdx, phddx = rng.uniform(-0.7, 0.7), rng.uniform(-8, 8), rng.uniform(-300, 300)
            x, y, xd = rng.uniform(-p.L / 2, p.L / 2), rng.uniform(-p.L / 2, p.L / 2), \
                rng.uniform(-0.6, 0.6)
            phis = (phx, 0.0, phdx, 0.0, phddx, 0.0)
            want = M.axis_acceleration(x, xd, M.tilt_from_servo(phx, p), M.tilt_rate(phx, phdx, p),
                                       M.tilt_accel(phx, phdx, phddx, p), p)
            # the planar per-axis model has no spin about the plate normal
            state = M.plant_state(x, y, xd, 0.0, phis[:4], p, spin=0.0)
            xdd, ydd, _der = q_accel_from_plant(state, phis, p)
            assert close(xdd, want, 1e-10, 1e-12)
            assert abs(ydd) < 1e-12
            # with spin s about the normal, x is unchanged but a gyroscopic y push appears:
            # y'' = 2/7 r s theta_x'  (the only cross-axis term left with y level and y' = 0)
            spin = rng.uniform(-30, 30)
            state = M.plant_state(x, y, xd, 0.0, phis[:4], p, spin=spin)
            xdd, ydd, _der = q_accel_from_plant(state, phis, p)
            assert close(xdd, want, 1e-10, 1e-12)
            assert close(ydd, 2.0 / 7.0 * p.r_ball * spin * M.tilt_rate(phx, phdx, p), 1e-10, 1e-12)


def test_plant_with_one_axis_level_tracks_per_axis_trajectory(ref):
    p = ref
    for axis in (0, 1):
        def servo(t):
            return 0.2 * math.sin(12.0 * t), 2.4 * math.cos(12.0 * t)

        def u_of(t):
            ph, phd = servo(t)
            return (ph, 0.0, phd, 0.0) if axis == 0 else (0.0, ph, 0.0, phd)

        x0, other = -0.02, 0.013
        xy = (x0, other) if axis == 0 else (other, x0)
        y2 = list(M.plant_state(xy[0], xy[1], 0.0, 0.0, u_of(0.0), p))

        def f2(t, s):
            return M.plant_derivatives(t, s, u_of(t), p)

        # per axis in (x, P = x' + r theta') so theta'' is never needed
        def f1(t, s):
            ph, phd = servo(t)
            th, thd = M.tilt_from_servo(ph, p), M.tilt_rate(ph, phd, p)
            xd = s[1] - p.r_ball * thd
            return [xd, M.axis_acceleration(s[0], xd, th, thd, 0.0, p)]

        ph0, phd0 = servo(0.0)
        y1 = [x0, p.r_ball * M.tilt_rate(ph0, phd0, p)]
        h = 1e-3
        for i in range(1000):
            y1 = rk4(f1, i * h, y1, h)
            y2 = rk4(f2, i * h, y2, h)
        assert abs(y2[axis] - y1[0]) < 1e-10
        assert abs(y2[1 - axis] - other) < 1e-12
        assert abs(y1[0] - x0) > 1e-3


# =========================================================================== limits, signs

def test_small_angle_limit_is_five_sevenths_g_theta(ref):
    p = ref.without_friction()
    for th in (1e-3, -2e-3, 5e-4):
        a = M.axis_acceleration(0.01, 0.0, th, 0.0, 0.0, p)
        assert abs(a / (p.g * th) - 5.0 / 7.0) < 1e-5
        phi = M.servo_from_tilt(th, p)
        assert abs(M.forward_model_exact(phi, 0.0, p) / (p.g * th) - 5.0 / 7.0) < 1e-5
        # the simplified model is exactly 5/7 g theta to first order
        assert abs(M.forward_model(phi, 0.0, M.InverseModel.from_params(p)) / (p.g * th)
                   - 5.0 / 7.0) < 1e-5


def test_sign_convention_positive_phi_accelerates_towards_plus(ref):
    p = ref
    m = M.InverseModel.from_params(p)
    assert m.alpha > 0 and m.beta > 0 and m.gamma > 0 and m.eta > 0
    assert M.forward_model(0.1, 0.0, m) > 0
    assert M.forward_model_exact(0.1, 0.0, p) > 0
    assert M.axis_acceleration(0.0, 0.0, M.tilt_from_servo(0.1, p), 0.0, 0.0, p) > 0
    for axis in (0, 1):
        u = (0.1, 0.0, 0.0, 0.0) if axis == 0 else (0.0, 0.1, 0.0, 0.0)
        der = M.plant_derivatives(0.0, M.plant_state(0.0, 0.0, 0.0, 0.0, u, p), u, p)
        assert der[2 + axis] > 0 and abs(der[3 - axis]) < 1e-15
        # downhill is +: the ball centre is lower further along +x (+y)
        h0 = M.ball_height(0.0, 0.0, u, p)
        h1 = M.ball_height(0.01 * (axis == 0), 0.01 * (axis == 1), u, p)
        assert h1 < h0


def test_friction_opposes_motion(ref):
    p = ref
    m = M.InverseModel.from_params(p)
    for v in (0.01, 0.3):
        assert M.forward_model(0.0, v, m) < 0 < M.forward_model(0.0, -v, m)
        assert M.forward_model_exact(0.0, v, p) < 0 < M.forward_model_exact(0.0, -v, p)


# =========================================================================== linkage

@settings(max_examples=200, derandomize=True, deadline=None)
@given(phi=st.floats(-1.2, 1.2), phid=st.floats(-10, 10), phidd=st.floats(-300, 300))
def test_linkage_round_trip_and_derivatives(phi, phid, phidd):
    p = RigParams(L=0.1, OS=0.01, r_p=0.08, r_ball=0.01, m_ball=0.033, m_platform=0.1,
                  m_rack=0.01, m_pinion=0.005)
    th = M.tilt_from_servo(phi, p)
    assert abs(M.servo_from_tilt(th, p) - phi) < 1e-12
    assert abs(th) < math.pi / 2
    h = 1e-6
    fd = (M.tilt_from_servo(phi + h, p) - M.tilt_from_servo(phi - h, p)) / (2 * h)
    assert abs(M.tilt_rate(phi, phid, p) - fd * phid) < 1e-7 * (1 + abs(phid))
    # theta'' along the path phi(t) = phi + phid t + phidd t^2 / 2, central difference
    tau = 1e-4

    def th_at(t):
        return M.tilt_from_servo(phi + phid * t + 0.5 * phidd * t * t, p)

    fd2 = (th_at(tau) - 2 * th_at(0.0) + th_at(-tau)) / tau ** 2
    assert abs(M.tilt_accel(phi, phid, phidd, p) - fd2) < 1e-3 * (1 + abs(fd2))


def test_plate_orientation_rates(ref):
    tx, ty, ox, oy, oz, txd, tyd = M.plate_orientation(0.2, -0.1, 3.0, -1.0, ref)
    assert close(tx, M.tilt_from_servo(0.2, ref)) and close(ty, M.tilt_from_servo(-0.1, ref))
    assert close(txd, M.tilt_rate(0.2, 3.0, ref)) and close(tyd, M.tilt_rate(-0.1, -1.0, ref))
    assert close(ox, -tyd) and close(oy, txd * math.cos(ty)) and close(oz, txd * math.sin(ty))


# =========================================================================== inverse / forward

@settings(max_examples=300, derandomize=True, deadline=None)
@given(phi=st.floats(-0.4, 0.4), v=st.floats(-1.0, 1.0))
def test_inverse_of_forward_is_identity_simplified(phi, v):
    p = RigParams(L=0.1, OS=0.01, r_p=0.08, r_ball=0.01, m_ball=0.033, m_platform=0.1,
                  m_rack=0.01, m_pinion=0.005, b=0.005, mu_r=0.003, rho=1.2, C_d=0.47)
    m = M.InverseModel.from_params(p)
    a = M.forward_model(phi, v, m)
    assert abs(M.inverse_model(a, v, m) - phi) < 1e-12
    assert abs(M.forward_model(M.inverse_model(a, v, m), v, m) - a) < 1e-10


@settings(max_examples=300, derandomize=True, deadline=None)
@given(phi=st.floats(-1.5, 1.5), v=st.floats(-1.0, 1.0))
def test_inverse_of_forward_is_identity_exact(phi, v):
    p = RigParams(L=0.1, OS=0.01, r_p=0.08, r_ball=0.01, m_ball=0.033, m_platform=0.1,
                  m_rack=0.01, m_pinion=0.005, b=0.005, mu_r=0.003, rho=1.2, C_d=0.47)
    a = M.forward_model_exact(phi, v, p)
    assert abs(M.inverse_model_exact(a, v, p) - phi) < 1e-9 * (1 + abs(phi))
    assert abs(M.forward_model_exact(M.inverse_model_exact(a, v, p), v, p) - a) < 1e-10


def test_exact_inverse_saturates_beyond_gravity(ref):
    phi = M.inverse_model_exact(100.0, 0.0, ref)
    assert math.isfinite(phi) and phi > 1e6      # ~90 degree tilt, clamped by callers


def _hand_alpha(p):
    # 7/5 m x'' = m g sin(theta) ~ m g r_p phi / d  ->  phi = 7 d x'' / (5 g r_p)
    return 7.0 * (p.L - p.OS) / (5.0 * p.g * p.r_p)


def test_inverse_model_coefficients_against_hand_formulas(ref):
    for p in rigs(ref):
        m = M.InverseModel.from_params(p)
        d = p.L - p.OS
        k = 0.5 * p.rho * p.C_d * math.pi * p.r_ball ** 2
        assert close(m.alpha, _hand_alpha(p))
        assert close(m.beta, p.mu_r * d / p.r_p)
        assert close(m.gamma, p.b * d / (p.m_ball * p.g * p.r_p))
        assert close(m.eta, k * d / (p.m_ball * p.g * p.r_p))
        assert close(m.B, p.m_ball * p.g * p.r_p / d) and close(m.A, 1.4 * p.m_ball)
        assert m.epsilon == p.epsilon
        # alpha from a finite difference of the exact forward model at phi = 0 (still ball)
        h = 1e-6
        q = p.without_friction()
        slope = (M.forward_model_exact(h, 0.0, q) - M.forward_model_exact(-h, 0.0, q)) / (2 * h)
        assert close(m.alpha, 1.0 / slope, 1e-8)
        # beta: the servo angle holding a ball at constant crawl speed >> epsilon, no b/drag
        q = replace(p, b=0.0, rho=0.0)
        hold = M.inverse_model_exact(0.0, 50 * p.epsilon, q)
        assert close(m.beta, hold, 1e-3)


def test_reference_rig_coefficients(ref):
    m = M.InverseModel.from_params(ref)
    assert close(m.alpha, 7 * 0.09 / (5 * 9.81 * 0.08))     # 0.1606 rad s^2/m
    assert close(m.beta, 0.003 * 0.09 / 0.08)               # 3.375e-3 rad
    assert abs(m.alpha - 0.16055) < 1e-5


# --------------------------------------------------------------------------- motion limits

def test_rig_limits_against_hand_values(cfg):
    rl = M.RigLimits.from_config(cfg)
    # theta_max = atan(0.08 * 0.25 / 0.09); a_max = 5/7 g sin(theta_max)
    th = math.atan(0.02 / 0.09)
    assert rl.theta_max_rad == pytest.approx(th, rel=1e-15)
    assert rl.accel_max_m_s2 == pytest.approx(5 / 7 * 9.81 * 0.02 / math.hypot(0.02, 0.09), rel=1e-14)
    assert rl.accel_max_m_s2 == pytest.approx(1.52006, abs=1e-5)
    # at level: 5/7 g (r_p/d) phidot = 9.81 * 5/7 * 8/9 * 5 = 9.81 * 200/63
    assert rl.jerk_level_m_s3 == pytest.approx(9.81 * 200 / 63, rel=1e-14)
    assert rl.jerk_max_m_s3 == pytest.approx(9.81 * 200 / 63 * (0.09 / math.hypot(0.02, 0.09)) ** 3,
                                             rel=1e-14)
    # T = tau = 20 ms: follow_rate = slew (1 - 1/e)
    assert rl.follow_rate_rad_s == pytest.approx(5.0 * (1 - math.exp(-1)), rel=1e-14)
    assert rl.jerk_follow_m_s3 == pytest.approx(rl.follow_rate_rad_s / (7 * 0.09 / (5 * 9.81 * 0.08)))
    assert rl.servo_lag_s == 0.02 and rl.pwm_wait_s == 0.01 and rl.sensor_latency_s == 0.005
    assert rl.dead_time_s == pytest.approx(0.0175) and rl.reaction_s == pytest.approx(0.0325)


def test_jerk_limit_is_the_slew_through_the_exact_linkage(cfg):
    """j = d/dt (5/7 g sin theta(phi)) at the slew: the cos^3 law against the chain rule."""
    p = M.RigParams.from_config(cfg)
    rl = M.RigLimits.from_config(cfg)
    for phi in (0.0, 0.1, cfg.limits.phi_max):
        th = M.tilt_from_servo(phi, p)
        j = 5 / 7 * p.g * math.cos(th) * M.tilt_rate(phi, rl.slew_rad_s, p)
        assert j == pytest.approx(rl.jerk_level_m_s3 * math.cos(th) ** 3, rel=1e-12)
        assert j >= rl.jerk_max_m_s3 * (1 - 1e-12)


def test_follow_rate_is_where_the_lagged_staircase_first_needs_the_slew(cfg):
    """Simulate the lag driven by a PWM staircase of a ramp at follow_rate: its largest rate
    (just after an edge, in the periodic regime) is the slew."""
    rl = M.RigLimits.from_config(cfg)
    T, tau, w = 1 / cfg.servo.pwm_rate_hz, cfg.servo.time_constant_s, rl.follow_rate_rad_s
    phi, peak = 0.0, 0.0
    for k in range(1, 400):
        target = w * k * T                     # latched at the edge k T
        peak = max(peak, (target - phi) / tau)
        phi = target - (target - phi) * math.exp(-T / tau)
    assert peak == pytest.approx(rl.slew_rad_s, rel=1e-9)


def test_plate_rate_accel_is_the_centrifugal_terms_of_the_2d_model(ref):
    from balancer_daemon import analysis as AN

    p = ref
    rng = random.Random(5)
    for _ in range(20):
        x, y = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)
        phx, phy, rx, ry = (rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25),
                            rng.uniform(-5, 5), rng.uniform(-5, 5))
        tilts = (M.tilt_from_servo(phx, p), M.tilt_rate(phx, rx, p), 0.0,
                 M.tilt_from_servo(phy, p), M.tilt_rate(phy, ry, p), 0.0)
        terms = AN.accel_terms_2d(x, y, 0.0, 0.0, 0.0, tilts, p)
        want_x = terms["x"]["centrifugal"] + terms["x"]["cross_centrifugal"]
        want_y = (terms["y"]["centrifugal"] + terms["y"]["cross_centrifugal"]
                  + terms["y"]["centrifugal_coupling"])
        ax, ay = M.plate_rate_accel(x, y, phx, phy, rx, ry, p)
        assert ax == pytest.approx(want_x, rel=1e-12, abs=1e-15)
        assert ay == pytest.approx(want_y, rel=1e-12, abs=1e-15)
    # on the x axis alone: 5/7 u theta'^2 <= 0 (away from the hinge at x = +L/2)
    ax, ay = M.plate_rate_accel(0.0, 0.0, 0.1, 0.0, 3.0, 0.0, p)
    assert ax == pytest.approx(5 / 7 * (-0.05) * M.tilt_rate(0.1, 3.0, p) ** 2) and ay == 0.0


def test_feedforward_accel_inverts_the_plate_rate_and_the_large_angle(ref):
    p = ref
    im = M.InverseModel.from_params(p)
    p0 = p.without_friction()
    # level plate, no jerk: the exact inverse only (tan vs sin)
    fx, fy = M.feedforward_accel(0.0, 0.0, 1.2, -0.5, 0.0, 0.0, p, im)
    assert im.alpha * fx == pytest.approx(M.inverse_model_exact(1.2, 0.0, p0), rel=1e-12)
    assert im.alpha * fy == pytest.approx(M.inverse_model_exact(-0.5, 0.0, p0), rel=1e-12)
    assert fx > 1.2                        # sin < tan: the exact model asks for more tilt
    # with jerk: the angle asked gives a + (what the rotation takes away) on a still plate
    x, y, ax, ay, jx, jy = 0.01, -0.02, 0.8, 0.3, 15.0, -10.0
    fx, fy = M.feedforward_accel(x, y, ax, ay, jx, jy, p, im)
    cx, cy = M.plate_rate_accel(x, y, im.alpha * ax, im.alpha * ay, im.alpha * jx, im.alpha * jy, p)
    assert M.forward_model_exact(im.alpha * fx, 0.0, p0) == pytest.approx(ax - cx, rel=1e-12)
    assert M.forward_model_exact(im.alpha * fy, 0.0, p0) == pytest.approx(ay - cy, rel=1e-12)
    # one axis turning: the fling is away from the hinge, so ask for more towards it
    cx, _ = M.plate_rate_accel(x, y, im.alpha * ax, 0.0, im.alpha * jx, 0.0, p)
    assert cx < 0.0 and M.feedforward_accel(x, y, ax, 0.0, jx, 0.0, p, im)[0] > ax - cx > ax


def test_two_dimensional_friction_acts_along_the_velocity(ref):
    m = M.InverseModel.from_params(ref)
    # one axis: the 1-D model exactly
    for v in (0.05, -0.003, 1e-5):
        assert M.friction_phi_2d(v, 0.0, m)[0] == pytest.approx(m.friction_phi(v), rel=1e-12)
    # moving along y only: no rolling resistance on x
    assert M.friction_phi_2d(0.0, 0.05, m)[0] == 0.0
    # diagonal: the same magnitude as 1-D at that speed, split along the direction
    fx, fy = M.friction_phi_2d(0.03, 0.04, m)
    assert math.hypot(fx, fy) == pytest.approx(abs(m.friction_phi(0.05)), rel=1e-12)
    assert fx / fy == pytest.approx(0.75, rel=1e-12)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(phi=st.floats(-1.2, 1.2), phid=st.floats(-10, 10))
def test_the_linkage_helpers_are_the_formula(ref, phi, phid):
    """``linkage_tilt`` is atan(r_p phi / d) and its rate, bit for bit; ``linkage_sin_cos``
    the sine, cosine and slope of that tilt without a trig call."""
    p = ref
    rp, d = p.r_p, p.d
    th, thd = M.linkage_tilt(phi, phid, rp, d)
    assert th == math.atan(rp * phi / d)
    assert thd == rp * d * phid / (d * d + rp * rp * phi * phi)
    assert (M.tilt_from_servo(phi, p), M.tilt_rate(phi, phid, p)) == (th, thd)
    s, c, slope = M.linkage_sin_cos(phi, rp / d)
    assert s == pytest.approx(math.sin(th), rel=1e-12, abs=1e-15)
    assert c == pytest.approx(math.cos(th), rel=1e-12)
    assert slope == pytest.approx(rp * d / (d * d + rp * rp * phi * phi), rel=1e-12)
    # both axes in one call, each result times ``scale`` (the rolling geometry's r_ball)
    assert M.linkage_tilts(phi, phid, -phi, 2 * phid, rp, d) == (
        th, thd, math.atan(rp * -phi / d), rp * d * (2 * phid) / (d * d + rp * rp * phi * phi))
    assert M.linkage_tilts(phi, phid, -phi, 2 * phid, rp, d, p.r_ball) == tuple(
        p.r_ball * v for v in M.linkage_tilts(phi, phid, -phi, 2 * phid, rp, d))


@settings(max_examples=300, derandomize=True, deadline=None)
@given(x=st.floats(-0.2, 0.2), y=st.floats(-0.2, 0.2), phx=st.floats(-1.2, 1.2),
       phy=st.floats(-1.2, 1.2), rx=st.floats(-10, 10), ry=st.floats(-10, 10))
def test_plate_rate_accel_runs_the_linkage_helpers_floats(ref, x, y, phx, phy, rx, ry):
    """plate_rate_accel takes theta_y's sine, cosine and slope from linkage_sin_cos: the
    centrifugal terms through the helper, to the last bit."""
    p = ref
    kl, half_L = p.r_p / p.d, 0.5 * p.L
    txd = kl * rx / (1.0 + kl * phx * (kl * phx))
    sty, cty, sly = M.linkage_sin_cos(phy, kl)
    tyd = sly * ry
    u, v = x - half_L, y - half_L
    cross = txd * tyd * cty
    want = (5.0 / 7.0 * (txd * txd * u + cross * v),
            5.0 / 7.0 * (tyd * tyd * v + cross * u + txd * txd * sty * sty * v))
    assert M.plate_rate_accel(x, y, phx, phy, rx, ry, p) == want
