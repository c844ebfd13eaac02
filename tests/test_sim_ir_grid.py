"""The IR beam grid: quantised centroids, symmetry, beam counts, absence, noise, dropouts."""

from __future__ import annotations

import random

import numpy as np
import pytest

from balancer_daemon.sim.ir_grid import IRGrid


# the reference rig's plate side, beam pitch and ball radius: 0.10, 0.0025, 0.01 m
@pytest.fixture(scope="module")
def L(cfg):
    return cfg.rig.L


@pytest.fixture(scope="module")
def pitch_m(cfg):
    return cfg.sensor.pitch_m


@pytest.fixture(scope="module")
def r_ball(cfg):
    return cfg.rig.r_ball


@pytest.fixture(scope="module")
def grid(L, pitch_m, r_ball):
    """``grid(**kw)``: an IRGrid of the reference sizes unless ``plate``/``pitch``/``radius``."""
    def make(**kw) -> IRGrid:
        return IRGrid(kw.pop("plate", L), kw.pop("pitch", pitch_m), kw.pop("radius", r_ball), **kw)
    return make


def test_beams_cover_the_plate_on_the_cell_edges(pitch_m, L, grid):
    g = grid()
    assert g.beams_x == g.beams_y == 41
    pos = g.beam_positions()
    assert pos[0] == pytest.approx(-L / 2) and pos[-1] == pytest.approx(L / 2)
    assert pos[20] == 0.0                 # a beam through the centre
    assert np.allclose(np.diff(pos), pitch_m)


def test_reported_positions_are_quantised_to_half_the_pitch(pitch_m, r_ball, L, grid):
    g = grid()
    rng = random.Random(3)
    interior = L / 2 - r_ball
    for _ in range(2000):
        x, y = rng.uniform(-interior, interior), rng.uniform(-interior, interior)
        xm, ym, present, beams = g.scan(x, y, True)
        assert present
        for true, meas in ((x, xm), (y, ym)):
            q = meas / (pitch_m / 2)
            assert q == pytest.approx(round(q), abs=1e-9)       # a multiple of pitch/2
            assert abs(meas - true) <= pitch_m / 2 + 1e-12        # within half a pitch


def test_centre_and_symmetry(grid):
    g = grid()
    assert g.scan(0.0, 0.0, True)[:3] == (0.0, 0.0, True)
    rng = random.Random(4)
    for _ in range(500):
        x, y = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)
        xm, ym, _, n = g.scan(x, y, True)
        mx, my, _, mn = g.scan(-x, -y, True)
        assert (mx, my, mn) == pytest.approx((-xm, -ym, n), abs=1e-15)
        sx, sy, _, sn = g.scan(y, x, True)
        assert (sx, sy, sn) == (ym, xm, n)


def test_beam_count_of_a_20mm_ball(pitch_m, r_ball, grid):
    """A 20 mm ball shadows 8 beams of a 2.5 mm grid per axis (16 in all) away from the edges."""
    g = grid()
    assert 2 * r_ball / pitch_m == pytest.approx(8.0)
    rng = random.Random(5)
    for _ in range(200):
        x, y = rng.uniform(-0.035, 0.035), rng.uniform(-0.035, 0.035)
        assert g.scan(x, y, True)[3] == 16
    # edges of the ball exactly on beams: tangent beams are not shadowed, 7 per axis
    assert g.shadowed(0.0) == (-3, 3)
    assert g.scan(0.0, 0.0, True)[3] == 14


def test_near_the_edge_the_shadow_is_cut_and_the_centroid_biased_inward(grid):
    g = grid()
    xm, _, present, n = g.scan(0.049, 0.0, True)
    assert present and xm == pytest.approx(0.045)         # beams 40..50 mm: 5 beams
    assert n == 5 + 7
    xm, _, present, _ = g.scan(-0.05, 0.0, True)         # centre exactly on the edge
    assert present and xm == pytest.approx(-0.04625)


def test_absent_when_off_the_plate_or_between_beams(grid):
    g = grid()
    assert g.scan(0.01, 0.01, False) == (0.0, 0.0, False, 0)
    assert g.scan(0.0501, 0.0, True) == (0.0, 0.0, False, 0)
    assert g.scan(0.0, -0.07, True) == (0.0, 0.0, False, 0)
    tiny = grid(radius=0.001)                            # smaller than half the pitch
    assert tiny.scan(0.00125, 0.0, True) == (0.0, 0.0, False, 0)
    assert tiny.scan(0.0, 0.0, True) == (0.0, 0.0, True, 2)


