r"""Gain design on the linearised rig, with the servo lag, the dead times and the estimator.

Why not the textbook recipe
---------------------------
Quanser's 2DBB places the poles of ``x'' = u`` under PD control from a settling time and an
overshoot (``kp = wn^2, kd = 2 zeta wn``).  That ignores the servo lag, the PWM wait,
the sensor latency and the Kalman filter; on this rig it overshoots more than asked and the
quantised sensor then drives a limit cycle whose size is set by the gain margin.  Here the
*whole* loop is modelled (per axis, in m/s^2 of commanded acceleration, linear, small angle):

    controller output u --ZOH (T/2)--+--> PWM wait d_pwm --> servo lag 1/(tau s + 1) --> 1/s^2 --> x
                                     |                                                  |
                                     |                               sensor latency d_s (Pade)
                                     |                                                  v
                                     +--> servo model (d_m, lag) --> Kalman observer <-- z
                                     |                                  |  state at t - d_s
                                     +--> predictor over H = d_s + d_m <-+
                                                  |  (x, x') when the command takes effect
                                     u = kp (b r - x_p) + ki/s (r - x_p) + kd (0 - x_p')

* ``d_m = D - d_s`` is the delay the estimator *assumes* for a command (``D`` =
  ``model.estimator_dead_time_s``),
  ``d_pwm = 1/(2 pwm_rate)`` the true mean wait for a PWM frame, ``T/2`` the control period's
  hold (common to both); every delay is a ``control.pade`` approximation.
* The Kalman filter is the continuous observer whose error poles equal those of the
  discrete steady-state filter (same process and measurement noise as the estimator), with
  the gain of the update the estimator really runs (``estimator.measurement_model``): the
  textbook update's Riccati gain for ``gaussian``; for ``cell``, whose gain depends on where
  the prior sits in its cell, the mean gain of the filter's own predict and update on a
  ball held on one cell (:func:`~.estimator.measurement.steady_state_gain`), because the
  design linearises around the ball held at its setpoint.
* The predictor is exact: ``x_p = xi_x + H xi_v + lag * int_0^H tau e^{-s tau} dtau * u``,
  realised with the Pade polynomials (``[1 - P(s)(1 + H s)] / s^2`` and
  ``[1 - P(s)] / s``).  With a perfect model the delays leave the feedback loop (a Smith
  predictor in state form): the nominal characteristic polynomial is
  ``tau s^4 + s^3 + kd s^2 + kp s + ki`` -- which is what :func:`propose_gains` places.

The predicted step is the *hard* step (``r' = r'' = 0``) with the setpoint weight and the
reference preview of the loop (the reference is read ``d_m`` ahead, so the response is shown
on the true time axis).  The margins are those of the loop broken at the servo command.

Extra predictions (things the closed-loop targets depend on):

* ``kick_max_deviation_m``: largest excursion after a 0.1 m/s velocity kick (linear, no
  saturation; the Kalman lag on the unmodelled kick is included).
* ``limit_cycle_amplitude_m``: a target on a beam boundary turns the quantiser into a relay
  of +-pitch/2; its describing function ``4 (pitch/2) / (pi a)`` against the loop gives an
  oscillation of amplitude ``a = 2 pitch |L(j w180)| / pi`` (``= 2 pitch / (pi GM)``),
  i.e. an RMS of about ``a / sqrt(2)``.  The gain margin is what keeps the ball still.

Plain numpy + python-control; nothing here is on the per-tick path.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import control as ct

from .controller import weight_time_constant
from .estimator import EstimatorTiming, make_measurement_model, measurement_variance
from .estimator.measurement import cell_half_width, steady_state_gain
from .model import InverseModel, RigParams, tilt_from_servo
from .trajectories import MIN_JERK_PEAK_ACCEL as MIN_JERK_PEAK

__all__ = ["LoopTiming", "GainDesign", "loop_timing", "propose_gains", "analyse_gains",
           "format_design", "build_loop", "pole_placement", "steady_state_kalman_gain",
           "effective_kalman_gain", "KICK_M_S", "PADE_ORDER"]

#: Velocity of the disturbance kick whose response is predicted, m/s.
KICK_M_S = 0.1
#: Order of every Pade approximation.
PADE_ORDER = 3
#: Integral pole as a fraction of the dominant natural frequency in :func:`propose_gains`.
INTEGRAL_FRACTION = 0.1
#: Settling band of the predicted step (fraction of the step).
SETTLING_BAND = 0.02
_T_END_S = 3.0
_N_T = 1501


@dataclass(frozen=True)
class LoopTiming:
    """The delays and lags of one axis' loop, s (see the module doc).

    Attributes
    ----------
    period_s : float
        Control period ``1 / controller.rate_hz``.
    latency_s : float
        Sensor latency ``latency_scans / scan_rate_hz``.
    pwm_wait_s : float
        True mean wait of a command for its PWM frame, ``1 / (2 pwm_rate_hz)``.
    model_delay_s : float
        Delay the estimator assumes for a command, ``max(0, dead_time_s - latency_s)``.
    horizon_s : float
        Prediction horizon ``latency_s + model_delay_s``.
    servo_tau_s : float
        Servo lag (true and modelled).
    scan_period_s : float
    K0, K1 : float
        Steady-state Kalman gains (1, 1/s).
    observer_poles : tuple of complex
        Continuous-time equivalent of the filter's error poles, rad/s.
    rolling_k_s2 : float
        ``1 / z^2 = r_ball (r_p / d) alpha`` (s^2): tilting the plate for an acceleration
        ``a`` moves the ball by ``-a / z^2`` (rolling geometry), a zero pair at ``+-z``.
    """

    period_s: float
    latency_s: float
    pwm_wait_s: float
    model_delay_s: float
    horizon_s: float
    servo_tau_s: float
    scan_period_s: float
    K0: float
    K1: float
    observer_poles: tuple
    rolling_k_s2: float = 0.0


@dataclass
class GainDesign:
    """A gain set and what the linearised loop predicts for it.

    Attributes
    ----------
    kp, ki, kd : float
        Gains, 1/s^2, 1/s^3, 1/s.
    setpoint_weight : float
    settling_time_s : float
        Predicted 2 % settling time of a large hard step (inf if not within 3 s): beyond the
        controller's integral zone, so the PD loop with the setpoint-weight prefilter.
    overshoot_pct : float
        Predicted overshoot of that step, %.
    gain_margin_db, phase_margin_deg : float
        Margins of the loop broken at the servo command.
    delay_margin_s : float
        Extra unmodelled delay the loop tolerates (phase margin / crossover).
    crossover_rad_s : float
        Gain crossover frequency.
    phase_crossover_rad_s : float
    bandwidth_rad_s : float
        -3 dB bandwidth of reference -> position (setpoint weight 1).
    closed_loop_poles : list of complex
        Closed-loop poles of the full model slower than the Pade artefacts, rad/s.
    stable : bool
        All closed-loop poles of the full model in the left half plane.
    kick_max_deviation_m : float
        Predicted largest excursion after a ``KICK_M_S`` kick, m.
    limit_cycle_amplitude_m : float
        Predicted quantisation limit cycle amplitude at a beam-boundary target, m.
    peak_accel_30mm_m_s2 : float
        Commanded acceleration right after a hard 30 mm step, m/s^2 (``kp b 0.03``).
    step_response : tuple of (ndarray, ndarray)
        ``(t, y)`` of the predicted unit hard step, s and 1.
    target_settling_time_s, target_overshoot_pct : float or None
        What was asked (propose_gains only).
    notes : list of str
    timing : LoopTiming
    small_step_settling_time_s, small_step_overshoot_pct : float
        The same for a step within the integral zone (the full PID answers it).
    moved_delay_margin_s : float
        The delay margin to plan with: the unmodelled dead time at which the per-axis model
        of the loop as the daemon runs it (:mod:`.loop_model`) loses the ball of a planned
        30 mm step or of a released ball (the smaller); ``delay_margin_s`` is the linear
        loop's small-signal stability margin.  NaN when not computed.
    moved_margins : dict
        :func:`~.loop_model.moved_delay_margins_s`'s figures and ``held_s``
        (:func:`~.loop_model.held_delay_margin_s`), s.
    """

    kp: float
    ki: float
    kd: float
    setpoint_weight: float
    settling_time_s: float
    overshoot_pct: float
    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    crossover_rad_s: float
    phase_crossover_rad_s: float
    bandwidth_rad_s: float
    closed_loop_poles: list
    stable: bool
    kick_max_deviation_m: float
    limit_cycle_amplitude_m: float
    peak_accel_30mm_m_s2: float
    step_response: tuple
    target_settling_time_s: float | None = None
    target_overshoot_pct: float | None = None
    notes: list = field(default_factory=list)
    timing: LoopTiming | None = None
    small_step_settling_time_s: float = math.nan
    small_step_overshoot_pct: float = math.nan
    moved_delay_margin_s: float = math.nan
    moved_margins: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-friendly view (arrays as lists, complex poles as [re, im])."""
        d = asdict(self)
        t, y = self.step_response
        d["step_response"] = {"t": [float(v) for v in t], "y": [float(v) for v in y]}
        d["closed_loop_poles"] = [[float(p.real), float(p.imag)] for p in self.closed_loop_poles]
        if self.timing is not None:
            d["timing"]["observer_poles"] = [[float(p.real), float(p.imag)]
                                             for p in self.timing.observer_poles]
        for k, v in list(d.items()):
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


