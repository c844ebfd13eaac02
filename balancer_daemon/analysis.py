r"""Scale analysis and simulated error analysis of the simplified model (seed sections 8.2-8.5).

Everything here is a pure function that returns plain data (dicts, lists, floats) so that
``balancer model`` can print it or dump it as JSON; docs/MODEL.md discusses the numbers.

* :func:`seed_scale_table` evaluates the seed's Table 1 *as the seed writes it*, with its
  lumped constants A..P, c, d (B = g m_rack r_p and all), at the rig's bounds, next to the
  order the seed claims.  Most rows are not even forces (the units column says so).
* :func:`corrected_scale_table` lists the terms the correct equations of motion have
  (:func:`accel_terms_2d`, whose terms sum exactly to the plant's acceleration), each at its
  bound, relative to the largest ball acceleration ``5/7 g sin(theta_max)``.
* :func:`simplification_error` integrates the full model (per axis and 2-D) and the
  simplified ``x'' = forward_model(phi, x')`` under the same servo trajectories across the
  A1-A3 envelope for ``t_resp = 0.5 s`` and reports the worst position difference, against
  the seed's claimed 0.6 mm.

Units: SI (m, s, rad) unless a key says ``_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from . import model as M
from .model import InverseModel, RigParams

__all__ = [
    "Envelope",
    "SEED_CLAIM_MM",
    "SEED_MU_COULOMB",
    "T_RESP_S",
    "reference_scales",
    "seed_constants",
    "seed_epsilons",
    "seed_scale_table",
    "accel_terms_2d",
    "corrected_scale_table",
    "seed_bound_redone",
    "simplification_error",
]

#: The seed's claimed worst-case position error of the simplified model (section 8.5).
SEED_CLAIM_MM = 0.6
#: Response time over which the seed maps an acceleration error to a position error.
T_RESP_S = 0.5
#: Sliding-friction coefficient the seed puts in c (it quotes 0.1-0.5); the low end.
SEED_MU_COULOMB = 0.1
#: The seed's claimed sizes of its small parameters (section 8.2.1).
SEED_CLAIMED_EPSILONS = {"eps_phi_sq": 5e-2, "eps_phidot": 2e-1, "eps_x": 5e-1}

_K = 5.0 / 7.0


@dataclass(frozen=True)
class Envelope:
    """The operating envelope A1-A3: |phi| <= phi_max, |phi'| <= phidot_max, |x|,|y| <= x_max."""

    phi_max: float
    phidot_max: float
    x_max: float

    @classmethod
    def from_config(cls, cfg) -> "Envelope":
        lim = cfg.limits
        return cls(phi_max=lim.phi_max, phidot_max=lim.phidot_max, x_max=lim.x_max)


# --------------------------------------------------------------------------- reference scales

def reference_scales(p: RigParams, env: Envelope) -> dict:
    r"""Bounds every table is evaluated at.

    ``accel_ref = 5/7 g sin(theta_max)`` (largest ball acceleration on a still plate);
    ``thetadot_max = (r_p/d) phidot_max`` (the linkage's largest gain, at phi = 0);
    ``phiddot_ref = phidot_max^2 / phi_max`` (a sinusoid that touches both A1 and A2);
    ``u_max = L/2 + x_max`` (farthest ball from a hinge);
    ``v_ref = sqrt(4 accel_ref x_max)`` (edge to edge from rest at full acceleration).
    """
    theta_max = M.tilt_from_servo(env.phi_max, p)
    accel_ref = _K * p.g * math.sin(theta_max)
    thetadot_max = M.tilt_rate(0.0, env.phidot_max, p)
    phiddot_ref = env.phidot_max ** 2 / env.phi_max
    thetaddot_ref = M.tilt_accel(0.0, 0.0, phiddot_ref, p)
    return {
        "theta_max": theta_max,
        "accel_ref": accel_ref,
        "thetadot_max": thetadot_max,
        "phiddot_ref": phiddot_ref,
        "thetaddot_ref": thetaddot_ref,
        "u_max": 0.5 * p.L + env.x_max,
        "v_ref": math.sqrt(4.0 * accel_ref * env.x_max),
    }


# --------------------------------------------------------------------------- the seed's table

