"""``balancer model``: report keys, JSON, text, and coefficients for non-reference rigs."""

from __future__ import annotations

import contextlib
import io
import json
import math

import pytest
import yaml

from balancer_daemon import model as M
from balancer_daemon.config import parse_config
from balancer_daemon.report import format_model_report, model_report

# Rigs unlike the reference one: big plate / small pinion; heavy ball, hinge-side rack;
# low gravity.  Only rig, friction and limits change.
OTHER_RIGS = {
    "big_plate": ({"L": 0.25, "OS": 0.02, "r_p": 0.02, "r_ball": 0.0125, "m_ball": 0.067,
                   "m_platform": 0.4, "m_rack": 0.02, "m_pinion": 0.01},
                  {"b": 0.01, "mu_r": 0.005, "rho": 1.2, "C_d": 0.47, "epsilon": 0.002},
                  {"phi_max": 1.0, "phidot_max": 8.0, "x_max": 0.1}),
    "heavy_ball": ({"L": 0.3, "OS": 0.1, "r_p": 0.012, "r_ball": 0.02, "m_ball": 0.26,
                    "m_platform": 0.8, "m_rack": 0.03, "m_pinion": 0.0},
                   {"b": 0.0, "mu_r": 0.0, "rho": 0.0, "C_d": 0.0, "epsilon": 0.001},
                   {"phi_max": 1.2, "phidot_max": 6.0, "x_max": 0.12}),
    "moon": ({"L": 0.15, "OS": 0.0, "r_p": 0.05, "r_ball": 0.015, "m_ball": 0.1,
              "m_platform": 0.2, "m_rack": 0.01, "m_pinion": 0.005, "g": 1.62},
             {"b": 0.002, "mu_r": 0.002, "rho": 0.0, "C_d": 0.47, "epsilon": 0.001},
             {"phi_max": 0.5, "phidot_max": 4.0, "x_max": 0.07}),
}


def _cfg(cfg, name: str):
    """The reference config, or it with one of OTHER_RIGS' rig, friction and limits."""
    if name == "reference":
        return cfg
    rig, fr, lim = OTHER_RIGS[name]
    keys = {**{f"rig.{k}": v for k, v in {**{"g": 9.81}, **rig}.items()},
            **{f"friction.{k}": v for k, v in fr.items()},
            **{f"limits.{k}": v for k, v in lim.items()}}
    return cfg.replace(**keys, source=name)


@pytest.fixture(scope="module")
def reports(cfg):
    return {name: (_cfg(cfg, name), model_report(_cfg(cfg, name)))
            for name in ["reference", *OTHER_RIGS]}


def test_report_has_the_promised_keys_and_is_strict_json(reports):
    _cfg_, rep = reports["reference"]
    for k in ("alpha", "beta", "gamma", "eta", "epsilon", "D", "d", "theta_max_rad",
              "theta_max_deg", "accel_max_m_s2", "params", "units", "scale_table",
              "simplification_error"):
        assert k in rep, k
    for k in ("alpha", "beta", "gamma", "eta", "epsilon", "D", "d", "theta_max_rad",
              "theta_max_deg", "accel_max_m_s2"):
        assert type(rep[k]) is float and math.isfinite(rep[k]), k
        assert k in rep["units"], k
    for k in rep["params"]:
        assert k in rep["units"], k
    assert rep["units"]["alpha"] == "rad s^2/m" and rep["units"]["beta"] == "rad"
    assert rep["units"]["gamma"] == "rad s/m" and rep["units"]["eta"] == "rad s^2/m^2"
    assert isinstance(rep["scale_table"], list) and len(rep["scale_table"]) == 17
    se = rep["simplification_error"]
    assert se["seed_claim_mm"] == 0.6 and se["max_error_mm"] > 0
    text = json.dumps(rep, allow_nan=False)
    assert json.loads(text) == rep


@pytest.mark.parametrize("name", ["reference", *OTHER_RIGS])
def test_coefficients_agree_with_an_independent_derivation(reports, name):
    cfg, rep = reports[name]
    r, f, lim = cfg.rig, cfg.friction, cfg.limits
    d = r.L - r.OS
    # Still plate, small angle: 7/5 m x'' = m g (r_p phi / d) - b x' - mu_r m g sgn(x')
    # - (rho C_d pi r^2 / 2) |x'| x'; solve for phi.
    k_drag = 0.5 * f.rho * f.C_d * math.pi * r.r_ball ** 2
    per_phi = r.m_ball * r.g * r.r_p / d            # N per rad of servo
    assert rep["alpha"] == pytest.approx(1.4 * r.m_ball / per_phi, rel=1e-12)
    assert rep["gamma"] == pytest.approx(f.b / per_phi, rel=1e-12, abs=1e-300)
    assert rep["eta"] == pytest.approx(k_drag / per_phi, rel=1e-12, abs=1e-300)
    assert rep["beta"] == pytest.approx(f.mu_r * r.m_ball * r.g / per_phi, rel=1e-12, abs=1e-300)
    assert rep["epsilon"] == f.epsilon
    assert rep["d"] == pytest.approx(d) and rep["D"] == pytest.approx((d / r.r_p) ** 2)
    th = math.atan(r.r_p * lim.phi_max / d)
    assert rep["theta_max_rad"] == pytest.approx(th)
    assert rep["theta_max_deg"] == pytest.approx(th * 180 / math.pi)
    assert rep["accel_max_m_s2"] == pytest.approx(5 / 7 * r.g * math.sin(th))
    # and alpha as the inverse slope of the exact forward model at phi = 0
    p = M.RigParams.from_config(cfg).without_friction()
    h = 1e-7
    slope = (M.forward_model_exact(h, 0.0, p) - M.forward_model_exact(-h, 0.0, p)) / (2 * h)
    assert rep["alpha"] == pytest.approx(1 / slope, rel=1e-7)


