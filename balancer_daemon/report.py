r"""``balancer model``: the physics model of the configured rig, as data and as text.

:func:`model_report` returns one JSON-able dict of SI floats (``json.dumps`` works on it
as is); :func:`format_model_report` renders it for a terminal.  The CLI calls exactly
these two.  See docs/MODEL.md for the derivation behind every number.
"""

from __future__ import annotations

import dataclasses
import math

from . import analysis as AN
from . import model as M
from . import planner as PL
from . import trajectories as TR
from .sim.metrics import step_band_m

__all__ = ["model_report", "format_model_report", "motion_report", "DEFAULT_MOVE_M"]

#: Length of the move whose least time the report shows unless told otherwise, m.
DEFAULT_MOVE_M = 0.030

_PARAM_UNITS = {
    "L": "m", "OS": "m", "r_p": "m", "r_ball": "m", "m_ball": "kg", "m_platform": "kg",
    "m_rack": "kg", "m_pinion": "kg", "g": "m/s^2", "b": "N s/m", "mu_r": "1",
    "rho": "kg/m^3", "C_d": "1", "epsilon": "m/s", "phi_max": "rad", "phidot_max": "rad/s",
    "x_max": "m",
}

_UNITS = {
    "alpha": "rad s^2/m",
    "beta": "rad",
    "gamma": "rad s/m",
    "eta": "rad s^2/m^2",
    "epsilon": "m/s",
    "A": "kg",
    "B": "N/rad",
    "D": "1",
    "d": "m",
    "k_drag": "kg/m",
    "I_ball": "kg m^2",
    "I_platform": "kg m^2",
    "I_pinion": "kg m^2",
    "theta_max_rad": "rad",
    "theta_max_deg": "deg",
    "thetadot_max_rad_s": "rad/s",
    "accel_max_m_s2": "m/s^2",
    "rolling_friction_ratio": "1",
    "servo_torque_static_N_m": "N m",
}


def _config_docs(cfg) -> dict[str, tuple[str, str]]:
    """(unit, description) of each rig/friction/limits key from the config's declarations."""
    out: dict[str, tuple[str, str]] = {}
    for sec in (cfg.rig, cfg.friction, cfg.limits):
        try:
            fields = dataclasses.fields(sec)
        except TypeError:
            continue
        for f in fields:
            out[f.name] = (f.metadata.get("unit", _PARAM_UNITS.get(f.name, "")),
                           f.metadata.get("doc", ""))
    return out


def motion_report(cfg, move_m: float = DEFAULT_MOVE_M) -> dict:
    r"""The rig's motion limits and the least time of a rest-to-rest move of ``move_m`` (m).

    Keys: the fields of :class:`~.model.RigLimits`; ``planned_accel_m_s2`` and
    ``planned_jerk_m_s3`` (what planned moves use, with the margins
    ``accel_margin``/``rate_margin``), ``planned_rotation_accel_m_s2`` (the part of the
    acceleration budget kept for the plate's rotation); and ``move``: ``distance_m``, ``band_m`` (the step's
    settling band ``max(2 %, 1 mm)``), then for three sets of limits (``at_slew``:
    ``a_max`` and ``jerk_max``, the servo's own slew; ``followable``: ``a_max`` and
    ``jerk_follow``, the rate the servo follows through its PWM hold and lag; ``planned``:
    the margins) the move's least duration ``*_s`` and the least settling time a perfect
    tracker could show, ``*_settle_s`` (when the move comes within the band for good), and
    ``reaction_s`` (what an unannounced target adds).
    """
    D = float(move_m)
    if not (math.isfinite(D) and D > 0.0):
        raise ValueError(f"the move must be a finite length > 0 m, got {move_m!r}")
    rl = M.RigLimits.from_config(cfg)
    plan = TR.planning_limits(cfg)
    sets = {
        "at_slew": PL.MoveLimits(rl.accel_max_m_s2, rl.jerk_max_m_s3),
        "followable": PL.MoveLimits(rl.accel_max_m_s2, min(rl.jerk_follow_m_s3, rl.jerk_max_m_s3)),
        "planned": plan,
    }
    band = step_band_m(D)
    move: dict = {"distance_m": D, "band_m": band, "reaction_s": rl.reaction_s}
    for name, lim in sets.items():
        prof = PL.rest_to_rest(0.0, D, lim)
        move[f"{name}_s"] = prof.duration_s
        move[f"{name}_settle_s"] = PL.time_to_band_s(prof, band)
        move[f"{name}_accel_m_s2"] = lim.accel_m_s2
        move[f"{name}_jerk_m_s3"] = lim.jerk_m_s3
    out = {k: float(v) for k, v in dataclasses.asdict(rl).items()}
    out.update(planned_accel_m_s2=plan.accel_m_s2, planned_jerk_m_s3=plan.jerk_m_s3,
               planned_rotation_accel_m_s2=TR.ACCEL_MARGIN * rl.accel_max_m_s2 - plan.accel_m_s2,
               accel_margin=TR.ACCEL_MARGIN, rate_margin=TR.RATE_MARGIN, move=move)
    return out