def seed_constants(p: RigParams, mu: float = SEED_MU_COULOMB) -> dict:
    """The seed's lumped constants of section 8.1, exactly as written (``d_drag`` is its d)."""
    d = p.d
    return {
        "A": 1.4 * p.m_ball,
        "B": p.g * p.m_rack * p.r_p,
        "C": -p.g * p.m_ball,
        "D": (d / p.r_p) ** 2,
        "E": p.g * p.m_ball * p.L,
        "F": -p.g * p.m_ball * p.r_ball * p.r_p / d,
        "I": p.L * p.g * p.m_platform / 2.0,
        "K": 2.0 * p.m_platform * d ** 2 * ((p.L / 2 - p.OS) ** 2 + p.L ** 2 / 12.0) / p.r_p ** 2,
        "P": p.g * p.m_ball * p.r_ball / d,
        "b": p.b,
        "c": -(p.mu_r + mu) * p.m_ball * p.g * d / p.r_p,
        "d_drag": p.k_drag,
        "mu": mu,
    }


def seed_epsilons(p: RigParams, env: Envelope) -> dict:
    """The seed's small parameters (eq. 7) for this rig, and what the seed claims for them."""
    D = p.D
    e_phi = env.phi_max / math.sqrt(D)
    e_phid = env.phidot_max / math.sqrt(p.g / p.L)
    e_x = env.x_max / p.L
    return {
        "eps_phi": e_phi, "eps_phi_sq": e_phi ** 2, "eps_phidot": e_phid, "eps_x": e_x,
        "claimed": dict(SEED_CLAIMED_EPSILONS),
    }


def _order(v: float) -> float:
    """Nearest power of ten (0 for 0)."""
    return 0.0 if v == 0 else 10.0 ** round(math.log10(abs(v)))


def seed_scale_table(p: RigParams, env: Envelope, mu: float = SEED_MU_COULOMB) -> list[dict]:
    r"""The seed's Table 1, term by term, for this rig at its bounds.

    Each row is evaluated with the seed's constants at ``phi = phi_max``, ``phi' = phidot_max``,
    ``x = x_max`` and ``x' = v_ref`` (:func:`reference_scales`) and divided by
    ``A x''_ref`` with ``x''_ref = 5/7 g sin(theta_max)``.  Where the table and the EOM of
    section 8.1 disagree (rows 5, 8, 10, 12, 13 print phi for phi'), the EOM is used.
    ``unit`` is the SI unit the term really has; only rows with ``N`` can be compared with
    ``A x''`` at all, so ``ratio`` of the others is a number without meaning, which is the
    point of the column.
    """
    c = seed_constants(p, mu)
    s = reference_scales(p, env)
    ph, phd, x, v = env.phi_max, env.phidot_max, env.x_max, s["v_ref"]
    D = c["D"]
    q1 = math.sqrt(ph * ph + D)
    q3 = (ph * ph + D) ** 1.5
    ref = c["A"] * s["accel_ref"]
    rows = [
        (1, "A x''", "1", 1.0, c["A"] * s["accel_ref"], "N"),
        (2, "B phi", "1", 1.0, c["B"] * ph, "N m"),
        (3, "C x phi' / sqrt(phi^2+D)", "eps_x eps_phidot", 1e-2, c["C"] * x * phd / q1, "N m/s"),
        (4, "E phi' / sqrt(phi^2+D)", "eps_phidot", 1e-1, c["E"] * phd / q1, "N m/s"),
        (5, "F phi phi' / sqrt(phi^2+D)", "eps_phi eps_phidot", 1e-2, c["F"] * ph * phd / q1,
         "N m/s"),
        (6, "C x phi / sqrt(phi^2+D)", "eps_x eps_phi", 1e-2, c["C"] * x * ph / q1, "N m"),
        (7, "F phi^2 / sqrt(phi^2+D)", "eps_phi^2", 1e-2, c["F"] * ph * ph / q1, "N m"),
        (8, "I phi' / sqrt(phi^2+D)", "eps_phidot", 1e-1, c["I"] * phd / q1, "N m/s"),
        (9, "-I phi^2 phi' / (phi^2+D)^(3/2)", "eps_phi^2 eps_phidot", 1e-3,
         -c["I"] * ph * ph * phd / q3, "N m/s"),
        (10, "K phi^3 phi' / (phi^2+D)^3", "eps_phi^3 eps_phidot", 1e-4,
         c["K"] * ph ** 3 * phd / (ph * ph + D) ** 3, "kg m^2/s"),
        (11, "-C x phi^2 phi' / (phi^2+D)^(3/2)", "eps_x eps_phi^2 eps_phidot", 1e-3,
         -c["C"] * x * ph * ph * phd / q3, "N m/s"),
        (12, "-E phi^2 phi' / (phi^2+D)^(3/2)", "eps_phi^2 eps_phidot", 1e-3,
         -c["E"] * ph * ph * phd / q3, "N m/s"),
        (13, "-F phi^3 phi' / (phi^2+D)^(3/2)", "eps_phi^3 eps_phidot", 1e-4,
         -c["F"] * ph ** 3 * phd / q3, "N m/s"),
        (14, "P phi^2 phi' / sqrt(phi^2+D)", "eps_phi^2 eps_phidot", 1e-3,
         c["P"] * ph * ph * phd / q1, "N/s"),
        (15, "-b x'", "eps_phidot", 1e-1, -c["b"] * v, "N"),
        (16, f"c sgn(x') / sqrt(phi^2+D)  (mu = {mu:g})", "-", 1e-1, c["c"] / q1, "N"),
        (17, "d |x'| x'", "-", 1e-1, c["d_drag"] * v * v, "N"),
    ]
    out = []
    for n, term, factor, claimed, value, unit in rows:
        ratio = abs(value) / ref
        out.append({"n": n, "term": term, "seed_factor": factor, "seed_order": claimed,
                    "value": value, "unit": unit, "ratio": ratio, "order": _order(ratio),
                    "is_force": unit == "N"})
    return out


