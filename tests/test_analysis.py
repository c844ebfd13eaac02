"""Scale tables and the simulated error analysis (balancer_daemon.analysis)."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from balancer_daemon import analysis as AN
from balancer_daemon import model as M


@pytest.fixture(scope="module")
def p(cfg):
    return M.RigParams.from_config(cfg)


@pytest.fixture(scope="module")
def env(cfg):
    return AN.Envelope.from_config(cfg)


@pytest.fixture(scope="module")
def err(p, env):
    return AN.simplification_error(p, env)


def _plant_qdd(state, phis, p):
    """(x'', y'') of the plant: P' -> q'' through the definitions of P_x, P_y in model.py."""
    phx, phy, phdx, phdy, phddx, phddy = phis
    der = M.plant_derivatives(0.0, state, phis[:4], p)
    ty = M.tilt_from_servo(phy, p)
    txd, tyd = M.tilt_rate(phx, phdx, p), M.tilt_rate(phy, phdy, p)
    txdd, tydd = M.tilt_accel(phx, phdx, phddx, p), M.tilt_accel(phy, phdy, phddy, p)
    oz = txd * math.sin(ty)
    oyd = txdd * math.cos(ty) - txd * tyd * math.sin(ty)
    ozd = txdd * math.sin(ty) + txd * tyd * math.cos(ty)
    u, v, r, k = state[0] - p.L / 2, state[1] - p.L / 2, p.r_ball, 5.0 / 7.0
    return (der[2] - r * oyd + k * (ozd * v + oz * der[1]),
            der[3] - r * tydd - k * (ozd * u + oz * der[0]))


def _tilts(phis, p):
    phx, phy, phdx, phdy, phddx, phddy = phis
    return (M.tilt_from_servo(phx, p), M.tilt_rate(phx, phdx, p), M.tilt_accel(phx, phdx, phddx, p),
            M.tilt_from_servo(phy, p), M.tilt_rate(phy, phdy, p), M.tilt_accel(phy, phdy, phddy, p))


# --------------------------------------------------------------------------- term split

def test_accel_terms_sum_exactly_to_the_plant(p):
    rng = random.Random(11)
    for q in (p, replace(p, r_ball=0.02, L=0.3, OS=0.05, r_p=0.03)):
        for _ in range(30):
            phis = (rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-6, 6),
                    rng.uniform(-6, 6), rng.uniform(-200, 200), rng.uniform(-200, 200))
            x, y = rng.uniform(-q.L / 2, q.L / 2), rng.uniform(-q.L / 2, q.L / 2)
            xd, yd, spin = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-40, 40)
            state = M.plant_state(x, y, xd, yd, phis[:4], q, spin=spin)
            want = _plant_qdd(state, phis, q)
            terms = AN.accel_terms_2d(x, y, xd, yd, spin, _tilts(phis, q), q)
            for axis, w in zip("xy", want):
                got = math.fsum(terms[axis].values())
                assert abs(got - w) <= 1e-9 * max(1.0, abs(w)), (axis, got, w)


def test_coupling_terms_vanish_with_y_level_and_no_spin(p):
    phis = (0.2, 0.0, 3.0, 0.0, 80.0, 0.0)
    terms = AN.accel_terms_2d(0.01, -0.02, 0.1, 0.0, 0.0, _tilts(phis, p), p)
    per_axis = {"gravity", "centrifugal", "plate_accel", "viscous", "rolling", "drag"}
    for name, v in terms["x"].items():
        if name not in per_axis:
            assert v == 0.0, name
    assert all(v == 0.0 for v in terms["y"].values())
    th, thd, thdd = _tilts(phis, p)[:3]
    assert math.isclose(math.fsum(terms["x"].values()),
                        M.axis_acceleration(0.01, 0.1, th, thd, thdd, p), rel_tol=1e-12)


# --------------------------------------------------------------------------- seed table

