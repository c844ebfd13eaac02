"""BallEstimator, the composition: its whole F/Q/B/u/H/R sequence against filterpy (the
oracle), convergence, gating, timing (gaps, wraps, late frames), ball loss, re-acquisition
and dead-time prediction.  The parts have their own test files (test_estimator_*.py)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from filterpy.kalman import predict as fp_predict
from filterpy.kalman import update as fp_update

from balancer_daemon import estimator as E
from balancer_daemon.estimator import BallEstimator, FrameStatus, measurement_variance
from balancer_daemon.model import (InverseModel, RigParams, forward_model_exact, tilt_from_servo,
                                   tilt_rate)
from firmware_protocol import Ball
from test_estimator_kalman import _filterpy_pair, _fpmats


@pytest.fixture(scope="module")
def scan(cfg):
    """The sensor's scan period, s."""
    return 1.0 / cfg.sensor.scan_rate_hz

def close(a, b, what="", scale=0.0):
    """Agreement to 1e-12 relative.  ``scale`` is the size of the operands a difference was
    taken of (a residual y = z - x of centimetre positions is compared to 1e-12 of 1 cm)."""
    a = np.asarray(a, dtype=float).reshape(-1)
    b = np.asarray(b, dtype=float).reshape(-1)
    assert a.shape == b.shape, what
    tol = 1e-12 * np.maximum(np.maximum(np.abs(a), np.abs(b)), scale) + 1e-18
    assert np.all(np.abs(a - b) <= tol), f"{what}: {a} vs {b} (diff {np.abs(a - b)})"


def grid_reading(c: float, pitch: float, r: float) -> float:
    """Centroid of the beams a ball at ``c`` shadows (the IR grid of the simulator)."""
    lo = math.floor((c - r) / pitch) + 1
    hi = math.ceil((c + r) / pitch) - 1
    return (lo + hi) * 0.5 * pitch


# --------------------------------------------------------------------------- the 2x2 filter

def test_measurement_noise_is_quantisation_variance(cfg):
    assert measurement_variance(0.0025) == pytest.approx(0.0025 ** 2 / 12.0, rel=1e-15)
    assert measurement_variance(0.0025, 0.001) == pytest.approx(0.0025 ** 2 / 12 + 1e-6, rel=1e-15)
    est = BallEstimator(cfg)
    assert est.R == pytest.approx(measurement_variance(cfg.sensor.pitch_m,
                                                       cfg.estimator.measurement_std_m), rel=1e-15)
    bare = BallEstimator(cfg.replace(**{"estimator.measurement_std_m": 0.0}))
    assert bare.R == pytest.approx(cfg.sensor.pitch_m ** 2 / 12.0, rel=1e-15)
    assert est.accel_var == pytest.approx(cfg.estimator.process_accel_std_m_s2 ** 2)


# --------------------------------------------------------------------------- the estimator vs filterpy

class BallSim:
    """One ball, both axes, on the exact per-axis model: servo lag on the commands, frames
    at the scan rate with one scan of latency, quantised by the grid (optional noise).

    The rolling centre ``xi`` follows the still-plate forward model; the ball relative to
    the plate is ``x = xi - r_ball theta(phi)`` (the plate rolls under the ball)."""

    def __init__(self, cfg, x0=(0.0, 0.0), v0=(0.0, 0.0), noise_m=0.0, seed=0):
        self.p = RigParams.from_config(cfg)
        self.tau = cfg.servo.time_constant_s
        self.pitch = cfg.sensor.pitch_m
        self.x, self.v = list(x0), list(v0)
        self.phi, self.cmd = [0.0, 0.0], [0.0, 0.0]
        self.pending = []   # (command, time it takes effect)
        self.t = 0.0
        self.noise = noise_m
        self.rng = random.Random(seed)
        self.h = 2.5e-4

    def command(self, t, px, py, delay):
        self.pending.append((t + delay, px, py))

    def advance(self, t1):
        while self.t < t1 - 1e-12:
            h = min(self.h, t1 - self.t)
            while self.pending and self.pending[0][0] <= self.t + 1e-12:
                _, a, b = self.pending.pop(0)
                self.cmd = [a, b]
            for a in range(2):
                # exact lag over h, then the ball on the mean angle (fine steps)
                e = math.exp(-h / self.tau)
                p0 = self.phi[a]
                self.phi[a] = self.cmd[a] + (p0 - self.cmd[a]) * e
                ph = 0.5 * (p0 + self.phi[a])
                acc = forward_model_exact(ph, self.rel(a)[1], self.p)
                self.x[a] += self.v[a] * h + 0.5 * acc * h * h
                self.v[a] += acc * h
            self.t += h

    def rel(self, a):
        """Ball position and velocity relative to the plate on axis ``a``."""
        p, tau = self.p, self.tau
        th = tilt_from_servo(self.phi[a], p)
        thd = tilt_rate(self.phi[a], (self.cmd[a] - self.phi[a]) / tau, p)
        return self.x[a] - p.r_ball * th, self.v[a] - p.r_ball * thd

    def reading(self):
        zx = grid_reading(self.rel(0)[0], self.pitch, self.p.r_ball)
        zy = grid_reading(self.rel(1)[0], self.pitch, self.p.r_ball)
        if self.noise:
            zx += self.rng.gauss(0.0, self.noise)
            zy += self.rng.gauss(0.0, self.noise)
        return zx, zy