# --------------------------------------------------------------------------- correct terms

def accel_terms_2d(x: float, y: float, xd: float, yd: float, spin: float,
                   tilts: tuple[float, float, float, float, float, float],
                   p: RigParams) -> dict[str, dict[str, float]]:
    r"""The ball's accelerations relative to the plate, split into named physical terms.

    ``tilts = (theta_x, theta_x', theta_x'', theta_y, theta_y', theta_y'')``.  With
    ``Omega = (-theta_y', theta_x' cos theta_y, theta_x' sin theta_y)``, ``w_n = spin - Omega_z``,
    ``u = x - L/2``, ``v = y - L/2``, ``k = 5/7``:

        x'' = k g sin tx + k tx'^2 u - r tx''                       (per axis)
              + k tx' ty' cos ty v + r tx'' (1 - cos ty) + 12/7 r tx' ty' sin ty
              + 12/7 Omega_z y' + k Omega_z' v + 2/7 r w_n Omega_x + k F_x/m
        y'' = k g sin ty cos tx + k ty'^2 v - r ty''                 (per axis, with coupling)
              + k tx'^2 sin^2 ty v + k tx' ty' cos ty u - k tx'^2 sin ty cos ty r
              - 12/7 Omega_z x' - k Omega_z' u + 2/7 r w_n Omega_y + k F_y/m

    (rearranged from :func:`balancer_daemon.model.plant_derivatives`; the sums equal the
    plant's ``q''`` exactly, which tests/test_analysis.py checks).  ``F`` is the model's
    friction law (viscous and rolling resistance on the relative velocity, drag on the air
    velocity).  Returns ``{"x": {term: m/s^2}, "y": {...}}``.
    """
    tx, txd, txdd, ty, tyd, tydd = tilts
    r, g, m = p.r_ball, p.g, p.m_ball
    cx_, sx_, cy_, sy_ = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    ox, oy, oz = -tyd, txd * cy_, txd * sy_
    ozd = txdd * sy_ + txd * tyd * cy_
    u, v = x - 0.5 * p.L, y - 0.5 * p.L
    wn = spin - oz
    # friction forces, as in the plant
    speed = math.hypot(xd, yd)
    roll = p.mu_r * m * g * cx_ * cy_ * math.tanh(speed / p.epsilon) / speed if speed > 0 else 0.0
    ax_, ay_, az_ = xd + oy * r - oz * v, yd + oz * u - ox * r, ox * v - oy * u
    air = math.sqrt(ax_ * ax_ + ay_ * ay_ + az_ * az_)
    tx_terms = {
        "gravity": _K * g * sx_,
        "centrifugal": _K * txd * txd * u,
        "plate_accel": -r * txdd,
        "viscous": -_K * p.b * xd / m,
        "rolling": -_K * roll * xd / m,
        "drag": -_K * p.k_drag * air * ax_ / m,
        "cross_centrifugal": _K * txd * tyd * cy_ * v,
        "plate_accel_coupling": r * txdd * (1.0 - cy_),
        "rate_product": 12.0 / 7.0 * r * txd * tyd * sy_,
        "coriolis": 12.0 / 7.0 * oz * yd,
        "euler_z": _K * ozd * v,
        "spin": 2.0 / 7.0 * r * wn * ox,
    }
    ty_terms = {
        "gravity": _K * g * sy_,
        "gravity_coupling": -_K * g * sy_ * (1.0 - cx_),
        "centrifugal": _K * tyd * tyd * v,
        "plate_accel": -r * tydd,
        "viscous": -_K * p.b * yd / m,
        "rolling": -_K * roll * yd / m,
        "drag": -_K * p.k_drag * air * ay_ / m,
        "centrifugal_coupling": _K * txd * txd * sy_ * sy_ * v,
        "cross_centrifugal": _K * txd * tyd * cy_ * u,
        "rate_product": -_K * txd * txd * sy_ * cy_ * r,
        "coriolis": -12.0 / 7.0 * oz * xd,
        "euler_z": -_K * ozd * u,
        "spin": 2.0 / 7.0 * r * wn * oy,
    }
    return {"x": tx_terms, "y": ty_terms}