def model_report(cfg, fast: bool = True, move_m: float = DEFAULT_MOVE_M) -> dict:
    r"""Everything ``balancer model`` prints, for the rig of ``cfg`` (a loaded Config).

    Keys (SI floats unless stated): ``alpha, beta, gamma, eta, epsilon`` (inverse-model
    coefficients), ``A, B`` (its lumped mass and gravity force per servo radian), ``d, D``,
    ``theta_max_rad, theta_max_deg`` (tilt at phi_max), ``accel_max_m_s2`` (5/7 g
    sin theta_max), ``params`` (the rig, friction and limits keys), ``units`` (key -> unit),
    ``scale_table`` (the seed's Table 1 evaluated; list of rows), ``scale_table_corrected``
    (the terms of the correct EOM), ``scale_reference`` (bounds they are evaluated at),
    ``seed_epsilons``, ``seed_constants``, ``simplification_error`` (simulated worst
    position error of the simplified model over t_resp = 0.5 s, with the seed's 0.6 mm
    claim), ``rolling_friction_ratio`` (static friction coefficient the ball needs to roll
    at theta_max), ``servo_torque_static_N_m`` (servo torque holding a centred ball at
    phi_max).  ``fast=False`` runs the denser error grid (a few seconds).
    """
    p = M.RigParams.from_config(cfg)
    env = AN.Envelope.from_config(cfg)
    im = M.InverseModel.from_params(p)
    scales = AN.reference_scales(p, env)
    th = scales["theta_max"]
    params = {k: float(getattr(p, k)) for k in ("L", "OS", "r_p", "r_ball", "m_ball",
                                                 "m_platform", "m_rack", "m_pinion", "g", "b",
                                                 "mu_r", "rho", "C_d", "epsilon")}
    params.update(phi_max=env.phi_max, phidot_max=env.phidot_max, x_max=env.x_max)
    err = AN.simplification_error(p, env, fast=fast)
    err["seed_bound_redone"] = AN.seed_bound_redone(p, env)
    units = dict(_UNITS)
    docs = _config_docs(cfg)
    for k in params:
        units.setdefault(k, docs.get(k, ("", ""))[0] or _PARAM_UNITS.get(k, ""))
    report = {
        "config_source": str(getattr(cfg, "source", "")),
        "config_origin": str(getattr(cfg, "origin", "")),
        "params": params,
        "param_docs": {k: docs.get(k, ("", ""))[1] for k in params},
        "d": p.d,
        "D": p.D,
        "k_drag": p.k_drag,
        "I_ball": p.I_ball,
        "I_platform": p.I_platform,
        "I_pinion": p.I_pinion,
        "theta_max_rad": th,
        "theta_max_deg": math.degrees(th),
        "thetadot_max_rad_s": scales["thetadot_max"],
        "accel_max_m_s2": scales["accel_ref"],
        "alpha": im.alpha,
        "beta": im.beta,
        "gamma": im.gamma,
        "eta": im.eta,
        "epsilon": im.epsilon,
        "A": im.A,
        "B": im.B,
        "rolling_friction_ratio": 2.0 / 7.0 * math.tan(th),
        "servo_torque_static_N_m": M.servo_torque(env.phi_max, 0.0, 0.0, 0.0, 0.0, 0.0, p),
        "units": units,
        "scale_reference": scales,
        "seed_epsilons": AN.seed_epsilons(p, env),
        "seed_constants": AN.seed_constants(p),
        "scale_table": AN.seed_scale_table(p, env),
        "scale_table_corrected": AN.corrected_scale_table(p, env),
        "simplification_error": err,
        "motion": motion_report(cfg, move_m),
    }
    return report


# --------------------------------------------------------------------------- text