def drive(cfg, n=600, commands=None, noise_m=0.0, seed=0, spikes=(), drop=(), absent=(),
          est=None, record=None, x0=(0.01, -0.005)):
    """Run the estimator on a simulated ball; returns (estimator, errors list)."""
    est = est or BallEstimator(cfg)
    sim = BallSim(cfg, x0=x0, noise_m=noise_m, seed=seed)
    lat = est.latency_s
    scan = 1.0 / cfg.sensor.scan_rate_hz
    errs = []
    history = {}
    frames = []
    for k in range(n):
        t_scan = k * scan
        sim.advance(t_scan)
        history[k] = (*sim.rel(0), *sim.rel(1))
        zx, zy = sim.reading()
        present = k not in absent
        if k in spikes:
            zx += 0.02
        us = int(round(t_scan * 1e6)) & 0xFFFF_FFFF
        frames.append((t_scan + lat, k, Ball(us, zx, zy, present, 16 if present else 0)))
        now = t_scan + 0.0005
        frame = None
        while frames and frames[0][0] <= now + 1e-12:
            _, kk, fr = frames.pop(0)
            frame = None if kk in drop else fr
        status = est.process(now, frame)
        px, py = commands(now) if commands else (0.0, 0.0)
        est.command(now, px, py)
        sim.command(now, px, py, est.actuator_delay_s)
        if record is not None:
            record.append((now, status))
        if est.initialized and k > 100 and frame is not None and frame.ball_present:
            kk = int(round(est.t_filter / scan))
            tx, tvx, ty, tvy = history[kk]
            ex, evx, ey, evy = est.state
            errs.append((ex - tx, evx - tvx, ey - ty, evy - tvy))
    return est, errs


def wobble(now):
    # servo angles the filter must follow through the model (cosines: the ball's velocity
    # has no mean, it swings around its start instead of rolling off the plate)
    return 0.06 * math.cos(2 * math.pi * 0.9 * now), 0.05 * math.cos(2 * math.pi * 1.3 * now)