def test_seed_constants_are_the_seeds(p):
    c = AN.seed_constants(p)
    assert c["A"] == pytest.approx(7 / 5 * 0.033)
    assert c["B"] == pytest.approx(9.81 * 0.01 * 0.08)         # g m_rack r_p, as the seed has it
    assert c["D"] == pytest.approx((0.09 / 0.08) ** 2)
    assert c["K"] == pytest.approx(2 * 0.1 * 0.09 ** 2 * (0.04 ** 2 + 0.01 / 12) / 0.08 ** 2)
    assert c["c"] == pytest.approx(-(0.003 + 0.1) * 0.033 * 9.81 * 0.09 / 0.08)
    assert c["d_drag"] == pytest.approx(0.5 * 1.2 * 0.47 * math.pi * 0.01 ** 2)


def test_seed_table_as_written(p, env):
    rows = AN.seed_scale_table(p, env)
    assert [r["n"] for r in rows] == list(range(1, 18))
    a_ref = 5 / 7 * 9.81 * math.sin(math.atan(0.08 * 0.25 / 0.09))
    ref = 7 / 5 * 0.033 * a_ref
    assert rows[0]["ratio"] == pytest.approx(1.0)
    # row 2: the seed's B phi with B = g m_rack r_p is ~3% of A x'', not O(1)
    assert rows[1]["ratio"] == pytest.approx(9.81 * 0.01 * 0.08 * 0.25 / ref)
    assert rows[1]["ratio"] < 0.05 and rows[1]["seed_order"] == 1.0
    # row 4: E phi'/sqrt(phi^2 + D) = g m L phi'/... is O(1), the seed says 1e-1
    assert rows[3]["ratio"] == pytest.approx(9.81 * 0.033 * 0.1 * 5 / math.sqrt(0.0625 + 1.265625)
                                             / ref)
    assert {r["n"] for r in rows if r["is_force"]} == {1, 15, 16, 17}


def test_seed_epsilons(p, env):
    e = AN.seed_epsilons(p, env)
    assert e["eps_phi_sq"] == pytest.approx((0.25 / 1.125) ** 2)   # ~0.049: claim holds
    assert e["eps_phidot"] == pytest.approx(5 / math.sqrt(9.81 / 0.1))
    assert e["eps_phidot"] > 2 * e["claimed"]["eps_phidot"]       # 0.50, not <= 0.2


def test_corrected_table_rows_against_hand_formulas(p, env):
    rows = {r["term"]: r for r in AN.corrected_scale_table(p, env)}
    th = math.atan(0.08 * 0.25 / 0.09)
    thd = 0.08 / 0.09 * 5.0
    g_s = 9.81 * math.sin(th)
    assert rows["gravity"]["ratio"] == pytest.approx(1.0)
    assert rows["linearisation"]["ratio"] == pytest.approx(1 / math.cos(th) - 1)
    assert rows["centrifugal"]["ratio"] == pytest.approx(0.1 * thd ** 2 / g_s)
    assert rows["plate_accel"]["value_m_s2"] == pytest.approx(0.01 * 0.08 / 0.09 * 25 / 0.25)
    assert rows["gravity_coupling"]["ratio"] == pytest.approx(1 - math.cos(th))
    assert rows["centrifugal"]["kept"] is False and rows["viscous"]["kept"] is True


def test_seed_bound_redone(p, env):
    b = AN.seed_bound_redone(p, env)
    a_ref = 5 / 7 * 9.81 * math.sin(math.atan(0.08 * 0.25 / 0.09))
    assert b["delta_x_mm"] == pytest.approx(1e3 * 0.5 * 0.023 * a_ref * 0.25)
    assert b["seed_mapping_factor"] > 100        # the seed's "~ 1"


# --------------------------------------------------------------------------- simulation

def test_simplification_error_exceeds_the_seeds_claim(err):
    assert err["seed_claim_mm"] == 0.6
    assert err["max_error_mm"] > 10 * err["seed_claim_mm"]
    assert err["max_error_mm"] == max(err["per_axis_max_mm"], err["two_d_max_mm"])
    assert err["plate_motion_mm"] > err["large_angle_mm"]
    assert set(err["by_family_mm"]) == {"const", "ramp", "sine"}
    assert err["by_peak_rate_mm"]["0"] <= err["by_peak_rate_mm"]["0.25"] <= \
        err["by_peak_rate_mm"]["1"]
    w = err["where"]
    assert {"model", "profile", "x0_m", "t_s"} <= set(w) and 0 < w["t_s"] <= 0.5