def corrected_scale_table(p: RigParams, env: Envelope) -> list[dict]:
    r"""The terms the correct equations of motion have, each at its bound.

    Each row is ``|term|`` (m/s^2, a contribution to ``x''``) and its ratio to
    ``x''_ref = 5/7 g sin(theta_max)``, evaluated with the magnitudes of
    :func:`reference_scales` (``theta = theta_max``, ``theta' = thetadot_max``,
    ``theta'' = thetaddot_ref``, ``|u|, |v| = u_max``, ``|x'| = v_ref``) on both axes at once
    -- a conservative bound, as the seed's.  ``kept`` says whether the simplified model
    (eq. 11) contains the term.  The spin term ``2/7 r w_n Omega`` is left out: ``w_n`` is a
    free constant of the motion (history), not bounded by the envelope; the 2-D simulation of
    :func:`simplification_error` includes it.
    """
    s = reference_scales(p, env)
    th, thd, thdd = s["theta_max"], s["thetadot_max"], s["thetaddot_ref"]
    um, v, a_ref = s["u_max"], s["v_ref"], s["accel_ref"]
    r, g, m = p.r_ball, p.g, p.m_ball
    st_, ct_ = math.sin(th), math.cos(th)
    ozd = thdd * st_ + thd * thd
    rows = [
        ("inertia", "7/5 x''  (reference)", "1", a_ref, True),
        ("gravity", "5/7 g sin(theta)", "x, y", _K * g * st_, True),
        ("linearisation", "5/7 g (r_p phi/d - sin theta)", "x, y",
         _K * g * abs(p.r_p * env.phi_max / p.d - st_), False),
        ("centrifugal", "5/7 u theta'^2", "x, y", _K * um * thd * thd, False),
        ("plate_accel", "r theta''", "x, y", r * thdd, False),
        ("viscous", "5/7 b x'/m", "x, y", _K * p.b * v / m, True),
        ("rolling", "5/7 mu_r g cos(theta)", "x, y", _K * p.mu_r * g * ct_, True),
        ("drag", "5/7 k_drag x'^2/m", "x, y", _K * p.k_drag * v * v / m, True),
        ("gravity_coupling", "5/7 g sin(ty) (1 - cos tx)", "y (2-D)", _K * g * st_ * (1 - ct_),
         False),
        ("cross_centrifugal", "5/7 tx' ty' cos(ty) v", "x, y (2-D)", _K * thd * thd * um, False),
        ("centrifugal_coupling", "5/7 tx'^2 sin^2(ty) v", "y (2-D)", _K * thd * thd * st_ ** 2 * um,
         False),
        ("coriolis", "12/7 Omega_z y',  Omega_z = tx' sin ty", "x, y (2-D)",
         12.0 / 7.0 * thd * st_ * v, False),
        ("euler_z", "5/7 Omega_z' v", "x, y (2-D)", _K * ozd * um, False),
        ("rate_product", "12/7 r tx' ty' sin(ty)", "x (2-D)", 12.0 / 7.0 * r * thd * thd * st_,
         False),
        ("plate_accel_coupling", "r tx'' (1 - cos ty)", "x (2-D)", r * thdd * (1 - ct_), False),
    ]
    out = []
    for name, expr, eq, value, kept in rows:
        out.append({"term": name, "expression": expr, "equation": eq, "value_m_s2": value,
                    "ratio": value / a_ref, "order": _order(value / a_ref), "kept": kept})
    return out


