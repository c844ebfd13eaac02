"""The ball-on-plate plant: inlined RK4 == RK4 of the model, physics sanity, edge, kick."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from balancer_daemon.model import (RigParams, ball_energy, ball_velocity, forward_model_exact,
                                   plant_derivatives, plant_state, tilt_from_servo)
from balancer_daemon.sim.plant import Plant

H = 1.0 / 400.0


@pytest.fixture(scope="module")
def p(cfg):
    """The reference rig's parameters."""
    return RigParams.from_config(cfg)


def model_rk4(state, h, ua, um, ub, p):
    """Textbook RK4 over ``model.plant_derivatives`` with the input at start, midpoint, end."""
    k1 = plant_derivatives(0.0, state, ua, p)
    k2 = plant_derivatives(0.5 * h, [a + 0.5 * h * b for a, b in zip(state, k1)], um, p)
    k3 = plant_derivatives(0.5 * h, [a + 0.5 * h * b for a, b in zip(state, k2)], um, p)
    k4 = plant_derivatives(h, [a + h * b for a, b in zip(state, k3)], ub, p)
    return tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(state, k1, k2, k3, k4))


def linear_input(h, u0, u1):
    pdx, pdy = (u1[0] - u0[0]) / h, (u1[1] - u0[1]) / h
    return ((u0[0], u0[1], pdx, pdy), (0.5 * (u0[0] + u1[0]), 0.5 * (u0[1] + u1[1]), pdx, pdy),
            (u1[0], u1[1], pdx, pdy))


def set_state(plant: Plant, state) -> None:
    plant._x, plant._y, plant._px, plant._py, plant._s = state


def random_case(rng: random.Random):
    state = (rng.uniform(-0.045, 0.045), rng.uniform(-0.045, 0.045), rng.uniform(-0.4, 0.4),
             rng.uniform(-0.4, 0.4), rng.uniform(-30.0, 30.0))
    u0 = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
    u1 = (u0[0] + rng.uniform(-0.0125, 0.0125), u0[1] + rng.uniform(-0.0125, 0.0125))
    return state, u0, u1


# --------------------------------------------------------------------------- == model

@pytest.mark.parametrize("variant", [lambda p: p, RigParams.without_friction,
                                     lambda p: dataclasses.replace(p, b=0.02, mu_r=0.05, C_d=1.0)],
                         ids=["reference-rig", "frictionless", "heavy-friction"])
def test_step_equals_rk4_of_the_model(p, variant):
    params = variant(p)
    rng = random.Random(1)
    plant = Plant(params)
    for _ in range(300):
        state, u0, u1 = random_case(rng)
        set_state(plant, state)
        plant.step(H, u0, u1)
        want = model_rk4(state, H, *linear_input(H, u0, u1), params)
        assert plant.state == pytest.approx(want, abs=1e-12, rel=0)


def test_step_sampled_equals_rk4_of_the_model(p):
    rng = random.Random(2)
    plant = Plant(p)
    for _ in range(300):
        state, u0, u1 = random_case(rng)
        ua = (u0[0], u0[1], rng.uniform(-5, 5), rng.uniform(-5, 5))
        um = (0.5 * (u0[0] + u1[0]), 0.5 * (u0[1] + u1[1]), rng.uniform(-5, 5),
              rng.uniform(-5, 5))
        ub = (u1[0], u1[1], rng.uniform(-5, 5), rng.uniform(-5, 5))
        set_state(plant, state)
        plant.step_sampled(H, ua, um, ub)
        assert plant.state == pytest.approx(model_rk4(state, H, ua, um, ub, p), abs=1e-12, rel=0)
        # and the velocity read-out is model.ball_velocity at the end input
        assert plant.velocity == pytest.approx(ball_velocity(plant.state, ub, p), abs=1e-15)


def test_trajectory_equals_the_reference_plant(p):
    """Many steps (the linkage cache in play) against Plant(reference=True)."""
    fast = Plant(p, -0.01, 0.01, 0.02, 0.0)
    ref = Plant(p, -0.01, 0.01, 0.02, 0.0, reference=True)
    u0 = (0.0, 0.0)
    for k in range(1, 401):
        t = k * H
        u1 = (0.03 * math.sin(7.0 * t), -0.02 * math.sin(5.0 * t))
        fast.step(H, u0, u1)
        ref.step(H, u0, u1)
        u0 = u1
    assert fast.on_plate
    assert fast.state == pytest.approx(ref.state, abs=1e-12, rel=0)
    assert fast.velocity == pytest.approx(ref.velocity, abs=1e-12)