# --------------------------------------------------------------------------- the model

def steady_state_kalman_gain(dt: float, accel_var: float, R: float) -> tuple[float, float]:
    """Steady-state gains ``(K0, K1)`` of the estimator's per-axis filter at a fixed ``dt``
    with the textbook (``"gaussian"``) update of variance ``R``."""
    return steady_state_gain(make_measurement_model("gaussian", R, 0.0), dt, accel_var)


_GAIN_CACHE: dict = {}


def effective_kalman_gain(cfg) -> tuple[float, float]:
    """``(K0, K1)`` of the update the estimator runs (``estimator.measurement_model``) at the
    scan period: see :func:`~.estimator.measurement.steady_state_gain` for why the cell
    update's gain is an average."""
    est, sen = cfg.estimator, cfg.sensor
    R = measurement_variance(sen.pitch_m, est.measurement_std_m)
    # the same strategy, R and cell as BallEstimator builds
    key = (est.measurement_model, R, sen.pitch_m, est.measurement_std_m, sen.scan_rate_hz,
           est.process_accel_std_m_s2)
    if key not in _GAIN_CACHE:
        strategy = make_measurement_model(est.measurement_model, R,
                                          cell_half_width(sen.pitch_m, est.measurement_std_m))
        _GAIN_CACHE[key] = steady_state_gain(strategy, 1.0 / sen.scan_rate_hz,
                                             est.process_accel_std_m_s2 ** 2)
    return _GAIN_CACHE[key]