def seed_bound_redone(p: RigParams, env: Envelope, rss: float = 2.3e-2,
                      t_resp: float = T_RESP_S) -> dict:
    r"""The seed's section 8.5 mapping done with consistent units.

    An acceleration error ``delta_a`` held for ``t`` moves the ball by ``delta_a t^2 / 2``.
    Taking the seed's own RSS figure as a *relative* acceleration error of the largest
    acceleration gives ``rss * x''_ref * t^2 / 2``; the seed's ``alpha g r_p / B t^2 ~ 1`` is
    dimensionally inconsistent and, with its own B, is not 1 either.
    """
    s = reference_scales(p, env)
    c = seed_constants(p)
    alpha_seed = c["A"] / c["B"]
    return {
        "rss_relative": rss,
        "delta_x_mm": 1e3 * 0.5 * rss * s["accel_ref"] * t_resp ** 2,
        "seed_mapping_factor": alpha_seed * p.g * p.r_p / c["B"] * t_resp ** 2,
        "t_resp_s": t_resp,
    }


# --------------------------------------------------------------------------- simulation

Profile = Callable[[float], tuple[float, float]]


def _const(phi: float) -> Profile:
    return lambda t: (phi, 0.0)


def _ramp(phi0: float, phi1: float, rate: float) -> Profile:
    T = abs(phi1 - phi0) / rate
    sr = math.copysign(rate, phi1 - phi0)

    def f(t: float) -> tuple[float, float]:
        return (phi0 + sr * t, sr) if t < T else (phi1, 0.0)
    return f


def _sine(amp: float, w: float, ph: float) -> Profile:
    def f(t: float) -> tuple[float, float]:
        a = w * t + ph
        return amp * math.sin(a), amp * w * math.cos(a)
    return f


def servo_profiles(env: Envelope, fast: bool = True) -> list[tuple[str, str, float, Profile]]:
    r"""Servo trajectories inside A1-A2: ``(family, name, peak_rate, phi(t) -> (phi, phi'))``.

    ``peak_rate`` is max |phi'| as a fraction of phidot_max.

    Constants and ramps at the rate limit between 0 and +/-phi_max; sinusoids that touch
    phi_max and phidot_max together (``omega = phidot_max / A``) and slower ones.  The fast
    grid is what ``balancer model`` runs; ``fast=False`` adds amplitudes, rates and phases.
    """
    pm, pdm = env.phi_max, env.phidot_max
    out: list[tuple[str, str, float, Profile]] = []
    amps = (1.0, 0.5) if fast else (1.0, 0.75, 0.5, 0.25)
    for a in amps:
        for sgn in (1.0, -1.0):
            out.append(("const", f"phi = {sgn * a:+g} phi_max", 0.0, _const(sgn * a * pm)))
    rates = (1.0, 0.25) if fast else (1.0, 0.5, 0.25, 0.1)
    for k in rates:
        for (a0, a1) in ((-1.0, 1.0), (1.0, -1.0), (0.0, 1.0), (0.0, -1.0)):
            out.append(("ramp", f"ramp {a0:+g} -> {a1:+g} phi_max at {k:g} phidot_max", k,
                        _ramp(a0 * pm, a1 * pm, k * pdm)))
    phases = (0.0, 0.5 * math.pi) if fast else (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)
    sines = [(1.0, 1.0), (0.5, 1.0), (1.0, 0.25)] if fast else \
        [(1.0, 1.0), (0.5, 1.0), (0.25, 1.0), (1.0, 0.5), (1.0, 0.25), (0.5, 0.25), (1.0, 0.1)]
    for a, k in sines:
        amp = a * pm
        w = k * pdm / amp
        for ph in phases:
            out.append(("sine", f"{a:g} phi_max sin({w:.3g} t + {ph:.3g}) "
                                f"(peak rate {k:g} phidot_max)", k, _sine(amp, w, ph)))
    return out