def test_zero_velocity_is_handled(p):
    plant = Plant(p)                      # ball at rest: |v| = 0 in the rolling resistance
    plant.step(H, (0.0, 0.0), (0.0, 0.0))
    assert plant.state == (0.0, 0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- physics

def test_energy_is_conserved_at_fixed_tilt_without_friction(p):
    """10 s up and down a fixed 2-D tilt, frictionless: energy constant to 1e-6 (relative)."""
    # a plate large enough for 10 s of rolling; the lever r_p/d keeps the tilts moderate
    big = dataclasses.replace(p, L=10.0, OS=0.1, r_p=8.0).without_friction()
    u = (0.05, -0.03)
    tx, ty = tilt_from_servo(u[0], big), tilt_from_servo(u[1], big)
    ax = 5.0 / 7.0 * big.g * math.sin(tx)
    ay = 5.0 / 7.0 * big.g * math.sin(ty) * math.cos(tx)
    plant = Plant(big, 3.0, -1.0, -5.0 * ax, -5.0 * ay)   # thrown up the slope, back in 10 s
    uu = (u[0], u[1], 0.0, 0.0)
    e0 = ball_energy(plant.state, uu, big)
    worst = 0.0
    for _ in range(4000):
        plant.step(H, u, u)
        worst = max(worst, abs(ball_energy(plant.state, uu, big) - e0))
    assert plant.on_plate
    assert (plant.x, plant.y) == pytest.approx((3.0, -1.0), abs=1e-9)   # back at the start
    assert (plant.vx, plant.vy) == pytest.approx((5.0 * ax, 5.0 * ay), abs=1e-9)
    assert worst / abs(e0) < 1e-6


def test_positive_phi_x_rolls_the_ball_toward_plus_x(p):
    plant = Plant(p.without_friction())
    u = (0.1, 0.0)
    for _ in range(40):
        plant.step(H, u, u)
    theta = tilt_from_servo(0.1, p)
    a = 5.0 / 7.0 * p.g * math.sin(theta)
    assert plant.x == pytest.approx(0.5 * a * (40 * H) ** 2, rel=1e-9)
    assert plant.vx == pytest.approx(a * 40 * H, rel=1e-9)
    assert plant.y == 0.0 and plant.vy == 0.0


def test_friction_matches_the_forward_model_on_a_still_plate(p):
    plant = Plant(p, 0.0, 0.0, 0.2, 0.0)
    u = (0.05, 0.0)
    vx0 = plant.vx
    plant.step(H, u, u)
    a = (plant.vx - vx0) / H
    assert a == pytest.approx(forward_model_exact(0.05, vx0, p), rel=1e-3)


def test_moving_plate_state_and_velocity_are_consistent(p):
    """plant_state/ball_velocity of the model and the plant agree on a moving plate."""
    plant = Plant(p, 0.0, 0.0, 0.1, -0.1)
    ua = (0.0, 0.0, 2.0, -1.0)
    ub = (0.005, -0.0025, 2.0, -1.0)
    um = (0.0025, -0.00125, 2.0, -1.0)
    plant.step_sampled(H, ua, um, ub)
    vx, vy = plant.velocity
    assert plant_state(plant.x, plant.y, vx, vy, ub, p, plant.state[4]) == pytest.approx(
        plant.state, abs=1e-15)


# --------------------------------------------------------------------------- edge, kick

def test_ball_falls_off_past_the_edge_and_freezes(p):
    plant = Plant(p.without_friction(), 0.045, 0.0, 0.5, 0.0)
    steps = 0
    while plant.on_plate:
        plant.step(H, (0.0, 0.0), (0.0, 0.0))
        steps += 1
        assert steps < 100
    assert plant.fell_off_at == pytest.approx(0.005 / 0.5, abs=1e-12)   # linear crossing
    assert plant.x > 0.05
    frozen = plant.state
    plant.kick(-1.0, 0.0)
    for _ in range(10):
        plant.step(H, (0.1, 0.1), (0.1, 0.1))
    assert plant.state == frozen
    assert plant.velocity == (0.0, 0.0)
    assert plant.t == pytest.approx((steps + 10) * H)


def test_fall_off_time_along_the_diagonal(p):
    plant = Plant(p.without_friction(), -0.049, 0.04, -0.2, 0.4)
    while plant.on_plate:
        plant.step(H, (0.0, 0.0), (0.0, 0.0))
    # x reaches -0.05 after 5 ms, y reaches 0.05 after 25 ms: the first one counts
    assert plant.fell_off_at == pytest.approx(0.005, abs=1e-12)


def test_created_off_the_plate(p):
    plant = Plant(p, 0.06, 0.0)
    assert not plant.on_plate and plant.fell_off_at == 0.0


def test_kick_changes_the_velocity_relative_to_the_plate(p):
    plant = Plant(p)
    plant.kick(0.1, -0.05)
    assert plant.velocity == (0.1, -0.05)
    plant.step(H, (0.0, 0.0), (0.0, 0.0))
    assert plant.x == pytest.approx(0.1 * H, rel=1e-2)
    assert plant.y == pytest.approx(-0.05 * H, rel=1e-2)
    # on a moving plate too: the kick adds exactly dv to (x', y')
    plant.step_sampled(H, (0.0, 0.0, 3.0, -2.0), (0.00375, -0.0025, 3.0, -2.0),
                       (0.0075, -0.005, 3.0, -2.0))
    before = plant.velocity
    plant.kick(0.02, 0.03)
    after = plant.velocity
    assert after[0] - before[0] == pytest.approx(0.02, abs=1e-15)
    assert after[1] - before[1] == pytest.approx(0.03, abs=1e-15)