def replay_through_filterpy(trace):
    """Replay an estimator trace through filterpy's KalmanFilter and procedural functions."""
    H = np.array([[1.0, 0.0]])
    axes = None
    n_pred = n_upd = n_skip = 0
    for entry in trace:
        kind = entry[0]
        if kind == "init":
            _, zx, zy, vx, vy, R, vvar = entry
            axes = []
            for z, v in ((zx, vx), (zy, vy)):
                kf, xp = _filterpy_pair(z, v, R, vvar, R)
                axes.append([kf, xp[0], xp[1]])
        elif kind == "predict":
            _, dt, ux, uy, var, snap_x, snap_y = entry
            F, B, Q = _fpmats(dt, var)
            for ax, u, snap in ((axes[0], ux, snap_x), (axes[1], uy, snap_y)):
                kf = ax[0]
                kf.predict(u=np.array([[u]]), B=B, F=F, Q=Q)
                ax[1], ax[2] = fp_predict(ax[1], ax[2], F=F, Q=Q, u=np.array([[u]]), B=B)
                close(snap[0], kf.x_prior, "x_prior")
                close(snap[1], kf.P_prior, "P_prior")
                close(snap[0], ax[1], "procedural x prior")
                close(snap[1], ax[2], "procedural P prior")
            n_pred += 1
        elif kind == "skip":
            for ax in axes:
                ax[0].update(None)
                ax[1], ax[2] = fp_update(ax[1], ax[2], None, 1.0)
            n_skip += 1
        elif kind == "update":
            _, mx, my, post_x, post_y = entry
            for ax, m, post in ((axes[0], mx, post_x), (axes[1], my, post_y)):
                kf = ax[0]
                if m is None:
                    kf.update(None)
                    assert post is None
                    continue
                z, R = m
                kf.update(z, R=R)
                ax[1], ax[2], y, K, S, _ = fp_update(ax[1], ax[2], np.array([[z]]),
                                                     np.array([[R]]), H, return_all=True)
                x_post, P_post, K_m, S_m, y_m = post
                # the posterior sums centimetre-scale terms: a near-zero velocity carries
                # their rounding (1e-12 of 1 cm), as the residual does
                close(x_post, kf.x_post, "x_post", scale=0.01)
                close(P_post, kf.P_post, "P_post")
                close(K_m, kf.K, "K")
                close(S_m, kf.S, "S")
                close(y_m, kf.y, "y", scale=0.05)
                close(x_post, ax[1], "procedural x_post", scale=0.01)
                close(P_post, ax[2], "procedural P_post")
                close(K_m, K, "procedural K")
                close(S_m, S, "procedural S")
                close(y_m, y, "procedural y", scale=0.05)
            n_upd += 1
    return n_pred, n_upd, n_skip


@pytest.mark.parametrize("model", ["cell", "gaussian"])
def test_estimator_replays_through_filterpy(cfg, monkeypatch, model):
    """The whole estimator's F, Q, B/u, H, R sequence, with missing frames (predict-only),
    absent-ball frames, gated-out spikes and a re-acquisition, equals filterpy's to 1e-12."""
    est = BallEstimator(cfg.replace(**{"estimator.measurement_model": model}))
    assert est.measurement_model == model
    est.trace = []
    drive(cfg, n=500, commands=wobble, est=est, spikes={150, 151, 300},
          drop={200, 201, 202, 260}, absent={320, 321})
    n_pred, n_upd, n_skip = replay_through_filterpy(est.trace)
    assert n_pred > 480 and n_upd > 400
    # missing scans and outliers became predict-only steps
    assert n_skip >= 4 + 3 + 2
    assert est.outliers == 3


# --------------------------------------------------------------------------- behaviour

@pytest.mark.parametrize("model,noise", [("cell", 0.0), ("gaussian", 0.0), ("gaussian", 0.0004)])
def test_converges_on_seeded_trajectory(cfg, monkeypatch, capsys, model, noise):
    """A ball driven by a moving plate, quantised readings (plus seeded noise): the error
    figure after 0.5 s stays well inside a grid cell."""
    cfg = cfg.replace(**{"estimator.measurement_std_m": noise,
                         "estimator.measurement_model": model})
    est, errs = drive(cfg, n=1200, commands=wobble, noise_m=noise, seed=7)
    ex = np.array(errs)
    rms_pos = float(np.sqrt(np.mean(ex[:, 0] ** 2 + ex[:, 2] ** 2) / 2))
    rms_vel = float(np.sqrt(np.mean(ex[:, 1] ** 2 + ex[:, 3] ** 2) / 2))
    with capsys.disabled():
        print(f"\n[estimator {model}, noise {noise * 1e3:.1f} mm] position RMS error "
              f"{rms_pos * 1e3:.3f} mm, velocity RMS error {rms_vel * 1e3:.1f} mm/s "
              f"(quantisation alone: {cfg.sensor.pitch_m / math.sqrt(12) * 1e3:.3f} mm)")
    assert est.outliers == 0
    assert rms_pos < 0.6 * cfg.sensor.pitch_m / math.sqrt(12)      # better than the raw readings
    assert rms_vel < 0.012
    if model == "cell":
        assert rms_pos < 0.2e-3