def _run_axis(p: RigParams, m: InverseModel, prof: Profile, x0: float, t_resp: float,
              dt: float, x_max: float) -> dict:
    r"""One axis, three models under the same phi(t), RK4 at step dt, ball starting at rest.

    full:   (x, P) with P = x' + r theta' (so theta'' is never needed; ramps have kinks):
            P' = axis_acceleration(x, x', theta, theta', 0)
    still:  x'' = forward_model_exact(phi, x')   (large angle, plate motion ignored)
    simp:   x'' = forward_model(phi, x')         (the seed's eq. 11, corrected)
    The comparison stops when the full-model ball leaves |x| <= x_max (A3).
    """
    d, rp, r = p.d, p.r_p, p.r_ball
    acc, fwd, fex = M.axis_acceleration, M.forward_model, M.forward_model_exact

    def kin(t):
        ph, phd = prof(t)
        th, thd = M.linkage_tilt(ph, phd, rp, d)
        return ph, th, thd

    def f(k, x, P, xe, ve, xs, vs):
        ph, th, thd = k
        xd = P - r * thd
        return (xd, acc(x, xd, th, thd, 0.0, p), ve, fex(ph, ve, p), vs, fwd(ph, vs, m))

    k0 = kin(0.0)
    y = (x0, r * k0[2], x0, 0.0, x0, 0.0)
    n = int(round(t_resp / dt))
    worst = (0.0, 0.0)
    worst_still = worst_motion = 0.0
    left = False
    t = 0.0
    for i in range(n):
        km, k1 = kin(t + 0.5 * dt), kin(t + dt)
        a = f(k0, *y)
        b = f(km, *[yi + 0.5 * dt * ai for yi, ai in zip(y, a)])
        c = f(km, *[yi + 0.5 * dt * bi for yi, bi in zip(y, b)])
        e = f(k1, *[yi + dt * ci for yi, ci in zip(y, c)])
        y = tuple(yi + dt / 6.0 * (ai + 2.0 * bi + 2.0 * ci + ei)
                  for yi, ai, bi, ci, ei in zip(y, a, b, c, e))
        t = (i + 1) * dt
        k0 = k1
        if abs(y[0]) > x_max:
            left = True
            break
        err = abs(y[0] - y[4])
        if err > worst[0]:
            worst = (err, t)
        worst_still = max(worst_still, abs(y[2] - y[4]))
        worst_motion = max(worst_motion, abs(y[0] - y[2]))
    return {"error": worst[0], "t": worst[1], "still": worst_still, "motion": worst_motion,
            "left": left, "t_end": t}


def _run_2d(p: RigParams, m: InverseModel, prof_x: Profile, prof_y: Profile, x0: float,
            y0: float, t_resp: float, dt: float, x_max: float) -> dict:
    """The coupled plant against two independent simplified axes; stops when the ball leaves."""
    plant, fwd = M.plant_derivatives, M.forward_model

    def uin(t):
        a, ad = prof_x(t)
        b, bd = prof_y(t)
        return (a, b, ad, bd)

    def f(t, u, s):
        dp = plant(t, s[:5], u, p)
        return dp + (s[6], fwd(u[0], s[6], m), s[8], fwd(u[1], s[8], m))

    u0 = uin(0.0)
    y = M.plant_state(x0, y0, 0.0, 0.0, u0, p) + (x0, 0.0, y0, 0.0)
    n = int(round(t_resp / dt))
    worst = (0.0, 0.0)
    left = False
    t = 0.0
    for i in range(n):
        um, u1 = uin(t + 0.5 * dt), uin(t + dt)
        a = f(t, u0, y)
        b = f(t, um, [yi + 0.5 * dt * ai for yi, ai in zip(y, a)])
        c = f(t, um, [yi + 0.5 * dt * bi for yi, bi in zip(y, b)])
        e = f(t, u1, [yi + dt * ci for yi, ci in zip(y, c)])
        y = tuple(yi + dt / 6.0 * (ai + 2.0 * bi + 2.0 * ci + ei)
                  for yi, ai, bi, ci, ei in zip(y, a, b, c, e))
        t = (i + 1) * dt
        u0 = u1
        if abs(y[0]) > x_max or abs(y[1]) > x_max:
            left = True
            break
        err = max(abs(y[0] - y[5]), abs(y[1] - y[7]))
        if err > worst[0]:
            worst = (err, t)
    return {"error": worst[0], "t": worst[1], "left": left, "t_end": t}