def loop_timing(cfg) -> LoopTiming:
    """Delays, lags and Kalman gains of one axis, from the config."""
    tm = EstimatorTiming.from_config(cfg)
    scan = tm.scan_period_s
    K0, K1 = effective_kalman_gain(cfg)
    # discrete error dynamics e+ = (I - K H) F e: poles z -> s = ln(z) / T
    A = (np.eye(2) - np.array([[K0], [K1]]) @ np.array([[1.0, 0.0]])) @ np.array([[1.0, scan], [0.0, 1.0]])
    zs = np.linalg.eigvals(A).astype(complex)
    poles = tuple(complex(np.log(z) / scan) for z in zs)
    p = RigParams.from_config(cfg)
    alpha = InverseModel.from_params(p).alpha
    return LoopTiming(period_s=1.0 / cfg.controller.rate_hz, latency_s=tm.latency_s,
                      pwm_wait_s=0.5 / cfg.servo.pwm_rate_hz, model_delay_s=tm.actuator_delay_s,
                      horizon_s=tm.latency_s + tm.actuator_delay_s, servo_tau_s=tm.servo_tau_s,
                      scan_period_s=scan, K0=float(K0), K1=float(K1), observer_poles=poles,
                      rolling_k_s2=p.r_ball * p.r_p / p.d * alpha)


def _delay(T: float, n: int = PADE_ORDER) -> ct.TransferFunction:
    if T <= 0.0:
        return ct.tf([1.0], [1.0])
    num, den = ct.pade(T, n)
    return ct.tf(num, den)


def _lag(tau: float) -> ct.TransferFunction:
    return ct.tf([1.0], [tau, 1.0]) if tau > 0.0 else ct.tf([1.0], [1.0])


def _predictor_tfs(H: float, n: int = PADE_ORDER) -> tuple[ct.TransferFunction, ct.TransferFunction]:
    """``W_x = [1 - P(1 + H s)] / s^2`` and ``W_v = [1 - P] / s`` with ``P`` = Pade(e^{-sH}).

    ``W_x`` maps the acceleration over the horizon to the position it adds at its end,
    ``W_v`` to the velocity.  The Pade approximant matches ``e^{-sH}`` to order ``2n`` at 0,
    so the low-order numerator coefficients vanish and the division by ``s`` is exact.
    """
    if H <= 0.0:
        return ct.tf([0.0], [1.0]), ct.tf([0.0], [1.0])
    num, den = ct.pade(H, n)
    num, den = np.asarray(num, float), np.asarray(den, float)
    nx = np.polysub(den, np.polymul(num, [H, 1.0]))
    nv = np.polysub(den, num)
    # drop the (numerically ~0) s^0, s^1 coefficients / the s^0 coefficient
    wx = ct.tf(nx[:-2] if len(nx) > 2 else [0.0], den)
    wv = ct.tf(nv[:-1] if len(nv) > 1 else [0.0], den)
    return wx, wv


def _io(tf, inputs: str, outputs: str, name: str) -> ct.StateSpace:
    return ct.tf2ss(tf, inputs=inputs, outputs=outputs, name=name)


_OPEN_CACHE: dict = {}


def _open_loops(timing: LoopTiming, gain_ratio: float = 1.0, extra_delay_s: float = 0.0,
                n: int = PADE_ORDER):
    """The loop without the PID gains (cached): ``(plant_open, broken_open)``.

    ``plant_open``: inputs ``uc, r, d`` -> outputs ``xp, vp, q, x`` (``q`` = integral of
    ``r - xp``).  ``broken_open``: the true actuator driven by ``up`` instead of ``uc``:
    inputs ``uc, up`` -> outputs ``xp, vp, q``.
    """
    key = (timing, gain_ratio, extra_delay_s, n)
    hit = _OPEN_CACHE.get(key)
    if hit is not None:
        return hit
    tm = timing
    zoh = _delay(0.5 * tm.period_s, n)
    actuator = gain_ratio * _delay(tm.pwm_wait_s + extra_delay_s, n) * _lag(tm.servo_tau_s)
    lag = _lag(tm.servo_tau_s)
    wx, wv = _predictor_tfs(tm.horizon_s, n)
    p1, p2 = tm.observer_poles
    L0, L1 = float(-(p1 + p2).real), float((p1 * p2).real)
    kz = tm.rolling_k_s2
    common = [
        # the rolling centre xi integrates the acceleration (and takes the kicks);
        # the ball relative to the plate is x = xi - r theta = xi - kz * a_servo
        _io(ct.tf([1.0], [1.0, 0.0, 0.0]), "a", "xi", "ball"),
        _io(ct.tf([kz], [1.0]), "ap", "rollp", "roll_plant"),
        ct.summing_junction(inputs=["xi", "-rollp"], output="x", name="sum_x"),
        _io(_delay(tm.latency_s, n), "x", "z", "sensor"),
        # the estimator shifts the reading into its rolling-centre coordinate
        _io(ct.tf([kz], [1.0]), "am", "rollm", "roll_model"),
        ct.summing_junction(inputs=["z", "rollm"], output="zxi", name="sum_zxi"),
        _io(kz * lag, "uh", "rollx", "roll_pred_x"),
        _io(ct.tf([kz, 0.0], [1.0]) * lag if tm.servo_tau_s > 0 else ct.tf([0.0], [1.0]),
            "uh", "rollv", "roll_pred_v"),
        _io(zoh, "uc", "uh", "zoh"),
        _io(_delay(tm.model_delay_s + tm.latency_s, n) * lag, "uh", "am", "servo_model"),
        ct.ss([[-L0, 1.0], [-L1, 0.0]], [[L0, 0.0], [L1, 1.0]], np.eye(2), np.zeros((2, 2)),
              inputs=["zxi", "am"], outputs=["xi_x", "xi_v"], name="observer"),
        _io(lag * wx, "uh", "wx", "pred_x"),
        _io(lag * wv, "uh", "wv", "pred_v"),
        _io(ct.tf([tm.horizon_s], [1.0]), "xi_v", "hv", "gain_h"),
        _io(ct.tf([1.0], [1.0, 0.0]), "e_i", "q", "integral"),
        ct.summing_junction(inputs=["ap", "d"], output="a", name="sum_a"),
        ct.summing_junction(inputs=["xi_x", "hv", "wx", "-rollx"], output="xp", name="sum_xp"),
        ct.summing_junction(inputs=["xi_v", "wv", "-rollv"], output="vp", name="sum_vp"),
        ct.summing_junction(inputs=["r", "-xp"], output="e_i", name="sum_ei"),
    ]
    plant_open = ct.interconnect(common + [_io(actuator, "uh", "ap", "actuator")],
                                 inplist=["uc", "r", "d"], outlist=["xp", "vp", "q", "x"],
                                 check_unused=False)
    broken_open = ct.interconnect(
        [blk for blk in common if blk.name != "sum_a"]
        + [ct.summing_junction(inputs=["ap"], output="a", name="sum_a"),
           _io(zoh * actuator, "up", "ap", "actuator"),
           ct.summing_junction(inputs=["r0"], output="r", name="no_ref")],
        inplist=["uc", "up", "r0"], outlist=["xp", "vp", "q"], check_unused=False)
    if len(_OPEN_CACHE) > 32:
        _OPEN_CACHE.clear()
    _OPEN_CACHE[key] = (plant_open, broken_open)
    return plant_open, broken_open