def test_other_rigs_differ_from_the_reference(reports):
    alphas = {name: rep["alpha"] for name, (_c, rep) in reports.items()}
    assert len({round(a, 9) for a in alphas.values()}) == len(alphas)
    assert reports["moon"][1]["alpha"] == pytest.approx(7 * 0.15 / (5 * 1.62 * 0.05))


def test_format_model_report_shows_everything(reports):
    _cfg_, rep = reports["reference"]
    text = format_model_report(rep)
    for needle in ("Parameters", "d = L - OS", "D = (d / r_p)^2", "theta_max", "accel_max",
                   "alpha", "beta", "gamma", "eta", "epsilon", "rad s^2/m", "rad s/m",
                   "rad s^2/m^2", "m/s", "Scale table", "B phi", "Simplification error",
                   "0.6 mm", f"{rep['alpha']:.6g}", f"{rep['simplification_error']['max_error_mm']:.2f}"):
        assert needle in text, needle
    assert "nan" not in text.lower()


def test_cli_model_json_for_a_non_reference_rig(tmp_path, reports, reference_config_path):
    from balancer_daemon import cli

    cfg, rep = reports["big_plate"]
    data = yaml.safe_load(reference_config_path.read_text())
    rig, fr, lim = OTHER_RIGS["big_plate"]
    data["rig"], data["friction"], data["limits"] = {**{"g": 9.81}, **rig}, fr, lim
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["model", "--json", "--config", str(path)])
    assert rc == 0
    got = json.loads(out.getvalue())
    for k in ("alpha", "beta", "gamma", "eta", "epsilon", "D"):
        assert got[k] == pytest.approx(rep[k], rel=1e-12)


def test_reference_report_matches_load_config(reports, reference_config_path):
    # reports["reference"] is the cfg fixture's (load_config); this one parses the file here
    rep = model_report(parse_config(yaml.safe_load(reference_config_path.read_text()), "reference"))
    assert rep["alpha"] == reports["reference"][1]["alpha"]
    assert rep["simplification_error"] == reports["reference"][1]["simplification_error"]


def test_motion_section_matches_hand_values(reports):
    from balancer_daemon.planner import MoveLimits, min_move_time_s

    _cfg_, rep = reports["reference"]
    m = rep["motion"]
    assert m["accel_max_m_s2"] == pytest.approx(rep["accel_max_m_s2"], rel=1e-12)
    mv = m["move"]
    assert mv["distance_m"] == 0.03 and mv["band_m"] == 0.001
    # by hand, at a_max and jerk_max: tj = A/J, ta = (-3 tj + sqrt(tj^2 + 4 D/A)) / 2
    A, J, D = m["accel_max_m_s2"], m["jerk_max_m_s3"], 0.03
    tj = A / J
    ta = (-3 * tj + math.sqrt(tj * tj + 4 * D / A)) / 2
    assert mv["at_slew_s"] == pytest.approx(4 * tj + 2 * ta, rel=1e-9)
    assert mv["at_slew_s"] == pytest.approx(0.3383, abs=1e-4)
    assert mv["followable_s"] == pytest.approx(
        min_move_time_s(D, MoveLimits(A, m["jerk_follow_m_s3"])), rel=1e-9)
    assert mv["at_slew_s"] < mv["followable_s"] < mv["planned_s"]
    for k in ("at_slew", "followable", "planned"):
        assert 0 < mv[f"{k}_settle_s"] < mv[f"{k}_s"]
    text = format_model_report(rep)
    assert "Motion limits" in text and "Rest-to-rest move of 30 mm" in text
    assert f"{mv['planned_s']:.3f}s" in text


def test_cli_model_move_mm(capsys, reference_config_path):
    from balancer_daemon import cli

    assert cli.main(["model", "--json", "--move-mm", "80", "--config", str(reference_config_path)]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["motion"]["move"]["distance_m"] == pytest.approx(0.08)
    assert got["motion"]["move"]["band_m"] == pytest.approx(0.0016)
    assert cli.main(["model", "--move-mm", "0", "--config", str(reference_config_path)]) == 2
    assert "--move-mm must be" in capsys.readouterr().err