def test_still_plate_error_is_the_linkage_linearisation(err, p, env):
    # a ball from rest at -x_max under constant phi_max crosses 2 x_max; the simplified one
    # accelerates by tan/sin more, so is ahead by ~2 x_max (1/cos(theta) - 1) at the edge
    th = math.atan(p.r_p * env.phi_max / p.d)
    want_mm = 1e3 * 2 * env.x_max * (1 / math.cos(th) - 1)
    assert err["by_family_mm"]["const"] == pytest.approx(want_mm, rel=0.1)


def test_rk4_step_has_converged(p, env):
    m = M.InverseModel.from_params(p)
    prof = AN._sine(env.phi_max, env.phidot_max / env.phi_max, 0.0)
    coarse = AN._run_axis(p, m, prof, 0.0, 0.5, 2e-3, env.x_max)
    fine = AN._run_axis(p, m, prof, 0.0, 0.5, 5e-4, env.x_max)
    assert coarse["error"] == pytest.approx(fine["error"], rel=1e-3)


def test_2d_harness_with_y_level_reproduces_the_per_axis_run(p, env):
    m = M.InverseModel.from_params(p)
    prof = AN._ramp(-env.phi_max, env.phi_max, env.phidot_max)
    a = AN._run_axis(p, m, prof, -0.01, 0.5, 2e-3, env.x_max)
    b = AN._run_2d(p, m, prof, AN._const(0.0), -0.01, 0.02, 0.5, 2e-3, env.x_max)
    assert b["error"] == pytest.approx(a["error"], rel=1e-9, abs=1e-12)
    assert b["t_end"] == pytest.approx(a["t_end"])


def test_small_envelope_error_is_bounded_by_the_plate_motion_terms(p):
    # friction off: what is left at small angles is r theta'' (which integrates to at most
    # r (theta'_max t + 2 theta_max)) and the centrifugal 5/7 u theta'^2 (t^2 / 2)
    tiny = AN.Envelope(phi_max=0.01, phidot_max=0.05, x_max=0.05)
    q = p.without_friction()
    e = AN.simplification_error(q, tiny)
    th, thd, t = M.tilt_from_servo(0.01, q), M.tilt_rate(0.0, 0.05, q), 0.5
    bound = q.r_ball * (thd * t + 2 * th) + 5 / 7 * (q.L / 2 + 0.05) * thd ** 2 * t * t / 2
    assert e["max_error_mm"] < 1e3 * bound
    assert e["max_error_mm"] > 0.25 * 1e3 * bound           # and that term is really there
    assert e["large_angle_mm"] < 1e-3                        # tan vs sin: ~theta^2/2 of a few mm


def test_rolling_resistance_is_not_separable_per_axis(p):
    # the plant's rolling resistance has magnitude mu_r N along the velocity; two per-axis
    # models give mu_r N on each axis, sqrt(2) too much for diagonal motion
    q = replace(p, b=0.0, rho=0.0)
    u = (0.0, 0.0, 0.0, 0.0)
    v = 0.1
    der = M.plant_derivatives(0.0, M.plant_state(0.0, 0.0, v, v, u, q), u, q)
    per_axis = M.forward_model(0.0, v, M.InverseModel.from_params(q))
    assert per_axis / der[2] == pytest.approx(math.sqrt(2), rel=1e-6)


def test_profiles_respect_the_envelope(env):
    for fast in (True, False):
        for _fam, name, rate, prof in AN.servo_profiles(env, fast):
            for i in range(501):
                ph, phd = prof(i * 1e-3)
                assert abs(ph) <= env.phi_max * (1 + 1e-12), name
                assert abs(phd) <= rate * env.phidot_max * (1 + 1e-12), name


@pytest.mark.slow
def test_full_grid_is_at_least_the_fast_grid(p, env, err):
    full = AN.simplification_error(p, env, fast=False)
    assert full["max_error_mm"] >= err["max_error_mm"] - 1e-9
    assert full["runs"] > err["runs"]