def test_gate_rejects_injected_spikes(cfg):
    spikes = {200, 260, 261, 400}
    est, errs = drive(cfg, n=600, commands=wobble, spikes=spikes)
    assert est.outliers == len(spikes)
    assert est.reacquisitions == 0
    assert not est.lost
    ex = np.array(errs)
    assert np.max(np.abs(ex[:, 0])) < 1.5e-3      # the 20 mm spikes never reached the estimate


def test_consistent_outliers_reacquire_a_moved_ball(cfg, scan):
    """A ball moved by hand (a jump the filter cannot believe) is re-acquired after
    REACQUIRE_FRAMES consistent frames, not declared lost."""
    est = BallEstimator(cfg)
    for k in range(50):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.0, 0.0, True, 16))
    statuses = [est.process(k * scan + 0.005, Ball(k * 5000, 0.02, 0.0, True, 16))
                for k in range(50, 50 + E.REACQUIRE_FRAMES)]
    assert statuses[:-1] == [FrameStatus.REJECTED] * (E.REACQUIRE_FRAMES - 1)
    assert statuses[-1] == FrameStatus.REACQUIRED
    assert est.kx.pos == pytest.approx(0.02)
    assert est.reacquisitions == 1 and not est.lost


def test_inconsistent_outliers_mean_ball_lost(cfg, scan):
    est = BallEstimator(cfg)
    rng = random.Random(3)
    for k in range(50):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.0, 0.0, True, 16))
    for k in range(50, 50 + cfg.estimator.lost_after_rejected):
        est.process(k * scan + 0.005, Ball(k * 5000, rng.choice([-1, 1]) * rng.uniform(0.015, 0.04),
                                           rng.uniform(-0.04, 0.04), True, 16))
    assert est.lost and "outlier" in est.lost_reason
    assert est.outliers == cfg.estimator.lost_after_rejected


def test_a_ball_absent_frame_while_tracking_is_ball_lost_at_once(cfg, scan):
    est = BallEstimator(cfg)
    for k in range(20):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.001, 0.0, True, 16))
    assert est.acquired and not est.lost
    assert est.process(20 * scan + 0.005, Ball(20 * 5000, 0.0, 0.0, False, 0)) == FrameStatus.MISSING
    assert est.lost and "absent" in est.lost_reason and est.missing == 1


def test_nan_frames_mean_ball_lost_after_the_configured_count(cfg, scan):
    est = BallEstimator(cfg)
    for k in range(20):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.001, 0.0, True, 16))
    n = cfg.estimator.lost_after_missing
    for j in range(n):
        k = 20 + j
        assert not est.lost
        assert est.process(k * scan + 0.005, Ball(k * 5000, math.nan, 0.0, True, 16)) == FrameStatus.MISSING
    assert est.lost and "NaN" in est.lost_reason
    assert est.missing == n


def test_nan_frames_are_missing_and_no_frames_at_all_is_lost(cfg, scan):
    est = BallEstimator(cfg)
    for k in range(20):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.001, 0.0, True, 16))
    assert est.process(20 * scan + 0.005, Ball(20 * 5000, math.nan, 0.0, True, 16)) == FrameStatus.MISSING
    assert est.initialized and not est.lost
    # then silence: host time alone declares the ball lost
    t = 20 * scan + 0.005
    for j in range(1, 20):
        est.process(t + j * scan, None)
    assert est.lost and "no ball frame" in est.lost_reason


def test_gaps_in_the_sensor_timeline_are_predict_only_steps(cfg, scan):
    est = BallEstimator(cfg)
    est.trace = []
    for k in range(10):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.0, 0.0, True, 16))
    est.trace.clear()
    est.process(13 * scan + 0.005, Ball(13 * 5000, 0.0, 0.0, True, 16))   # 3 scans missing
    kinds = [e[0] for e in est.trace]
    assert kinds == ["predict", "skip"] * 3 + ["predict", "update"]
    assert est.missing == 3
    assert all(e[1] == pytest.approx(scan) for e in est.trace if e[0] == "predict")