def simplification_error(p: RigParams, env: Envelope, t_resp: float = T_RESP_S,
                         dt: float = 2e-3, fast: bool = True) -> dict:
    r"""Worst |x_full - x_simp| over the A1-A3 envelope by simulation (seed section 8.5).

    Per axis: every profile of :func:`servo_profiles` from rest at
    ``x0 in {-1, -1/2, 0, 1/2, 1} x_max`` (nine positions unless ``fast``).  2-D: pairs of
    profiles on the two axes from a few start points.  Both models see the same phi(t);
    the error is taken at the RK4 steps while the true (full-model) ball is inside
    ``|x|, |y| <= x_max``.  ``large_angle_mm`` and ``plate_motion_mm`` split the per-axis
    error into the still-plate large-angle part (``forward_model_exact`` vs simplified) and
    the plate-motion part (full vs ``forward_model_exact``: centrifugal and ``r theta''``).
    """
    m = InverseModel.from_params(p)
    xm = env.x_max
    x0s = (-1.0, -0.5, 0.0, 0.5, 1.0) if fast else tuple(i / 4.0 for i in range(-4, 5))
    profiles = servo_profiles(env, fast)
    worst = {"error": -1.0}
    fam: dict[str, float] = {}
    by_rate: dict[float, float] = {}
    still = motion = 0.0
    runs = left = 0
    for family, name, rate, prof in profiles:
        for a in x0s:
            r_ = _run_axis(p, m, prof, a * xm, t_resp, dt, xm)
            runs += 1
            left += r_["left"]
            still = max(still, r_["still"])
            motion = max(motion, r_["motion"])
            fam[family] = max(fam.get(family, 0.0), r_["error"])
            by_rate[rate] = max(by_rate.get(rate, 0.0), r_["error"])
            if r_["error"] > worst["error"]:
                worst = {"error": r_["error"], "model": "per-axis", "profile": name,
                         "x0_m": a * xm, "y0_m": None, "t_s": r_["t"]}
    per_axis = worst["error"]

    by_name = {name: prof for _f, name, _r, prof in profiles}
    fast_sine = [n for n in by_name if n.startswith("1 phi_max sin") and "(peak rate 1 " in n]
    pairs = [
        ("phi = +1 phi_max", "phi = +1 phi_max"),
        ("phi = -1 phi_max", "phi = +1 phi_max"),
        (fast_sine[0], fast_sine[1]),                        # circle-like: sin / cos
        ("ramp -1 -> +1 phi_max at 1 phidot_max", fast_sine[1]),
        ("phi = +0.5 phi_max", fast_sine[0]),
    ]
    starts = [(0.0, 0.0), (-0.5, -0.5), (0.5, -0.5)] if fast else \
        [(0.0, 0.0), (-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
    worst2 = {"error": -1.0}
    for nx, ny in pairs:
        for sx, sy in starts:
            r_ = _run_2d(p, m, by_name[nx], by_name[ny], sx * xm, sy * xm, t_resp, dt, xm)
            runs += 1
            left += r_["left"]
            if r_["error"] > worst2["error"]:
                worst2 = {"error": r_["error"], "model": "2-D", "profile": f"x: {nx}; y: {ny}",
                          "x0_m": sx * xm, "y0_m": sy * xm, "t_s": r_["t"]}
    overall = worst if worst["error"] >= worst2["error"] else worst2
    where = {k: v for k, v in overall.items() if k != "error"}
    return {
        "max_error_mm": 1e3 * overall["error"],
        "where": where,
        "per_axis_max_mm": 1e3 * per_axis,
        "two_d_max_mm": 1e3 * worst2["error"],
        "two_d_where": {k: v for k, v in worst2.items() if k != "error"},
        "by_family_mm": {k: 1e3 * v for k, v in fam.items()},
        # worst per-axis error among profiles whose peak |phi'| is this fraction of phidot_max
        "by_peak_rate_mm": {f"{k:g}": 1e3 * by_rate[k] for k in sorted(by_rate)},
        "large_angle_mm": 1e3 * still,
        "plate_motion_mm": 1e3 * motion,
        "seed_claim_mm": SEED_CLAIM_MM,
        "ratio_to_seed_claim": 1e3 * overall["error"] / SEED_CLAIM_MM,
        "t_resp_s": t_resp,
        "dt_s": dt,
        "runs": runs,
        "runs_left_envelope": left,
        "grid": "fast" if fast else "full",
    }
