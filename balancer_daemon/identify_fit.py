r"""Fitting the rig from what ``balancer identify`` recorded: commands sent, frames received.

Everything here is offline numpy on a recorded :class:`Recording`; nothing runs per tick.

Axis mapping (the open-loop tilt test)
--------------------------------------
Each reported coordinate ``s_i`` is regressed on the known tilt doublets of both servos,

    s_i(t) = p_i + v_i t + a_i t^2/2 + sum_k C_ik X_k(t),   X_k = double integral of phi_k / alpha

(``alpha``: the inverse model's rad per m/s^2).  On a rig whose axes map as ``sensor.axes``
says, ``C`` is a signed permutation: ``C_ik = sign_i`` where reported coordinate ``i`` is
plate axis ``k``.  The constant acceleration ``a`` is the plate's tilt while commanded level
(the zero offset, seen through the mapping).

Dynamics (per plate axis, closed loop with excitation)
------------------------------------------------------
The servo follows the command ``c`` after a dead time ``D`` (everything from sending it to
the frame that shows its effect: servo dead time, PWM wait, sensor latency) with a
first-order lag ``tau``; gear play ``b`` sits between servo and plate:

    phi = play_b(lag_tau(c(t - D)))
    x'' = g (phi - phi0) / alpha - beta sgn(x') ,    x_meas = x - r_ball theta(phi)

fitted as an output-error model: on a grid of ``(D, tau, b)`` the position the commands
predict is least-squares fitted to the readings with ``g`` (gain, ~1), ``phi0`` (zero
offset) and ``beta`` (rolling resistance, m/s^2) linear, and a free start position and
velocity on each :data:`SEGMENT_S` segment (so model errors do not pile up in the double
integral).  The grid point of least squared residual, refined by a parabola through its
neighbours, is the estimate.

Uncertainties are one standard deviation: linear parameters from the least-squares
covariance, ``D`` and ``tau`` from the curvature of the residual, both scaled up for the
residual's correlation (the quantised readings are not white).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Recording", "AxesFit", "AxisFit", "fit_axes", "fit_axis", "sensor_noise",
           "SEGMENT_S", "FINE_DT_S"]

#: Length of the segments that each get their own start position and velocity, s.
SEGMENT_S = 1.0
#: Grid on which the commands are filtered and integrated, s.
FINE_DT_S = 0.001
#: Dead-time grid, s (a multiple of the fine grid; searched at every fifth, then refined).
DEAD_TIMES_S = np.arange(0.0, 0.2501, 0.001)
#: Lag grid (geometric), s.
LAGS_S = np.geomspace(0.004, 0.16, 17)
#: Backlash grid, rad.
BACKLASHES_RAD = np.array([0.0, 0.004, 0.008, 0.012, 0.016, 0.020, 0.025, 0.030])


@dataclass
class Recording:
    """What the experiment saw, on the host's clock.

    Attributes
    ----------
    cmd_t : list of float
        When each servo command was sent, s.
    cmd : list of (float, float)
        The servo angles sent, rad (as the firmware got them: offsets included).
    meas_t : list of float
        When each frame's scan took place, on the host clock (s).
    meas : list of (float, float)
        The reported coordinates (the sensor's own axes), m.
    """

    cmd_t: list = field(default_factory=list)
    cmd: list = field(default_factory=list)
    meas_t: list = field(default_factory=list)
    meas: list = field(default_factory=list)

    def window(self, t0: float, t1: float) -> "Recording":
        """The part between ``t0`` and ``t1`` (commands from just before ``t0`` on)."""
        ct = np.asarray(self.cmd_t)
        i0 = max(0, int(np.searchsorted(ct, t0, side="right")) - 1)
        i1 = int(np.searchsorted(ct, t1, side="right"))
        mt = np.asarray(self.meas_t)
        j0, j1 = int(np.searchsorted(mt, t0)), int(np.searchsorted(mt, t1, side="right"))
        return Recording(self.cmd_t[i0:i1], self.cmd[i0:i1], self.meas_t[j0:j1],
                         self.meas[j0:j1])


@dataclass(frozen=True)
class AxesFit:
    """Result of the tilt test.

    Attributes
    ----------
    mapping : ((int, float), (int, float))
        As :func:`~balancer_daemon.model.parse_axes`: reported ``i`` = ``sign_i`` * plate
        axis ``index_i``.
    coupling : ndarray (2, 2)
        ``C_ik``, reported coordinate ``i`` per servo ``k`` (1 = as the model predicts).
    coupling_std : ndarray (2, 2)
    confidence : float
        How many standard deviations the chosen pairing's ``|C|`` beats the other pairing's
        (0 when a chosen coupling is below 0.3: the ball did not follow the tilt).
    drift_m_s2 : ndarray (2,)
        Constant acceleration of the reported coordinates while level-commanded, m/s^2.
    """

    mapping: tuple
    coupling: np.ndarray
    coupling_std: np.ndarray
    confidence: float
    drift_m_s2: np.ndarray


@dataclass(frozen=True)
class AxisFit:
    """Dynamics of one plate axis, each with its one-sigma uncertainty.

    Attributes
    ----------
    dead_time_s, dead_time_std_s : float
        Command sent -> its effect in a frame's scan, s.
    lag_s, lag_std_s : float
        Servo first-order time constant, s.
    backlash_rad : float
        Gear play (grid estimate, rad); ``backlash_std_rad`` its spacing-based uncertainty.
    backlash_std_rad : float
    zero_offset_rad, zero_offset_std_rad : float
        Commanded servo angle at which the plate is level, rad.
    gain, gain_std : float
        Measured over modelled tilt-to-acceleration gain (1 = ``alpha`` is right).
    rolling_m_s2, rolling_std_m_s2 : float
        Rolling-resistance deceleration, m/s^2 (``5/7 mu_r g``).
    residual_rms_m : float
    samples : int
    """

    dead_time_s: float
    dead_time_std_s: float
    lag_s: float
    lag_std_s: float
    backlash_rad: float
    backlash_std_rad: float
    zero_offset_rad: float
    zero_offset_std_rad: float
    gain: float
    gain_std: float
    rolling_m_s2: float
    rolling_std_m_s2: float
    residual_rms_m: float
    samples: int


# --------------------------------------------------------------------------- helpers

def _held(cmd_t: np.ndarray, cmd: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The command in force at each time of ``t`` (the last one sent at or before it)."""
    idx = np.searchsorted(cmd_t, t, side="right") - 1
    return cmd[np.clip(idx, 0, len(cmd) - 1)]


def _double_integral(a: np.ndarray, dt: float) -> np.ndarray:
    """``int int a`` on a uniform grid (trapezoid, then rectangle), from 0 at the start."""
    v = np.concatenate(([0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)))
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))