def _g(v, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    return str(v)


def _format_motion(m: dict) -> list[str]:
    mv = m["move"]
    ms = lambda v: f"{v * 1e3:.1f} ms"  # noqa: E731
    lines = [
        "Motion limits (per axis; docs/MOTION.md)",
        f"  accel_max    {_g(m['accel_max_m_s2'], 4):>10}  m/s^2  = 5/7 g sin(theta_max)",
        f"  jerk_max     {_g(m['jerk_max_m_s3'], 4):>10}  m/s^3  = 5/7 g (r_p/d) cos^3(theta_max) "
        f"* {_g(m['slew_rad_s'])} rad/s slew ({_g(m['jerk_level_m_s3'], 4)} at level)",
        f"  follow_rate  {_g(m['follow_rate_rad_s'], 4):>10}  rad/s  = slew tau (1 - exp(-T/tau)) / T: "
        "the rate the servo follows through its PWM hold and lag",
        f"  jerk_follow  {_g(m['jerk_follow_m_s3'], 4):>10}  m/s^3  = follow_rate / alpha",
        f"  servo lag {ms(m['servo_lag_s'])}; dead time {ms(m['dead_time_s'])} = sensor latency "
        f"{ms(m['sensor_latency_s'])} + mean PWM wait {ms(m['pwm_wait_s'])} + control hold "
        f"{ms(m['control_hold_s'])}",
        f"  planned moves use {_g(m['planned_accel_m_s2'], 4)} m/s^2 ({m['accel_margin']:.0%} of "
        f"accel_max less {_g(m['planned_rotation_accel_m_s2'], 3)} for the plate's rotation) and "
        f"{_g(m['planned_jerk_m_s3'], 4)} m/s^3 ({m['rate_margin']:.0%} of follow_rate, friction "
        "feedforward included)",
        f"Rest-to-rest move of {mv['distance_m'] * 1e3:g} mm (settling band "
        f"{mv['band_m'] * 1e3:g} mm)",
        f"  {'limits':<12} {'accel':>8} {'jerk':>8} {'move':>9} {'in band':>9}",
    ]
    for name in ("at_slew", "followable", "planned"):
        lines.append(f"  {name:<12} {_g(mv[name + '_accel_m_s2'], 4):>8} "
                     f"{_g(mv[name + '_jerk_m_s3'], 4):>8} {mv[name + '_s']:>8.3f}s "
                     f"{mv[name + '_settle_s']:>8.3f}s")
    lines.append(f"  (a target given without notice starts moving the ball ~{ms(mv['reaction_s'])} "
                 "later: control hold + PWM wait + servo lag)")
    return lines


def format_model_report(report: dict) -> str:
    """Human-readable rendering of :func:`model_report`'s dict."""
    u = report.get("units", {})
    lines: list[str] = []
    add = lines.append
    src = report.get("config_source")
    why = report.get("config_origin")
    add(f"Rig model{f'  (config: {src}' if src else ''}{f'; {why}' if src and why else ''}"
        f"{')' if src else ''}")
    add("")
    add("Parameters")
    pdoc = report.get("param_docs", {})
    for k, v in report["params"].items():
        add(f"  {k:<12} {_g(v, 6):>12}  {u.get(k, ''):<7} {pdoc.get(k, '')}".rstrip())
    add("")
    add("Derived")
    add(f"  d = L - OS            {_g(report['d'], 6):>12}  m      hinge to rack")
    add(f"  D = (d / r_p)^2       {_g(report['D'], 6):>12}         (phi^2/D = tan^2 theta)")
    add(f"  theta_max             {_g(report['theta_max_rad'], 5):>12}  rad    "
        f"= {report['theta_max_deg']:.2f} deg at phi_max = {_g(report['params']['phi_max'])} rad")
    add(f"  theta'_max            {_g(report['thetadot_max_rad_s'], 5):>12}  rad/s  at phidot_max")
    add(f"  accel_max             {_g(report['accel_max_m_s2'], 5):>12}  m/s^2  "
        "= 5/7 g sin(theta_max), largest ball acceleration")
    add(f"  rolling needs mu_s >= {_g(report['rolling_friction_ratio'], 3):>12}         "
        "= 2/7 tan(theta_max) (still plate)")
    add(f"  servo torque, static  {_g(report['servo_torque_static_N_m'], 4):>12}  N m    "
        "centred ball at phi_max")
    add("")
    add("Inverse model   phi = alpha x'' + gamma x' + eta |x'| x' + beta tanh(x'/epsilon)")
    coef = [("alpha", "7 d / (5 g r_p)"), ("beta", "mu_r d / r_p"),
            ("gamma", "b d / (m_ball g r_p)"), ("eta", "k_drag d / (m_ball g r_p)"),
            ("epsilon", "tanh smoothing velocity")]
    for k, how in coef:
        add(f"  {k:<8} {_g(report[k], 6):>12}  {u.get(k, ''):<12} {how}")
    add(f"  (A = 7/5 m_ball = {_g(report['A'])} kg, B = m_ball g r_p / d = {_g(report['B'])} N/rad, "
        f"alpha = A/B)")
    add("")
    if "motion" in report:
        lines.extend(_format_motion(report["motion"]))
        add("")
    sc = report["scale_reference"]
    pr = report["params"]
    add("Scale table: the seed's Table 1 as written (its constants, B = g m_rack r_p, "
        f"mu = {_g(report['seed_constants'].get('mu'))})")
    add(f"  at phi = {_g(pr['phi_max'])} rad, phi' = {_g(pr['phidot_max'])} rad/s, "
        f"x = {_g(pr['x_max'])} m, x' = {_g(sc['v_ref'], 3)} m/s; "
        f"ratio = |term| / (A x''_ref), x''_ref = {_g(sc['accel_ref'], 4)} m/s^2")
    add(f"  {'#':>3}  {'term':<40} {'unit':<9} {'value':>11} {'ratio':>9} {'seed':>7}")
    for r in report["scale_table"]:
        flag = "" if r["is_force"] else "  (not a force)"
        add(f"  {r['n']:>3}  {r['term']:<40} {r['unit']:<9} {_g(r['value'], 3):>11} "
            f"{_g(r['ratio'], 2):>9} {_g(r['seed_order'], 1):>7}{flag}")
    eps = report["seed_epsilons"]
    cl = eps["claimed"]
    add(f"  seed's small parameters: eps_phi^2 = {_g(eps['eps_phi_sq'], 3)} (claims "
        f"{_g(cl['eps_phi_sq'], 2)}), eps_phidot = {_g(eps['eps_phidot'], 3)} (claims "
        f"{_g(cl['eps_phidot'], 2)}), eps_x = {_g(eps['eps_x'], 3)} (claims {_g(cl['eps_x'], 2)})")
    add("")
    add("Scale table: terms of the correct equations of motion, at their bounds")
    add(f"  theta = {_g(sc['theta_max'], 4)} rad, theta' = {_g(sc['thetadot_max'], 4)} rad/s, "
        f"theta'' = {_g(sc['thetaddot_ref'], 4)} rad/s^2 (phi'' = phidot_max^2/phi_max), "
        f"|u| = {_g(sc['u_max'], 3)} m, |x'| = {_g(sc['v_ref'], 3)} m/s")
    add(f"  {'term':<22} {'expression':<40} {'eq.':<11} {'m/s^2':>9} {'ratio':>8}  kept")
    for r in report["scale_table_corrected"]:
        add(f"  {r['term']:<22} {r['expression']:<40} {r['equation']:<11} "
            f"{_g(r['value_m_s2'], 3):>9} {_g(r['ratio'], 2):>8}  {_g(r['kept'])}")
    add("")
    e = report["simplification_error"]
    w = e["where"]
    add(f"Simplification error (full vs simplified model, same phi(t), t_resp = {_g(e['t_resp_s'])} s, "
        f"{e['grid']} grid: {e['runs']} runs, RK4 dt = {_g(e['dt_s'])} s)")
    pos = f"x0 = {_g(w.get('x0_m'))} m" + (f", y0 = {_g(w.get('y0_m'))} m"
                                          if w.get("y0_m") is not None else "")
    add(f"  worst |x_full - x_simp| = {e['max_error_mm']:.2f} mm   ({w.get('model')}, "
        f"{w.get('profile')}, {pos}, t = {_g(w.get('t_s'), 3)} s)")
    add(f"  per axis {e['per_axis_max_mm']:.2f} mm, coupled 2-D {e['two_d_max_mm']:.2f} mm; "
        f"still-plate large-angle part {e['large_angle_mm']:.2f} mm, plate-motion part "
        f"{e['plate_motion_mm']:.2f} mm")
    rates = ", ".join(f"{k} -> {v:.2f} mm" for k, v in e["by_peak_rate_mm"].items())
    add(f"  by peak servo rate (fraction of phidot_max): {rates}")
    add(f"  compared while the ball is on the plate (|x|, |y| <= x_max); "
        f"{e['runs_left_envelope']} of {e['runs']} runs reached the edge before t_resp")
    sb = e.get("seed_bound_redone", {})
    add(f"  seed claims < {_g(e['seed_claim_mm'])} mm: simulated worst is "
        f"{e['ratio_to_seed_claim']:.0f}x that"
        + (f"; the seed's own RSS ({_g(sb.get('rss_relative'))}) mapped with consistent units "
           f"gives {sb.get('delta_x_mm', float('nan')):.1f} mm" if sb else ""))
    return "\n".join(lines)
