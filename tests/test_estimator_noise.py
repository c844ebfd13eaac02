"""LatticeNoise: reading noise beyond the grid's quantisation, from readings off its lattice."""

from __future__ import annotations

import math
import random

import pytest

from balancer_daemon.estimator.kalman import measurement_variance
from balancer_daemon.estimator.noise import (HYSTERESIS, SOFT_SHARE, WIDEN_SIGMAS, LatticeNoise,
                                             cell_for_noise)

PITCH = 0.0025
DT = 0.005


def feed(est: LatticeNoise, n: int, noise_m: float, seed: int = 1, offset_m: float = 0.0) -> int:
    """``n`` scans of a ball wandering over the grid: lattice readings (multiples of
    ``pitch / 2`` plus ``offset_m``) with Gaussian noise; returns how often std_m changed."""
    rng = random.Random(seed)
    changes = 0
    for _ in range(n):
        kx, ky = rng.randint(-30, 30), rng.randint(-30, 30)
        zx = offset_m + kx * 0.5 * PITCH + rng.gauss(0.0, noise_m)
        zy = offset_m + ky * 0.5 * PITCH + rng.gauss(0.0, noise_m)
        changes += est.observe(zx, zy)
    return changes


def test_readings_on_the_lattice_leave_the_declared_noise_alone():
    est = LatticeNoise(PITCH, 0.0003, 1.0, 0.001, DT)
    assert feed(est, 2000, 0.0) == 0
    assert est.std_m == 0.0003 and est.noise_m < 1e-9
    # the lattice's offset (centroids at (k + 1/2) p or at k p) does not matter
    off = LatticeNoise(PITCH, 0.0, 1.0, 0.001, DT)
    assert feed(off, 2000, 0.0, offset_m=0.25 * PITCH) == 0 and off.std_m == 0.0


@pytest.mark.parametrize("noise_m", [0.0001, 0.0002, 0.0004])
def test_it_measures_the_noise_beyond_quantisation(noise_m):
    est = LatticeNoise(PITCH, 0.0003, 1.0, 0.002, DT)
    feed(est, 1000, noise_m, offset_m=0.5 * PITCH)
    # a wrapped normal on a 1.25 mm lattice: within 10 % up to a third of the period
    assert est.noise_m == pytest.approx(noise_m, rel=0.1)
    want = math.hypot(0.0003, noise_m)
    assert abs(est.std_m - want) <= HYSTERESIS * want + 0.1 * noise_m


def test_it_is_bounded_and_can_be_switched_off():
    capped = LatticeNoise(PITCH, 0.0003, 1.0, 0.0005, DT)
    feed(capped, 1000, 0.002)
    assert capped.std_m == 0.0005
    off = LatticeNoise(PITCH, 0.0003, 0.0, 0.001, DT)
    assert not off.enabled and feed(off, 1000, 0.0005) == 0 and off.std_m == 0.0003
    # the ceiling is never below the declared floor
    assert LatticeNoise(PITCH, 0.0008, 1.0, 0.0005, DT).max_std == 0.0008


def test_it_waits_for_most_of_a_window_before_it_says_anything():
    est = LatticeNoise(PITCH, 0.0, 1.0, 0.001, DT)
    # two readings per scan, time constant 1 s: weight 0.5 after ln 2 s = 139 scans
    assert feed(est, 130, 0.0005) == 0 and est.std_m == 0.0
    feed(est, 20, 0.0005, seed=2)
    assert est.std_m > 0.0003
    est.reset()
    assert (est.std_m, est.noise_m, est.readings) == (0.0, 0.0, 0)


def test_from_config(cfg):
    c = cfg.replace(**{"estimator.noise_window_s": 2.0, "estimator.noise_max_std_m": 0.0007,
                       "sensor.pitch_m": 0.0005})
    est = LatticeNoise.from_config(c)
    assert est.enabled and est.period_T == 0.00025 and est.max_std == 0.0007
    assert est.declared == c.estimator.measurement_std_m


def _noisy_frames(est, n: int, noise_m: float, seed: int = 3) -> None:
    from firmware_protocol import Ball
    rng = random.Random(seed)
    for k in range(n):
        z = 0.00125 + rng.gauss(0.0, noise_m)
        est.process(k * DT + 0.005, Ball(k * 5000, z, -z, True, 16))


def test_the_estimator_widens_its_measurement_to_the_noise_it_sees(cfg):
    from balancer_daemon.estimator import BallEstimator
    c = cfg.replace(**{"estimator.noise_window_s": 0.5})
    quiet, noisy = BallEstimator(c), BallEstimator(c)
    R0, w0 = quiet.R, quiet.measurement.half_width_m
    _noisy_frames(quiet, 400, 0.0)
    _noisy_frames(noisy, 400, 0.0004)
    assert (quiet.R, quiet.measurement.half_width_m, quiet.kx.R) == (R0, w0, R0)
    std = noisy.noise.std_m
    assert std == pytest.approx(math.hypot(c.estimator.measurement_std_m, 0.0004), rel=0.15)
    assert noisy.R == measurement_variance(c.sensor.pitch_m, std) == noisy.kx.R == noisy.ky.R
    assert noisy.measurement.R == noisy.R
    d = c.estimator.measurement_std_m
    extra = math.sqrt(std * std - d * d)
    assert noisy.measurement.half_width_m == pytest.approx(
        0.5 * c.sensor.pitch_m + 2.0 * d + WIDEN_SIGMAS * extra)
    assert noisy.measurement.noise_var == pytest.approx((SOFT_SHARE * extra) ** 2)
    assert quiet.measurement.noise_var == 0.0


def test_the_cell_for_noise():
    # no extra noise: the declared cell, hard edges
    assert cell_for_noise(PITCH, 0.0003, 0.0) == (0.5 * PITCH + 0.0006, 0.0)
    half, var = cell_for_noise(PITCH, 0.0003, 0.0004)
    assert half == pytest.approx(0.5 * PITCH + 0.0006 + WIDEN_SIGMAS * 0.0004)
    assert var == pytest.approx((SOFT_SHARE * 0.0004) ** 2)


def test_closed_loop_undeclared_noise_holds_tighter_and_the_reference_rig_is_unchanged(cfg):
    """Lock-step hold, 0.5 mm of sensor noise the config does not declare."""
    from balancer_daemon.simulation import run_lockstep, score
    on = cfg.replace(**{"estimator.noise_window_s": 1.0})
    off = cfg.replace(**{"estimator.noise_window_s": 0.0})
    plant = on.replace(**{"sensor.noise_m": 0.0005})

    def hold(c, p=None):
        return score(c, "hold", run_lockstep(c, "hold", plant_cfg=p))

    a, b = hold(on, plant), hold(off, plant)
    assert not a["ball_lost"]
    assert a["steady_state_rms_mm"] < 0.7 * b["steady_state_rms_mm"]
    # no noise: the readings stay on the lattice and nothing changes, bit for bit
    assert hold(on)["steady_state_rms_mm"] == hold(off)["steady_state_rms_mm"]