def test_wrapping_timestamps_and_late_frames(cfg, scan):
    est = BallEstimator(cfg)
    start = 0xFFFF_FFFF - 12_000            # wraps after ~2 frames
    for k in range(10):
        us = (start + k * 5000) & 0xFFFF_FFFF
        st = est.process(k * scan + 0.005, Ball(us, 0.0, 0.0, True, 16))
        assert st in (FrameStatus.INITIALIZED, FrameStatus.ACCEPTED)
    assert est.t_filter == pytest.approx(9 * scan, abs=1e-9)
    # an old frame (before the last one) and a duplicate are late, never used
    old = (start + 3 * 5000) & 0xFFFF_FFFF
    assert est.process(10 * scan, Ball(old, 0.03, 0.0, True, 16)) == FrameStatus.LATE
    dup = (start + 9 * 5000) & 0xFFFF_FFFF
    assert est.process(10 * scan, Ball(dup, 0.03, 0.0, True, 16)) == FrameStatus.LATE
    assert est.late == 2 and est.kx.pos == pytest.approx(0.0, abs=1e-9)


def test_long_gap_restarts_the_filter(cfg, scan):
    est = BallEstimator(cfg)
    for k in range(10):
        est.process(k * scan + 0.005, Ball(k * 5000, 0.0, 0.0, True, 16))
    st = est.process(2.0, Ball(2_000_000, 0.01, 0.0, True, 16))
    assert st == FrameStatus.INITIALIZED and est.kx.pos == 0.01 and est.kx.vel == 0.0


def test_garbage_frames_never_raise(cfg):
    est = BallEstimator(cfg)

    class Junk:
        sensor_time_us = "soon"
        x_m = y_m = 0.0
        ball_present = True

    assert est.process(0.0, Junk()) == FrameStatus.MISSING
    for fr in (Ball(0, math.inf, 0.0, True, 1), Ball(5000, 1e300, -1e300, True, 1),
               Ball(10000, 0.0, 0.0, True, 1), Ball(2**40, 0.0, 0.0, True, 1)):
        est.process(0.01, fr)
    assert all(math.isfinite(v) for v in est.state)


def test_predict_ahead_follows_the_model_through_the_command_pipeline(cfg, scan):
    """With the ball at rest and a step command, the prediction at the moment a new command
    takes effect equals the exact solution of x'' = phi(t)/alpha with the lagged servo."""
    cfg = cfg.replace(**{"friction.b": 0.0, "friction.mu_r": 0.0, "friction.rho": 0.0})
    est = BallEstimator(cfg)
    m = est.model
    tau = est.servo_tau_s
    # frames at k*scan, arriving exactly `latency` later: the clock offset is exact
    for k in range(5):
        est.process(k * scan + est.latency_s, Ball(k * 5000, 0.0, 0.0, True, 16))
        est.command(k * scan + est.latency_s, 0.0, 0.0)
    now = 4 * scan + est.latency_s
    phi = 0.1
    est.command(now, phi, 0.0)            # takes effect at sensor time now + d - ... :
    t_eff = 4 * scan + est.latency_s + est.actuator_delay_s
    # predict for a command issued one period later
    later = now + scan
    x, vx, y, vy = est.predict_ahead(later)
    t_target = later - est.latency_s + est.latency_s + est.actuator_delay_s   # sensor time
    T = t_target - t_eff
    # phi(s) = phi (1 - exp(-s/tau)):  x = phi/alpha (T^2/2 - tau T + tau^2 (1 - e^{-T/tau}))
    x_xi = phi / m.alpha * (T * T / 2 - tau * T + tau * tau * (1 - math.exp(-T / tau)))
    v_xi = phi / m.alpha * (T - tau * (1 - math.exp(-T / tau)))
    # relative to the plate: x = xi - r theta(phi(T)), x' = xi' - r theta'
    p = est.params
    ph_T = phi * (1 - math.exp(-T / tau))
    phd_T = phi / tau * math.exp(-T / tau)
    x_ref = x_xi - p.r_ball * tilt_from_servo(ph_T, p)
    v_ref = v_xi - p.r_ball * tilt_rate(ph_T, phd_T, p)
    assert est.predicted_xi[0] == pytest.approx(x_xi, rel=1e-9, abs=1e-15)
    assert x == pytest.approx(x_ref, rel=1e-9, abs=1e-15)
    assert vx == pytest.approx(v_ref, rel=1e-9, abs=1e-15)
    assert y == 0.0 and vy == 0.0
    # and it does not disturb the filter
    assert est.kx.pos == 0.0