def _lag(u: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """First-order lag of a signal held over each ``dt`` (exact for the hold)."""
    if tau <= 0.0:
        return u.copy()
    k = -math.expm1(-dt / tau)
    out = np.empty_like(u)
    y = float(u[0])
    for i, ui in enumerate(u.tolist()):
        out[i] = y
        y += (ui - y) * k
    return out


def _play(u: np.ndarray, width: float) -> np.ndarray:
    """Backlash of total ``width`` (rad) on a sampled input, centred at the start."""
    if width <= 0.0:
        return u
    h = 0.5 * width
    out = np.empty_like(u)
    y = float(u[0])
    for i, ui in enumerate(u.tolist()):
        if ui - y > h:
            y = ui - h
        elif y - ui > h:
            y = ui + h
        out[i] = y
    return out


class _Segments:
    """Projection that removes a free line ``a_s + b_s (t - t_s)`` per segment."""

    def __init__(self, t: np.ndarray, seg: np.ndarray):
        self.seg = seg
        n = int(seg.max()) + 1
        t0 = np.full(n, np.inf)
        np.minimum.at(t0, seg, t)
        self.u = t - t0[seg]
        self.n = n
        u = self.u
        self.s0 = np.bincount(seg, minlength=n).astype(float)
        self.s1 = np.bincount(seg, u, minlength=n)
        self.s2 = np.bincount(seg, u * u, minlength=n)
        self.det = self.s0 * self.s2 - self.s1 * self.s1

    def residual(self, c: np.ndarray) -> np.ndarray:
        seg, u, n = self.seg, self.u, self.n
        sc = np.bincount(seg, c, minlength=n)
        suc = np.bincount(seg, u * c, minlength=n)
        det = np.where(self.det > 0, self.det, np.inf)
        b = (self.s0 * suc - self.s1 * sc) / det
        a = np.where(self.det > 0, (sc - b * self.s1) / np.maximum(self.s0, 1.0), sc / np.maximum(self.s0, 1.0))
        return c - a[seg] - b[seg] * u

    @property
    def free_parameters(self) -> int:
        return int(np.sum(self.s0 >= 2) * 2 + np.sum(self.s0 == 1))


def _segments(t: np.ndarray, length: float, gap: float = 0.05) -> np.ndarray:
    """Segment ids: a new segment every ``length`` s and after every gap of ``gap`` s."""
    seg = np.zeros(len(t), dtype=int)
    start = t[0] if len(t) else 0.0
    k = 0
    for i in range(1, len(t)):
        if t[i] - t[i - 1] > gap or t[i] - start >= length:
            k += 1
            start = t[i]
        seg[i] = k
    return seg


def _lstsq(X: np.ndarray, y: np.ndarray):
    """``(beta, ssr, cov_unscaled)`` of ``y ~ X beta``."""
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ beta
    try:
        cov = np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        cov = np.full((X.shape[1], X.shape[1]), np.inf)
    return beta, float(r @ r), cov, r


def _correlation_factor(r: np.ndarray, seg: np.ndarray) -> float:
    """``N / N_eff`` from the residual's lag-1 autocorrelation within segments."""
    same = seg[1:] == seg[:-1]
    if r.size < 3 or not same.any():
        return 1.0
    a, b = r[1:][same], r[:-1][same]
    den = float(np.sqrt((a @ a) * (b @ b)))
    rho = float(a @ b) / den if den > 0 else 0.0
    rho = min(max(rho, 0.0), 0.98)
    return (1.0 + rho) / (1.0 - rho)


def _parabola_min(xs: np.ndarray, ys: np.ndarray, i: int) -> tuple[float, float]:
    """Vertex and curvature ``y''`` of the parabola through points ``i-1, i, i+1``."""
    if i <= 0 or i >= len(xs) - 1:
        return float(xs[i]), math.nan
    x0, x1, x2 = xs[i - 1], xs[i], xs[i + 1]
    y0, y1, y2 = ys[i - 1], ys[i], ys[i + 1]
    d1 = (y1 - y0) / (x1 - x0)
    d2 = (y2 - y1) / (x2 - x1)
    curv = 2.0 * (d2 - d1) / (x2 - x0)
    if not curv > 0:
        return float(x1), math.nan
    # vertex of the parabola: x1 - y'(x1) / y'' with y'(x1) from the two slopes
    slope1 = (d1 * (x2 - x1) + d2 * (x1 - x0)) / (x2 - x0)
    xv = x1 - slope1 / curv
    xv = min(max(xv, x0), x2)
    return float(xv), float(curv)


# --------------------------------------------------------------------------- the tilt test

def _tilt_regressors(mt, ct, cmd, t0, align, alpha) -> np.ndarray:
    """Columns ``1, t, t^2/2, X_x, X_y`` at the reading times; ``align[k] = (D, tau)``
    is servo ``k``'s dead time and lag."""
    tf = np.arange(t0 - 0.25, mt[-1] + FINE_DT_S, FINE_DT_S)
    cols = [np.ones_like(mt), mt - t0, 0.5 * (mt - t0) ** 2]
    for k in (0, 1):
        D, tau = align[k]
        held = _held(ct, cmd[:, k], tf - D)
        base = held[np.searchsorted(tf, t0)]
        phi = _lag(held - base, tau, FINE_DT_S)
        # the integral up to t0 is a line, which the free p, v absorb
        cols.append(np.interp(mt, tf, _double_integral(phi / alpha, FINE_DT_S)))
    return np.column_stack(cols)


def fit_axes(rec: Recording, alpha: float) -> AxesFit:
    """Axis mapping and signs from an open-loop tilt test (see the module doc).

    Each servo's regressor is aligned on the dead time and lag that fit best (coarse grids,
    one servo at a time): the doublets' net displacement hardly depends on them, but a
    misaligned tail of one doublet would leak into the other's coefficient.
    """
    mt = np.asarray(rec.meas_t, float)
    meas = np.asarray(rec.meas, float).reshape(-1, 2)
    ct = np.asarray(rec.cmd_t, float)
    cmd = np.asarray(rec.cmd, float).reshape(-1, 2)
    if mt.size < 10 or ct.size < 2:
        raise ValueError("too few frames or commands for the tilt test")
    t0 = min(mt[0], ct[0])
    grid = [(D, tau) for tau in (0.01, 0.025, 0.05) for D in np.arange(0.0, 0.2001, 0.01)]

    def ssr_of(align):
        X = _tilt_regressors(mt, ct, cmd, t0, align, alpha)
        return sum(_lstsq(X, meas[:, i])[1] for i in (0, 1))

    align = list(min(((g, g) for g in grid), key=ssr_of))
    # the drift from the common alignment: the per-servo one trades it against the tails
    X0 = _tilt_regressors(mt, ct, cmd, t0, align, alpha)
    drift = np.array([_lstsq(X0, meas[:, i])[0][2] for i in (0, 1)])
    for k in (0, 1, 0, 1):
        align[k] = min(grid, key=lambda g: ssr_of([g if j == k else align[j] for j in (0, 1)]))
    X = _tilt_regressors(mt, ct, cmd, t0, align, alpha)
    C = np.zeros((2, 2))
    Cs = np.zeros((2, 2))
    for i in (0, 1):
        beta, ssr, cov, _r = _lstsq(X, meas[:, i])
        s2 = ssr / max(1, len(mt) - X.shape[1])
        std = np.sqrt(np.maximum(np.diag(cov) * s2, 0.0))
        C[i] = beta[3:5]
        Cs[i] = np.maximum(std[3:5], 1e-3)     # a grid reading is never exact: floor at 0.1 %
    A = np.abs(C)
    spread = float(np.sqrt(np.sum(Cs * Cs)))
    straight = A[0, 0] + A[1, 1] - A[0, 1] - A[1, 0]
    idx = (0, 1) if straight >= 0 else (1, 0)
    chosen = min(A[0, idx[0]], A[1, idx[1]])
    # how many standard deviations the chosen pairing beats the other, unless a chosen
    # coupling is too weak to be a servo at all (a ball that did not roll)
    conf = abs(straight) / spread if chosen > 0.3 else 0.0
    mapping = tuple((idx[i], 1.0 if C[i, idx[i]] > 0 else -1.0) for i in (0, 1))
    return AxesFit(mapping, C, Cs, float(conf), drift)


# --------------------------------------------------------------------------- dynamics

class _AxisProblem:
    """One plate axis' recording, prepared for many ``(D, tau, b)`` evaluations."""

    def __init__(self, t: np.ndarray, z: np.ndarray, cmd_t: np.ndarray, cmd: np.ndarray,
                 alpha: float, roll_k: float, t_begin: float, hinge_m: float = 0.0,
                 tilt_k: float = 0.0, pwm_period_s: float = 0.0, deadband_rad: float = 0.0):
        self.t, self.z, self.alpha, self.roll_k = t, z, alpha, roll_k
        self.hinge, self.tilt_k = hinge_m, tilt_k
        self.pwm, self.deadband = pwm_period_s, deadband_rad
        self.cmd_t, self.cmd = cmd_t, cmd
        self.t0 = min(t_begin, t[0]) - DEAD_TIMES_S[-1] - 0.05
        self.tf = np.arange(self.t0, t[-1] + FINE_DT_S, FINE_DT_S)
        self.cmd_f = _held(cmd_t, cmd, self.tf)
        self.seg = _segments(t, SEGMENT_S)
        self.proj = _Segments(t, self.seg)
        # sgn(x') from the readings, smoothed over +-25 ms (a rolling ball on 1.25 mm steps)
        w = 0.025
        zi_hi = np.interp(t + w, t, z)
        zi_lo = np.interp(t - w, t, z)
        v = (zi_hi - zi_lo) / (2 * w)
        sgn_f = np.interp(self.tf, t, np.tanh(v / 0.01))
        self.x_sgn = self.proj.residual(np.interp(t, self.tf, _double_integral(sgn_f, FINE_DT_S)))
        self.x_t2 = self.proj.residual(0.5 * (t - self.t0) ** 2)
        # viscous damping: int int x' = int x (the position's integral), from the readings
        z_f = np.interp(self.tf, t, z)
        self.x_visc = self.proj.residual(np.interp(t, self.tf, np.concatenate(
            ([0.0], np.cumsum(0.5 * (z_f[1:] + z_f[:-1]) * FINE_DT_S)))))
        # distance from the hinge on the fine grid, for the centrifugal term
        self.u_f = np.interp(self.tf, t, z) - hinge_m
        self._cache: dict = {}
        self._pos = (t - self.tf[0]) / FINE_DT_S
        self._zr = self.proj.residual(z)
        self._known = np.column_stack((self.x_t2, self.x_sgn, self.x_visc))
        self._gram = np.zeros((4, 4))
        self._gram[1:, 1:] = self._known.T @ self._known

    @property
    def phases(self) -> np.ndarray:
        """PWM edge phases to search (the servo latches the command at its own edges)."""
        if self.pwm <= 0.0:
            return np.zeros(1)
        return np.arange(0.0, self.pwm - 1e-9, min(self.pwm, 0.004))

    def latched(self, phase: float) -> np.ndarray:
        """The servo's target on the fine grid: the command latched at each PWM edge, kept
        unless it moved by at least the deadband."""
        if self.pwm <= 0.0:
            return self.cmd_f
        P = self.pwm
        tf = self.tf
        k0 = math.floor((tf[0] - phase) / P)
        edges = phase + P * np.arange(k0, math.floor((tf[-1] - phase) / P) + 1)
        at_edge = _held(self.cmd_t, self.cmd, edges)
        if self.deadband > 0.0:
            out = at_edge.tolist()
            cur = out[0]
            db = self.deadband
            for i, v in enumerate(out):
                if abs(v - cur) >= db:
                    cur = v
                out[i] = cur
            at_edge = np.asarray(out)
        idx = np.clip(np.searchsorted(edges, tf, side="right") - 1, 0, len(edges) - 1)
        return at_edge[idx]

    def servo(self, tau: float, b: float, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        key = (tau, b, phase)
        hit = self._cache.get(key)
        if hit is None:
            phi = _play(_lag(self.latched(phase), tau, FINE_DT_S), b)
            # x'' = g (phi - phi0) / alpha + 5/7 u theta'^2 (+ friction): the plate swings
            # about its hinge, and the centrifugal part does not average out
            thd = self.tilt_k * np.gradient(phi, FINE_DT_S) if self.hinge else 0.0
            acc = phi / self.alpha + (5.0 / 7.0) * self.u_f * thd * thd
            hit = (phi, _double_integral(acc, FINE_DT_S))
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def _at(self, arr: np.ndarray, D: float) -> np.ndarray:
        """``arr`` (fine grid) at the reading times minus ``D``: linear interpolation, with
        the index arithmetic shared by every ``D`` on the fine grid."""
        pos = self._pos - D / FINE_DT_S
        i = np.floor(pos).astype(int)
        w = pos - i
        i = np.clip(i, 0, arr.size - 2)
        return arr[i] * (1.0 - w) + arr[i + 1] * w

    def evaluate(self, D: float, tau: float, b: float, full: bool = False, phase: float = 0.0):
        phi, ii = self.servo(tau, b, phase)
        P = self.proj
        a = P.residual(self._at(ii, D))
        # the grid sees x = xi - r theta: the rolling geometry moves the reading with the tilt
        y = self._zr + self.roll_k * P.residual(self._at(phi, D))
        if full:
            X = np.column_stack((a, self._known))
            return _lstsq(X, y)
        # normal equations of y ~ [a, t2, sgn, visc]: SSR = y'y - beta' X'y
        G = self._gram.copy()
        G[0, 0] = a @ a
        G[0, 1:] = G[1:, 0] = a @ self._known
        Xy = np.concatenate(([a @ y], y @ self._known))
        try:
            beta = np.linalg.solve(G, Xy)
        except np.linalg.LinAlgError:
            return math.inf
        return float(y @ y - beta @ Xy)


def fit_axis(t, z, cmd_t, cmd, alpha: float, roll_k: float = 0.0, t_begin: float | None = None,
             backlash: bool = True, hinge_m: float = 0.0, tilt_k: float = 0.0,
             pwm_period_s: float = 0.0, deadband_rad: float = 0.0) -> AxisFit:
    """Dead time, lag, backlash, zero offset, gain and rolling resistance of one plate axis.

    Parameters
    ----------
    t, z : array
        Scan times on the host clock (s) and the plate-axis reading (m) of present frames.
    cmd_t, cmd : array
        When each command was sent (s) and its angle for this axis (rad).
    alpha : float
        Modelled rad per m/s^2.
    roll_k : float
        ``r_ball r_p / d``: the reading moves by ``-roll_k phi`` as the plate tilts (m/rad).
    t_begin : float, optional
        When the recording starts (commands before it are the initial state).
    hinge_m, tilt_k : float
        Where the plate's hinge is on this axis (m, ``L/2``) and ``r_p / d`` (tilt per servo
        angle): the centrifugal ``5/7 (x - hinge) theta'^2`` of a swinging plate is modelled.
    pwm_period_s, deadband_rad : float
        The servo's PWM frame and deadband: the command is latched at edges of unknown
        phase (searched), a change below the deadband ignored.  The dead time returned
        includes the mean wait for an edge, ``pwm_period_s / 2``.
    backlash : bool
        Search the backlash grid too (else assume none).
    """
    t = np.asarray(t, float)
    z = np.asarray(z, float)
    cmd_t = np.asarray(cmd_t, float)
    cmd = np.asarray(cmd, float)
    if t.size < 200:
        raise ValueError(f"too few frames to fit the dynamics ({t.size})")
    prob = _AxisProblem(t, z, cmd_t, cmd, alpha, roll_k, t[0] if t_begin is None else t_begin,
                        hinge_m, tilt_k, pwm_period_s, deadband_rad)
    D_grid, tau_grid = DEAD_TIMES_S, LAGS_S

    def search(b: float, D_cands, tau_cands, phases):
        """Least residual over the candidates: ``(ssr, D, tau, phase)``."""
        best = (math.inf, 0.0, 0.0, 0.0)
        for ph in phases:
            for tau in tau_cands:
                for D in D_cands:
                    v = prob.evaluate(D, tau, b, phase=ph)
                    if v < best[0]:
                        best = (v, float(D), float(tau), float(ph))
        return best

    def fine(b: float, coarse):
        _v, D0, tau0, _ph = coarse
        j0 = int(np.argmin(np.abs(tau_grid - tau0)))
        taus = tau_grid[max(0, j0 - 1): j0 + 2]
        Ds = D_grid[np.abs(D_grid - D0) <= 0.0061]
        return search(b, Ds, taus, prob.phases)

    b = 0.0
    best = fine(b, search(b, D_grid[::5], tau_grid[::2], prob.phases))
    if backlash:
        _v, D0, tau0, ph0 = best
        ssr_b = [prob.evaluate(D0, tau0, bb, phase=ph0) for bb in BACKLASHES_RAD]
        b = float(BACKLASHES_RAD[int(np.argmin(ssr_b))])
        if b > 0.0:
            best = fine(b, search(b, D_grid[::5], tau_grid[::2], prob.phases))
    _v, D1, tau1, ph = best
    # profiles through the optimum for the refinement and the curvature
    i = int(np.argmin(np.abs(D_grid - D1)))
    j = int(np.argmin(np.abs(tau_grid - tau1)))
    prof_D = np.array([prob.evaluate(D, tau1, b, phase=ph) for D in D_grid])
    prof_tau = np.array([prob.evaluate(D1, tau, b, phase=ph) for tau in tau_grid])
    # refine: parabolas through the neighbours in D (at the best lag) and in log(lag)
    D_hat, curv_D = _parabola_min(D_grid, prof_D, i)
    ltau = np.log(tau_grid)
    lt_hat, curv_lt = _parabola_min(ltau, prof_tau, j)
    tau_hat = float(math.exp(lt_hat))
    beta, ssr_min, cov, r = prob.evaluate(D_hat, tau_hat, b, full=True, phase=ph)
    n = t.size
    p = 4 + prob.proj.free_parameters + 2
    s2 = ssr_min / max(1, n - p)
    k = _correlation_factor(r, prob.seg)
    std = np.sqrt(np.maximum(np.diag(cov) * s2 * k, 0.0))
    g, c2, c3, _c4 = (float(v) for v in beta)
    # x'' = g phi / alpha - g phi0 / alpha - beta_r sgn  ->  phi0 = -c2 alpha / g
    phi0 = -c2 * alpha / g if g != 0 else math.nan
    phi0_std = abs(alpha / g) * math.hypot(std[1], c2 * std[0] / g) if g != 0 else math.nan
    # one sigma where the residual rises by s2 k: delta = sqrt(2 s2 k / y'')
    D_std = math.sqrt(2.0 * s2 * k / curv_D) if curv_D == curv_D else DEAD_TIMES_S[1]
    lt_std = math.sqrt(2.0 * s2 * k / curv_lt) if curv_lt == curv_lt else ltau[1] - ltau[0]
    b_step = float(BACKLASHES_RAD[1] - BACKLASHES_RAD[0]) if backlash else 0.0
    # the mean wait for a PWM edge is part of the dead time the estimator predicts across
    D_hat += 0.5 * prob.pwm
    return AxisFit(dead_time_s=float(D_hat), dead_time_std_s=float(D_std), lag_s=tau_hat,
                   lag_std_s=tau_hat * float(lt_std), backlash_rad=b, backlash_std_rad=b_step,
                   zero_offset_rad=float(phi0), zero_offset_std_rad=float(phi0_std), gain=g,
                   gain_std=float(std[0]), rolling_m_s2=-c3, rolling_std_m_s2=float(std[2]),
                   residual_rms_m=float(math.sqrt(ssr_min / n)), samples=int(n))


def sensor_noise(z: np.ndarray, pitch_m: float) -> tuple[float, float]:
    """``(sigma, sigma_std)``: Gaussian noise on the readings beyond their quantisation, m.

    From consecutive differences of a still ball: without noise they are 0, or a
    half-pitch step where the ball crosses a beam; with noise ``sigma`` they are
    ``N(0, 2 sigma^2)``.  The robust spread (MAD) of the differences ignores the steps.
    """
    z = np.asarray(z, float)
    if z.size < 20:
        return math.nan, math.nan
    d = np.diff(z)
    mad = float(np.median(np.abs(d - np.median(d))))
    sigma = 1.4826 * mad / math.sqrt(2.0)
    if sigma < 0.02 * pitch_m:
        sigma = 0.0
    return sigma, sigma / math.sqrt(max(1.0, 0.5 * d.size)) + 0.05 * pitch_m * (sigma == 0.0)