def build_loop(timing: LoopTiming, kp: float, ki: float, kd: float, b: float = 1.0,
               gain_ratio: float = 1.0, extra_delay_s: float = 0.0, n: int = PADE_ORDER,
               weight_tc_s: float | None = None):
    """The per-axis loop as python-control state-space systems.

    Parameters
    ----------
    timing : LoopTiming
    kp, ki, kd : float
        Gains; the controller is ``uc = kp (r_w - xp) + ki q - kd vp`` with
        ``q = int (r_w - xp)`` (the derivative acts on the predicted velocity only: a hard
        step has ``r' = 0``).
    b : float
        Setpoint weight: ``r_w = F(s) r``, ``F = b + (1 - b) / (T_w s + 1)``, as the
        controller implements it.
    gain_ratio : float
        True plant gain over the modelled one (1 = alpha exact).
    extra_delay_s : float
        Unmodelled delay of the true actuator, s.
    weight_tc_s : float, optional
        ``T_w``; by default the controller's ``kp / ki``.

    Returns
    -------
    dict
        ``L``: loop broken at the servo command (``up -> -uc``); ``closed``: inputs
        ``r, d`` (reference, acceleration disturbance on the ball) -> outputs ``x, uc``;
        ``closed_b1``: the same without setpoint weighting.
    """
    plant_open, broken_open = _open_loops(timing, gain_ratio, extra_delay_s, n)
    K = np.array([[-kp, -kd, ki]])            # uc = K [xp, vp, q] + kp r_w
    tw = weight_time_constant(kp, ki) if weight_tc_s is None else weight_tc_s

    def close(bw: float) -> ct.StateSpace:
        A, B, C, D = plant_open.A, plant_open.B, plant_open.C, plant_open.D
        Cy, Cx = C[:3, :], C[3:4, :]
        Bu, Br, Bd = B[:, :1], B[:, 1:2], B[:, 2:3]
        Dyu, Dyr, Dyd = D[:3, :1], D[:3, 1:2], D[:3, 2:3]
        # u = K y + kp r_w with y = Cy x + Dyu u + Dyr r_w + Dyd d (the predicted velocity
        # feeds the command through: kz s lag): u = g (K Cy x + (K Dyr + kp) r_w + K Dyd d)
        g = 1.0 / (1.0 - (K @ Dyu).item())
        Kx = g * (K @ Cy)
        kr = g * ((K @ Dyr).item() + kp)
        kd_ = g * (K @ Dyd).item()
        Acl = A + Bu @ Kx
        Bw = Br + Bu * kr                      # the weighted reference enters P and I
        Bdd = Bd + Bu * kd_
        nx = Acl.shape[0]
        if bw < 1.0 and tw > 0.0:
            # prefilter state f: f' = (r - f)/T_w ; r_w = b r + (1 - b) f
            Ab = np.zeros((nx + 1, nx + 1))
            Ab[:nx, :nx] = Acl
            Ab[:nx, nx:] = Bw * (1.0 - bw)
            Ab[nx, nx] = -1.0 / tw
            Bb = np.zeros((nx + 1, 2))
            Bb[:nx, 0:1] = Bw * bw
            Bb[:nx, 1:2] = Bdd
            Bb[nx, 0] = 1.0 / tw
            Cb = np.zeros((2, nx + 1))
            Cb[0, :nx] = Cx
            Cb[1, :nx] = Kx
            Cb[1, nx] = kr * (1.0 - bw)
            Db = np.array([[0.0, 0.0], [kr * bw, kd_]])
            return ct.ss(Ab, Bb, Cb, Db, inputs=["r", "d"], outputs=["x", "uc"])
        return ct.ss(Acl, np.hstack([Bw, Bdd]), np.vstack([Cx, Kx]),
                     np.array([[0.0, 0.0], [kr, kd_]]), inputs=["r", "d"], outputs=["x", "uc"])

    A, B, C, D = broken_open.A, broken_open.B, broken_open.C, broken_open.D
    Bu, Bp = B[:, :1], B[:, 1:2]
    Dyu, Dyp = D[:, :1], D[:, 1:2]
    g = 1.0 / (1.0 - (K @ Dyu).item())
    L = ct.ss(A + Bu @ (g * (K @ C)), Bp + Bu * (g * (K @ Dyp).item()), -g * (K @ C),
              np.array([[-g * (K @ Dyp).item()]]), inputs=["up"], outputs=["L"])
    return {"L": L, "closed": close(b), "closed_b1": close(1.0)}