def test_predict_ahead_extrapolates_a_rolling_ball(cfg, scan):
    cfg = cfg.replace(**{"friction.b": 0.0, "friction.mu_r": 0.0, "friction.rho": 0.0})
    est = BallEstimator(cfg)
    v = 0.1
    for k in range(200):
        est.process(k * scan + est.latency_s, Ball(k * 5000, v * k * scan, 0.0, True, 16))
    now = 199 * scan + est.latency_s
    x, vx, _, _ = est.predict_ahead(now)
    assert vx == pytest.approx(v, abs=2e-3)
    # at the moment the command takes effect: latency + actuator delay after the scan
    assert x == pytest.approx(v * (199 * scan + est.dead_time_s), abs=0.3e-3)


def test_dead_time_split(cfg):
    est = BallEstimator(cfg)
    assert est.latency_s == pytest.approx(cfg.sensor.latency_scans / cfg.sensor.scan_rate_hz)
    # derived: latency + mean PWM wait + servo dead time; the actuator part is all but latency
    assert est.dead_time_s == pytest.approx(est.latency_s + 0.5 / cfg.servo.pwm_rate_hz
                                            + cfg.servo.dead_time_s)
    assert est.actuator_delay_s == pytest.approx(est.dead_time_s - est.latency_s)
    slow = BallEstimator(cfg.replace(**{"servo.dead_time_s": 0.05}))
    assert slow.actuator_delay_s == pytest.approx(est.actuator_delay_s + 0.05)
    short = BallEstimator(cfg.replace(**{"estimator.dead_time_s": 0.001}))
    assert short.actuator_delay_s == 0.0


def test_model_coefficients_come_from_the_rig(cfg):
    est = BallEstimator(cfg)
    ref = InverseModel.from_params(RigParams.from_config(cfg))
    assert est.model == ref
    assert est.model.alpha == pytest.approx(0.1606, abs=5e-4)


@pytest.mark.parametrize("x0", [0.0, -0.02])
def test_the_turning_plate_flings_the_ball_in_the_process_model(cfg, scan, x0):
    """With ``estimator.plate_rate_model`` the predict step adds model.plate_rate_accel at the
    servo model's angle and rate: the same frames and a servo ramp (2 rad/s for 0.25 s)
    through an estimator with and without it; once the modelled (lagged) servo follows the
    ramp, the process inputs differ by the fling 5/7 (x - L/2) theta'^2 (< 0)."""
    from balancer_daemon.model import plate_rate_accel

    p = RigParams.from_config(cfg)
    w, t_ramp = 2.0, 0.20
    runs = {}
    for on in (True, False):
        est = BallEstimator(cfg.replace(**{"estimator.plate_rate_model": on}))
        est.trace = []
        for k in range(90):
            now = k * scan + 0.0055
            est.process(now, Ball(k * 5000, x0, 0.0, True, 16))
            est.command(now, w * max(0.0, now - t_ramp), 0.0)
        runs[on] = [e for e in est.trace if e[0] == "predict"]
    on, off = runs[True], runs[False]
    assert len(on) == len(off) > 80
    assert all(a[2] == b[2] for a, b in zip(on[:35], off[:35]))     # plate still: no fling
    # the ball stays within its cell (2.5 mm), the modelled angle within 0.6 rad
    lo = plate_rate_accel(x0 - 0.0025, 0.0, 0.0, 0.0, w, 0.0, p)[0]
    hi = plate_rate_accel(x0 + 0.0025, 0.0, 0.6, 0.0, w, 0.0, p)[0]
    for a, b in zip(on[-3:], off[-3:]):
        assert lo <= a[2] - b[2] <= hi < 0.0
        assert a[3] == b[3]                                          # the y plate is still