@pytest.mark.parametrize("make_rng", [lambda s: random.Random(s), np.random.default_rng],
                         ids=["random.Random", "numpy.Generator"])
def test_dropouts_are_reproducible_with_a_seed(grid, make_rng):
    a = grid(dropout_prob=0.2, rng=make_rng(11))
    b = grid(dropout_prob=0.2, rng=make_rng(11))
    c = grid(dropout_prob=0.2, rng=make_rng(12))
    sa = [a.scan(0.01, 0.0, True) for _ in range(2000)]
    sb = [b.scan(0.01, 0.0, True) for _ in range(2000)]
    sc = [c.scan(0.01, 0.0, True) for _ in range(2000)]
    assert sa == sb and sa != sc
    lost = sum(s is None for s in sa)
    assert 320 < lost < 480                               # 400 expected, sigma ~18


@pytest.mark.parametrize("make_rng", [lambda s: random.Random(s), np.random.default_rng],
                         ids=["random.Random", "numpy.Generator"])
def test_noise_is_gaussian_and_reproducible(grid, make_rng):
    a = grid(noise_m=0.001, rng=make_rng(7))
    b = grid(noise_m=0.001, rng=make_rng(7))
    xs = np.array([a.scan(0.0, 0.0, True)[:2] for _ in range(4000)])
    ys = np.array([b.scan(0.0, 0.0, True)[:2] for _ in range(4000)])
    assert np.array_equal(xs, ys)
    assert np.abs(xs.mean(axis=0)).max() < 1e-4            # 4 sigma of the mean
    assert np.allclose(xs.std(axis=0), 0.001, rtol=0.05)
    # an absent ball gets no noise
    assert a.scan(0.0, 0.0, False) == (0.0, 0.0, False, 0)


def test_no_randomness_drawn_without_noise_or_dropouts(grid):
    rng = random.Random(1)
    g = grid(rng=rng)
    state = rng.getstate()
    g.scan(0.01, 0.02, True)
    assert rng.getstate() == state


def test_from_config(cfg, pitch_m, r_ball, L):
    noisy = cfg.replace(**{"sensor.noise_m": 0.0005, "sensor.dropout_prob": 0.1})
    g = IRGrid.from_config(noisy, random.Random(0))
    assert (g.plate_size, g.pitch, g.radius, g.noise, g.dropout) == (L, pitch_m, r_ball,
                                                                      0.0005, 0.1)
    assert IRGrid.from_config(cfg).scan(0.0, 0.0, True) == IRGrid.from_config(cfg).scan(0.0, 0.0)


def test_bad_arguments(grid):
    with pytest.raises(ValueError):
        grid(pitch=0.0)
    with pytest.raises(ValueError):
        grid(dropout_prob=1.5)
    with pytest.raises(ValueError):
        grid(noise_m=-1.0)


@pytest.mark.parametrize("axes,expect", [("x,y", (0.02, -0.01)), ("-x,y", (-0.02, -0.01)),
                                         ("y,x", (-0.01, 0.02)), ("y,-x", (-0.01, -0.02))])
def test_axes_map_the_reading(grid, axes, expect):
    g = grid(axes=axes)
    xm, ym, present, _ = g.scan(0.02, -0.01)
    assert present and (xm, ym) == pytest.approx(expect)


def test_outliers_land_anywhere_on_the_grid_at_their_rate(grid, L, pitch_m):
    g = grid(outlier_prob=0.1, rng=random.Random(3))
    far = 0
    n = 4000
    for _ in range(n):
        xm, ym, present, _ = g.scan(0.0, 0.0)
        assert present and abs(xm) <= L / 2 and abs(ym) <= L / 2
        assert (xm / (pitch_m / 2)) == pytest.approx(round(xm / (pitch_m / 2)))
        far += abs(xm) > 0.003 or abs(ym) > 0.003
    # an outlier within 3 mm of the truth on both axes is rare (~1.5 %)
    assert 0.08 * n < far < 0.12 * n


def test_without_outliers_the_random_stream_is_unchanged(grid):
    a = grid(noise_m=0.001, rng=random.Random(5))
    b = grid(noise_m=0.001, rng=random.Random(5), outlier_prob=0.0, axes="x,y")
    assert [a.scan(0.01, 0.0) for _ in range(50)] == [b.scan(0.01, 0.0) for _ in range(50)]