def integral_rate(kp: float, kd: float, overshoot_pct: float) -> float:
    r"""Integral corner ``wi = ki / kp`` (rad/s) whose slow tail fits the overshoot budget.

    With the integral, the slow closed-loop pole sits at ``p ~ z (1 + z kd / kp)`` next to
    the zero ``z = ki / kp``: a step overshoots by ``p/z - 1 ~ wi kd / kp``.  Half the
    budget goes to it: ``wi = 0.5 (PO/100) kp / kd``, capped at ``INTEGRAL_FRACTION`` of the
    loop's natural frequency ``sqrt(kp)``.  The integral only has to trim static offsets
    (plate level, friction mismatch); its zone keeps it out of large moves.
    """
    if kd <= 0.0 or kp <= 0.0:
        return 0.0
    return min(0.5 * overshoot_pct / 100.0 * kp / kd, INTEGRAL_FRACTION * math.sqrt(kp))


def pole_placement(tau: float, wn: float, zeta: float, wi: float | None = None,
                   kz: float = 0.0) -> tuple[float, float, float]:
    r"""PD gains placing the large-signal poles, plus a slow integral.

    The delays are removed by the predictor and the integral is out of the loop for errors
    beyond its zone, so a large step sees the servo lag, the double integrator and the
    rolling zero pair (``x = (1/s^2 - kz) a``, ``kz = 1/z^2``) under PD:

        (tau - kd kz) s^3 + (1 - kp kz) s^2 + kd s + kp = c3 (s^2 + 2 zeta wn s + wn^2)(s + p3)

    Matching coefficients gives, in closed form,

        p3 = (1 + wn^2 kz - 2 zeta wn tau) / (tau (1 + wn^2 kz) - 2 zeta wn kz)
        c3 = tau / (1 + (wn^2 + 2 zeta wn p3) kz)
        kp = c3 wn^2 p3,   kd = c3 (wn^2 + 2 zeta wn p3)

    (``kz = 0``: ``p3 = 1/tau - 2 zeta wn``; ``tau = kz = 0``: the textbook ``kp = wn^2``,
    ``kd = 2 zeta wn``).  Note ``kd < tau / kz`` always: the derivative gain is bounded by
    the servo lag against the rolling zero (14 1/s on the reference rig).  The integral gain
    is ``ki = kp wi`` (its pole near ``-wi``), ``wi = INTEGRAL_FRACTION * wn`` by default.

    Returns
    -------
    (kp, ki, kd)
    """
    if wi is None:
        wi = INTEGRAL_FRACTION * wn
    if tau <= 0.0 and kz <= 0.0:
        kp, kd = wn * wn, 2.0 * zeta * wn
    else:
        den = tau * (1.0 + wn * wn * kz) - 2.0 * zeta * wn * kz
        p3 = (1.0 + wn * wn * kz - 2.0 * zeta * wn * tau) / den if den > 0.0 else -1.0
        if p3 <= 0.0:
            raise ValueError(f"wn = {wn:.3g} rad/s is too fast for a {tau * 1e3:.0f} ms servo lag")
        c3 = tau / (1.0 + (wn * wn + 2.0 * zeta * wn * p3) * kz)
        kp = c3 * wn * wn * p3
        kd = c3 * (wn * wn + 2.0 * zeta * wn * p3)
    return kp, kp * wi, kd


# --------------------------------------------------------------------------- analysis

def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _margins(L, w: np.ndarray) -> tuple[float, float, float, float]:
    """``(gm, pm_deg, w_gc, w_pc)`` of a loop from its frequency response on ``w``.

    The loop has -270 deg at low frequency (integral on a double integrator): it is
    conditionally stable, and the phase crossover that limits a gain *increase* (and sets
    the relay limit cycle) is the first one above the gain crossover.
    """
    resp = ct.frequency_response(L, w)
    h = np.asarray(resp.complex).reshape(-1)
    mag = np.abs(h)
    ph = np.degrees(np.unwrap(np.angle(h)))
    lw, lm = np.log(w), np.log(np.maximum(mag, 1e-300))
    wgc, pm = math.nan, math.inf
    idx = np.where((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if idx.size:
        i = int(idx[-1])                  # the last crossing down: the loop's bandwidth
        f = -lm[i] / (lm[i + 1] - lm[i])
        wgc = float(math.exp(lw[i] + f * (lw[i + 1] - lw[i])))
        pm = _wrap180(180.0 + ph[i] + f * (ph[i + 1] - ph[i]))
    wpc, gm = math.nan, math.inf
    s = (ph + 180.0) / 360.0             # integer where the phase is -180 (mod 360)
    k = np.floor(s)
    for i in np.where(k[1:] != k[:-1])[0]:
        if math.isfinite(wgc) and w[i + 1] <= wgc:
            continue
        target = max(k[i], k[i + 1])
        f = (target - s[i]) / (s[i + 1] - s[i])
        m = math.exp(lm[i] + f * (lm[i + 1] - lm[i]))
        wpc = float(math.exp(lw[i] + f * (lw[i + 1] - lw[i])))
        gm = 1.0 / m if m > 0.0 else math.inf
        break
    return gm, pm, wgc, wpc


def _step_metrics(t: np.ndarray, y: np.ndarray, band: float = SETTLING_BAND) -> tuple[float, float]:
    final = 1.0
    out = np.where(np.abs(y - final) > band)[0]
    if out.size == 0:
        ts = 0.0
    elif out[-1] >= len(t) - 1:
        ts = math.inf
    else:
        ts = float(t[out[-1] + 1])
    po = max(0.0, float(np.max(y) - final) * 100.0)
    return ts, po


def _step(sysd, timing: LoopTiming) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, _T_END_S, _N_T)
    resp = ct.step_response(sysd["closed"][0, 0], t)
    y = np.asarray(resp.outputs).reshape(-1)
    # the loop reads the reference `model_delay` ahead: shift onto the true time axis (the
    # half-period hold stays in the loop: the predictor starts from the held command)
    shift = timing.model_delay_s
    t_true = t - shift
    keep = t_true >= 0.0
    return t_true[keep], y[keep]


def _evaluate(cfg, timing: LoopTiming, kp: float, ki: float, kd: float, b: float,
              full: bool = True) -> GainDesign:
    tw = weight_time_constant(kp, ki)
    # a large step: the integral is outside its zone, the loop is PD (+ the weight prefilter)
    big = build_loop(timing, kp, 0.0, kd, b, weight_tc_s=tw)
    t_true, y_true = _step(big, timing)
    settle, po = _step_metrics(t_true, y_true)
    if not full:
        return GainDesign(kp, ki, kd, b, settle, po, math.nan, math.nan, math.nan, math.nan,
                          math.nan, math.nan, [], True, math.nan, math.nan, kp * b * 0.03,
                          (t_true, y_true), timing=timing)
    notes: list[str] = []
    small = build_loop(timing, kp, ki, kd, b, weight_tc_s=tw)
    ts_small, po_small = _step_metrics(*_step(small, timing))
    w = np.logspace(-1, 3.3, 3000)
    gm, pm, wgc, wpc = _margins(small["L"], w)
    # closed-loop poles, without the Pade artefacts (they sit near 2n / delay)
    poles = np.asarray(ct.poles(small["closed"]))
    if ki == 0.0:
        # without integral action its state is decoupled (a structural pole at 0)
        poles = poles[np.abs(poles) > 1e-9]
    big_poles = np.asarray(ct.poles(big["closed"]))
    big_poles = big_poles[np.abs(big_poles) > 1e-9]
    stable = bool(np.all(poles.real < 0.0)) and bool(np.all(big_poles.real < 0.0))
    delays = [d for d in (timing.latency_s, timing.pwm_wait_s, 0.5 * timing.period_s,
                          timing.horizon_s, timing.model_delay_s + timing.latency_s) if d > 0]
    cut = 0.5 * PADE_ORDER / max(delays) if delays else math.inf
    slow: list[complex] = []
    for p in sorted((complex(p) for p in poles if abs(p) < cut), key=lambda p: (-p.real, p.imag)):
        # the servo-model and predictor blocks repeat the lag pole exactly: list it once
        if not any(abs(p - q) <= 1e-6 * max(1.0, abs(q)) for q in slow):
            slow.append(p)
    # bandwidth of r -> x without weighting
    cl1 = small["closed_b1"][0, 0]
    mag1 = np.abs(np.asarray(ct.frequency_response(cl1, w).complex).reshape(-1))
    below = np.where(mag1 < mag1[0] / math.sqrt(2.0))[0]
    bw = float(w[below[0]]) if below.size else math.inf
    # kick: an acceleration impulse of KICK_M_S (m/s) on the ball; it carries the ball far
    # beyond the integral zone, so the PD loop answers it
    t = np.linspace(0.0, _T_END_S, _N_T)
    kick = ct.impulse_response(big["closed"][0, 1], t)
    kick_dev = float(np.max(np.abs(np.asarray(kick.outputs).reshape(-1)))) * KICK_M_S
    pitch = cfg.sensor.pitch_m
    lc = 2.0 * pitch / (math.pi * gm) if math.isfinite(gm) and gm > 0 else 0.0
    dm = math.radians(pm) / wgc if math.isfinite(pm) and wgc and math.isfinite(wgc) else math.inf
    notes.append(f"steps within the integral zone see the integral: overshoot "
                 f"{po_small:.1f} %, settling {ts_small:.3f} s")
    if gm < 2.0:
        notes.append(f"gain margin {20 * math.log10(gm):.1f} dB is thin: alpha errors and the "
                     "quantiser's limit cycle will hurt")
    if pm < 35.0:
        notes.append(f"phase margin {pm:.0f} deg is thin: expect ringing")
    a_max = _max_accel(cfg)
    if kp * b * 0.03 > a_max:
        notes.append(f"a hard 30 mm step asks {kp * b * 0.03:.2f} m/s^2 > {a_max:.2f} available: "
                     "it saturates (use a shaped Step, shape_s >= "
                     f"{math.sqrt(MIN_JERK_PEAK * 0.03 / a_max):.2f} s)")
    if not stable:
        notes.append("UNSTABLE closed loop")
    d = GainDesign(kp, ki, kd, b, settle, po, 20.0 * math.log10(gm) if gm > 0 else -math.inf,
                   pm, dm, wgc, wpc, bw, slow, stable, kick_dev, lc, kp * b * 0.03,
                   (t_true, y_true), notes=notes, timing=timing)
    d.small_step_settling_time_s, d.small_step_overshoot_pct = ts_small, po_small
    return d


def _max_accel(cfg) -> float:
    p = RigParams.from_config(cfg)
    theta = tilt_from_servo(cfg.limits.phi_max, p)
    return 5.0 / 7.0 * p.g * math.sin(theta)


def _with_moved_margin(cfg, d: GainDesign, lag_ratio: float = 1.0) -> GainDesign:
    """Fill ``d.moved_delay_margin_s`` and ``d.moved_margins`` from the model of the loop as
    it runs (:mod:`.loop_model`, on a rig with ``lag_ratio`` times the configured servo
    lag): the moved ball's margins and the held ball's."""
    from .loop_model import held_delay_margin_s, moved_delay_margins_s

    g = cfg.replace(**{"controller.setpoint_weight": d.setpoint_weight})
    m = moved_delay_margins_s(g, d.kp, d.ki, d.kd, lag_ratio=lag_ratio)
    m["held_s"] = held_delay_margin_s(g, d.kp, d.ki, d.kd, lag_ratio=lag_ratio)
    m["lag_ratio"] = float(lag_ratio)
    d.moved_margins = m
    d.moved_delay_margin_s = m["moved_s"]
    return d


def analyse_gains(cfg, kp: float, ki: float, kd: float, setpoint_weight: float | None = None,
                  moved: bool = False) -> GainDesign:
    """Margins, poles, predicted step and kick of given gains on the configured rig.

    ``setpoint_weight`` defaults to ``cfg.controller.setpoint_weight``.  ``moved``: also
    the delay margins of the loop as it runs (:func:`~.loop_model.moved_delay_margins_s`,
    :func:`~.loop_model.held_delay_margin_s`: seconds of computing).
    """
    b = cfg.controller.setpoint_weight if setpoint_weight is None else float(setpoint_weight)
    d = _evaluate(cfg, loop_timing(cfg), float(kp), float(ki), float(kd), b)
    return _with_moved_margin(cfg, d) if moved else d


def propose_gains(cfg, settling_time_s: float, overshoot_pct: float, moved: bool = True,
                  lag_ratio: float = 1.0) -> GainDesign:
    """Gains for a wanted 2 % settling time and overshoot of a large hard step, delays,
    servo lag and Kalman filter included.

    The dominant pair ``(zeta, wn)`` is placed on the lag-aware large-signal polynomial
    (:func:`pole_placement`; integral ``ki = kp * INTEGRAL_FRACTION * wn``, setpoint weight
    1: with the integral zoned out of large steps there is no integral overshoot to weigh
    away), then ``wn`` and ``zeta`` are corrected until the *full* model (delays, observer,
    predictor) predicts the asked settling time and overshoot.  ``moved``: as in
    :func:`analyse_gains`, on a rig with ``lag_ratio`` times the configured servo lag (the
    worst of an uncertainty range).
    """
    ts_goal = float(settling_time_s)
    po_goal = float(overshoot_pct)
    if not (ts_goal > 0.0 and math.isfinite(ts_goal)):
        raise ValueError(f"settling time must be > 0 s, got {settling_time_s!r}")
    if not (0.0 <= po_goal < 100.0):
        raise ValueError(f"overshoot must be in [0, 100) %, got {overshoot_pct!r}")
    timing = loop_timing(cfg)
    tau = timing.servo_tau_s

    def zeta_of(po: float) -> float:
        lnp = math.log(max(po, 0.01) / 100.0)
        return -lnp / math.sqrt(math.pi ** 2 + lnp * lnp)

    kz = timing.rolling_k_s2

    def predicted(wn: float, zeta: float) -> tuple[float, float]:
        kp, ki, kd = pole_placement(tau, wn, zeta, kz=kz)
        d = _evaluate(cfg, timing, kp, ki, kd, 1.0, full=False)
        return d.settling_time_s, d.overshoot_pct

    def wn_limit(zeta: float) -> float:
        # fastest dominant pair the lag and the rolling zero leave room for (90 %)
        hi = 0.5 / tau if tau > 0 else 200.0
        lo = 0.1
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            try:
                pole_placement(tau, mid, zeta, kz=timing.rolling_k_s2)
                lo = mid
            except ValueError:
                hi = mid
        return 0.9 * lo

    zeta = max(0.5, min(1.1, zeta_of(po_goal)))
    wn = wn_limit(zeta)
    for _outer in range(6):
        # bisection on wn for the settling time (faster loop settles sooner)
        wn_max = wn_limit(zeta)
        lo, hi = 0.3, wn_max
        if predicted(hi, zeta)[0] > ts_goal:
            wn = hi
        else:
            for _ in range(20):
                mid = math.sqrt(lo * hi)
                if predicted(mid, zeta)[0] > ts_goal:
                    lo = mid
                else:
                    hi = mid
            wn = hi
        _ts, po = predicted(wn, zeta)
        if po <= po_goal + 0.05 or zeta >= 1.3:
            break
        zeta = min(1.3, zeta + 0.05 * max(1.0, po - po_goal))
    kp, _ki, kd = pole_placement(tau, wn, zeta, kz=kz)
    wi = integral_rate(kp, kd, po_goal)
    d = _evaluate(cfg, timing, kp, kp * wi, kd, 1.0)
    d.target_settling_time_s, d.target_overshoot_pct = ts_goal, po_goal
    d.notes.insert(0, f"dominant pair zeta {zeta:.2f}, wn {wn:.2f} rad/s (servo lag and rolling "
                      f"zero +-{1 / math.sqrt(kz) if kz > 0 else math.inf:.1f} rad/s included); "
                      f"integral corner ki/kp = {wi:.3f} rad/s (its slow tail fits the "
                      "overshoot budget)")
    if d.settling_time_s > ts_goal * 1.02:
        d.notes.append(f"the settling time asked ({ts_goal:g} s) is not reachable with this "
                       f"servo lag and these delays; best {d.settling_time_s:.3f} s")
    # the textbook recipe for the same specification (Quanser 2DBB: x'' = u, no lag, no
    # delay, no rolling: zeta from PO, wn = 4 / (zeta ts), kp = wn^2, kd = 2 zeta wn),
    # evaluated on this rig's loop
    zq = zeta_of(po_goal)
    wq = 4.0 / (zq * ts_goal)
    q = _evaluate(cfg, timing, wq * wq, 0.0, 2.0 * zq * wq, 1.0)
    d.notes.append(f"textbook PD for the same target (kp = wn^2 = {wq * wq:.1f}, kd = 2 zeta wn = "
                   f"{2 * zq * wq:.1f}, wn = 4/(zeta ts)) on this rig: "
                   + ("UNSTABLE" if not q.stable else
                      f"overshoot {q.overshoot_pct:.1f} %, settling {_fmt_s(q.settling_time_s)}, "
                      f"GM {q.gain_margin_db:.1f} dB, PM {q.phase_margin_deg:.0f} deg, "
                      f"quantisation limit cycle +-{q.limit_cycle_amplitude_m * 1e3:.2f} mm"))
    return _with_moved_margin(cfg, d, lag_ratio) if moved else d


def _fmt_s(v: float) -> str:
    return f"{v:.3f} s" if math.isfinite(v) else "never (within 3 s)"


def format_design(d: GainDesign) -> str:
    """Human-readable summary of a :class:`GainDesign`."""
    def f(v, fmt="{:.3f}"):
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = []
    if d.target_settling_time_s is not None:
        lines.append(f"target: settling {d.target_settling_time_s:g} s (2 %), overshoot "
                     f"{d.target_overshoot_pct:g} % (hard step)")
    lines += [
        "gains (config `controller` section):",
        f"  kp: {d.kp:.2f}   # 1/s^2",
        f"  ki: {d.ki:.2f}   # 1/s^3",
        f"  kd: {d.kd:.2f}   # 1/s",
        f"  setpoint_weight: {d.setpoint_weight:.3f}",
        "predicted on the linearised rig (servo lag, PWM wait, latency, Kalman filter, predictor):",
        f"  hard step: settling {f(d.settling_time_s)} s, overshoot {f(d.overshoot_pct, '{:.2f}')} %",
        f"  gain margin {f(d.gain_margin_db, '{:.1f}')} dB at {f(d.phase_crossover_rad_s, '{:.1f}')} rad/s, "
        f"phase margin {f(d.phase_margin_deg, '{:.1f}')} deg at {f(d.crossover_rad_s, '{:.1f}')} rad/s",
        f"  bandwidth {f(d.bandwidth_rad_s, '{:.1f}')} rad/s, stable: {'yes' if d.stable else 'NO'}",
        f"  delay margin, small signal (linear loop, phase margin / crossover): "
        f"{f(d.delay_margin_s * 1e3 if math.isfinite(d.delay_margin_s) else math.inf, '{:.1f}')} ms",
        f"  0.1 m/s kick: max deviation {f(d.kick_max_deviation_m * 1e3, '{:.1f}')} mm",
        f"  quantisation limit cycle at a beam boundary: +-{f(d.limit_cycle_amplitude_m * 1e3, '{:.2f}')} mm "
        f"(RMS ~{f(d.limit_cycle_amplitude_m * 1e3 / math.sqrt(2.0), '{:.2f}')} mm)",
        "  closed-loop poles: " + ", ".join(
            f"{p.real:.1f}{'+' if p.imag >= 0 else '-'}{abs(p.imag):.1f}j" if abs(p.imag) > 1e-9
            else f"{p.real:.1f}" for p in d.closed_loop_poles),
    ]
    mm = d.moved_margins
    if mm:
        lines += [
            "delay margins of the loop as the daemon runs it (loop_model: cell update, believed "
            "dead time fixed, PWM hold, servo lag/slew/angle/deadband, re-planner), unmodelled "
            f"dead time, servo lag x{mm.get('lag_ratio', 1.0):g}:",
            f"  held ball (nudged 2 mm, small signal): lost at +{mm['held_s'] * 1e3:.1f} ms",
            f"  at the move's amplitude: the planned 30 mm step is lost at "
            f"+{mm['step_s'] * 1e3:.1f} ms (median over start phases in the PWM frame; "
            f"+{mm['step_first_s'] * 1e3:.1f} to +{mm['step_last_s'] * 1e3:.1f} ms), the released "
            f"ball at +{mm['released_s'] * 1e3:.1f} ms",
            f"  plan with +{d.moved_delay_margin_s * 1e3:.1f} ms (the move's; the small-signal "
            "figures are not what loses a moving ball)"]
    for n in d.notes:
        lines.append(f"note: {n}")
    return "\n".join(lines)
