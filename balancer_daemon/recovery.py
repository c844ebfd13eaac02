r"""Kick recovery: a nonlinear reaction to a ball kicked off its reference.

The linear loop (PID on the estimator's state) reacts to a kick as late as the estimator's
velocity does, and the estimator is slow on purpose: its process noise is small so that the
quantised readings of a ball at rest do not shake the plate.  A ball kicked from rest on a
``pitch`` grid tells the grid nothing but "it left its cell" until it crosses the *next*
boundary one ``pitch`` later; only then do two crossing times give its speed.  This module
watches those crossings, per axis, and acts in three steps:

1. **brace** (a crossing while the ball was believed at rest): a kick or a slow drift, nobody
   can tell yet (the estimator's state before the crossing does not tell them apart
   either).  Both get a small brake acceleration against the crossing, ``-brace_accel``,
   for at most :data:`BRACE_S`, withdrawn at once when the ball crosses back: small enough
   that a drift hardly notices it, but the servo is already moving when the kick is
   confirmed one pitch later (the plate needs its PWM wait, lag and dead time before it
   tilts at all).
2. **kick** (a second crossing the same way within :data:`BRACE_S`): the speed is known,

       v = (x_c2 - x_c1) / (t_c2 - t_c1)                  (two boundaries, two times)

   and handed to the estimator with where the ball is, ``x_c2 + v (t - t_c2)`` (its
   velocity and position corrected by the difference, their variances set to what the
   crossing times leave, :func:`crossing_speed_var`), so the linear loop brakes on the
   true state.
3. **return** (the braked ball turns, ``v`` through 0, while the reference is at rest): a
   time-optimal move from the estimated state and the acceleration last commanded (the
   braking tilt is continued, not dropped) back to the reference, planned by
   :func:`~.planner.plan_axis` within :attr:`KickRecovery.limits`; the loop follows it
   (position, velocity and feedforward acceleration) instead of the resting reference
   until it ends, so the return is the feedforward's, not a slow linear pull.  A new kick
   or a reference that starts to move ends it.

The reference the user gave is never changed (telemetry and metrics keep it).  Nothing
here reads a clock: times are the estimator's sensor times and the loop's ``now``.

Units: m, m/s, m/s^2, s.  Plain floats (per-tick path).
"""

from __future__ import annotations

import math

from .planner import MoveLimits, plan_axis

__all__ = ["CrossingTracker", "KickRecovery", "crossing_speed_var", "BRACE_S",
           "REST_SPEED_M_S", "BRACE_ACCEL_M_S2", "RETURN_ACCEL_FRACTION", "KICK_SPEED_M_S"]

#: Longest a brace lasts without a second crossing, s: a kick slower than ``pitch / BRACE_S``
#: (0.083 m/s on a 2.5 mm grid) is met at its second crossing; the brace of a drift is over
#: before the servo has done much of it.
BRACE_S = 0.03
#: Slowest kick, m/s: two crossings closer in speed than this (a fine grid, a slow drift)
#: are the linear loop's.
KICK_SPEED_M_S = 0.05
#: A second crossing at least this many standard deviations of the estimator's predicted
#: reading from its prediction: kicks measure 2.4-3.2, crossings of a noisy reading (sensor
#: noise beyond the grid's) 0-1.
KICK_SURPRISE_SIGMA = 2.0
#: Fewest scans between the two crossings of a kick: on a grid fine enough to be crossed
#: sooner, the crossing times tell the speed no better than the estimator already knows it.
MIN_SPAN_SCANS = 3
#: A kicked axis whose ball has not turned this long after its last crossing goes back to
#: the linear loop alone, s.
KICK_S = 0.3
#: A crossing sooner than this after the axis' previous one is a ball dithering on a
#: boundary, not a kick from rest: no brace, s.
QUIET_S = 0.1
#: A crossing counts as "from rest" when the estimated speed along the axis is below this, m/s.
REST_SPEED_M_S = 0.02
#: The brake acceleration of a brace, m/s^2 (against the crossing direction), when none is
#: configured (``controller.kick_brace_m_s2``).  Every slow drift across a beam is braced
#: too, so it stays small: a few mrad of servo angle (docs/MOTION.md, "Kick recovery").
BRACE_ACCEL_M_S2 = 0.0
#: A crossing is braced when its boundary lies at most this many pitches behind the
#: reference (along the crossing): the beam under a reference on a beam is crossed away
#: from it, whichever way.
BRACE_BEHIND = 0.25
#: ... and at most this many pitches from it: a kick is met at rest at the reference...
BRACE_REACH = 1.01
#: ... which has not moved for this long, s: a ball still settling after a move crosses the
#: beams near its target slowly, by the loop's doing.
BRACE_AFTER_MOVE_S = 1.0
#: A kicked ball turns back (the return move starts) when its predicted speed along the
#: kick has fallen to this fraction of the kick's: 0, when it has turned (with the return
#: starting from the braking acceleration, an earlier start only carries the ball further).
RETURN_SPEED_FRACTION = 0.0
#: A return move the ball lags by more than this along its motion is abandoned, m.
RETURN_LAG_M = 0.005
#: The return move plans with this fraction of the rig's acceleration and followable jerk:
#: a faster return lands the ball off target (the estimator lags a fast move by about a
#: cell) and resettles later.
RETURN_ACCEL_FRACTION = 0.4

_IDLE, _BRACE, _KICK, _RETURN = 0, 1, 2, 3


def crossing_speed_var(pitch_m: float, span_s: float, scan_s: float) -> float:
    """Variance of the speed from two crossings ``span_s`` apart, each timed to one scan
    (uniform, variance ``scan^2/12``) (m^2/s^2).

    ``v = pitch / T``: ``dv = pitch / T^2 dT``, ``var(dT) = 2 scan^2 / 12``.
    """
    # var(v) = (pitch / T^2)^2 * 2 scan^2 / 12
    return (pitch_m / (span_s * span_s)) ** 2 * scan_s * scan_s / 6.0


class CrossingTracker:
    """The cell-boundary crossings of one axis' quantised reading.

    Parameters
    ----------
    pitch_m : float
        Grid pitch, m: readings are cell centres (odd multiples of ``pitch / 2``) or, for a
        ball exactly on a beam, the boundary itself.

    Attributes
    ----------
    z : float
        The last reading, m (NaN before any).
    t_c, x_c : float
        Time (s, the scan's sensor time less half a scan) and boundary (m) of the last crossing.
    direction : int
        +1 / -1: the last crossing's direction; 0 before any.
    """

    __slots__ = ("pitch", "z", "t_c", "x_c", "direction")

    def __init__(self, pitch_m: float):
        self.pitch = float(pitch_m)
        self.reset()

    def reset(self) -> None:
        self.z = math.nan
        self.t_c = self.x_c = math.nan
        self.direction = 0

    def observe(self, t_s: float, z_m: float, scan_s: float) -> int:
        """A reading ``z_m`` scanned at ``t_s``: +1 / -1 when it crossed a boundary upward /
        downward since the last reading, else 0."""
        z0, self.z = self.z, z_m
        if not (z0 - z0 == 0.0) or abs(z_m - z0) < 0.25 * self.pitch:
            return 0
        p = self.pitch
        # the last boundary passed: below the new reading going up, above it going down
        if z_m > z0:
            d, x = 1, p * math.floor(z_m / p + 1e-9)
        else:
            d, x = -1, p * math.ceil(z_m / p - 1e-9)
        # the crossing happened between the two scans: the middle of the last scan period
        self.t_c, self.x_c, self.direction = t_s - 0.5 * scan_s, x, d
        return d


def _surprise(est, i: int, x_c: float) -> float:
    """How far (in standard deviations of the estimator's predicted reading,
    ``sqrt(P00_prior + R)``) the boundary just crossed lies from where the estimator expected
    the ball on axis ``i``: a kick is a surprise, a drift the estimator follows is not."""
    kf = est.kx if i == 0 else est.ky
    # the filter runs on the rolling centre: its offset from the ball is pos - x
    off = kf.pos - est.state[2 * i]
    prior, (p00, _p01) = kf.x_prior[0] - off, kf.P_prior[0]
    return abs(x_c - prior) / math.sqrt(p00 + est.R)


class _Axis:
    """One axis' recovery state."""

    __slots__ = ("cross", "state", "t1", "x1", "d", "v", "accel", "profile", "t0")

    def __init__(self, pitch_m: float):
        self.cross = CrossingTracker(pitch_m)
        self.reset()

    def reset(self) -> None:
        self.cross.reset()
        self.state = _IDLE
        self.t1 = self.x1 = math.nan
        self.d = 0
        self.v = 0.0
        self.accel = 0.0
        self.profile = None
        self.t0 = 0.0


class KickRecovery:
    """Brace, kick and return (see the module doc), both axes.

    Parameters
    ----------
    pitch_m : float
        Grid pitch, m.
    scan_s : float
        Scan period, s.
    limits : planner.MoveLimits
        Per-axis limits of the return move.
    brace_accel_m_s2 : float
        Brake acceleration of a brace, m/s^2 (0: no brace, the kick is met at the second
        crossing; also 0 on a grid too fine for a kick to be confirmed, see the code).

    Attributes
    ----------
    kicks, braces, returns : int
        Kicks confirmed, braces started, return moves planned (totals).
    busy : bool
        :meth:`command` has something to do: an axis kicked or returning, or bracing with a
        brake (kept up to date by :meth:`observe`, :meth:`command` and :meth:`reset`, so the
        loop reads a plain attribute per tick; with no brace a bracing axis only waits for
        its second crossing, which :meth:`observe` sees).
    """

    def __init__(self, pitch_m: float, scan_s: float, limits: MoveLimits,
                 brace_accel_m_s2: float = BRACE_ACCEL_M_S2):
        self.pitch = float(pitch_m)
        self.scan_s = float(scan_s)
        self.limits = limits
        # on a grid finer than a kick crosses in MIN_SPAN_SCANS scans no kick is ever
        # confirmed (the estimator sees it by itself): nothing to brace for
        coarse = pitch_m >= KICK_SPEED_M_S * MIN_SPAN_SCANS * scan_s
        self.brace_accel = float(brace_accel_m_s2) if coarse else 0.0
        self.axes = (_Axis(pitch_m), _Axis(pitch_m))
        self._cx, self._cy = self.axes[0].cross, self.axes[1].cross
        # the first axis state command() acts on: the brace's, if there is a brace
        self._busy_from = _BRACE if self.brace_accel != 0.0 else _KICK
        self.busy = self._waiting = False
        self.kicks = self.braces = self.returns = 0
        self.t_moved = -math.inf
        self.t_last, self.gap = -math.inf, False
        self._gap_s = 1.5 * self.scan_s        # a longer wait between readings is a gap
        self.ref_x = self.ref_y = math.nan

    @classmethod
    def from_config(cls, cfg) -> "KickRecovery":
        """The recovery of the rig of ``cfg``: its grid, and the return move within
        :data:`RETURN_ACCEL_FRACTION` of its acceleration and followable jerk."""
        from .model import RigLimits

        rl = RigLimits.from_config(cfg)
        f = RETURN_ACCEL_FRACTION
        lim = MoveLimits(f * rl.accel_max_m_s2, f * rl.jerk_follow_m_s3)
        return cls(cfg.sensor.pitch_m, 1.0 / cfg.sensor.scan_rate_hz, lim,
                   cfg.controller.kick_brace_m_s2)

    def reset(self) -> None:
        """Forget both axes (ball lost, new ball, a new trajectory)."""
        for ax in self.axes:
            ax.reset()
        self.busy = self._waiting = False

    def _sync(self) -> None:
        """``busy`` and ``_waiting`` (an axis whose state moves on with time alone: bracing
        or kicked) from the axes' states, after they may have changed."""
        sx, sy = self.axes[0].state, self.axes[1].state
        b = self._busy_from
        self.busy = sx >= b or sy >= b
        self._waiting = sx == _BRACE or sx == _KICK or sy == _BRACE or sy == _KICK

    def reference(self, t_ref: float, x: float, y: float, moving: bool) -> None:
        """The reference at trajectory time ``t_ref`` (s) is at ``(x, y)`` (m), ``moving`` or
        at rest: when it moves or jumps, no brace until it has rested
        :data:`BRACE_AFTER_MOVE_S`."""
        if moving or x != self.ref_x or y != self.ref_y:
            self.t_moved, self.ref_x, self.ref_y = t_ref, x, y

    @property
    def active(self) -> bool:
        """Any axis bracing, kicked or returning."""
        return self.axes[0].state != _IDLE or self.axes[1].state != _IDLE

    # ------------------------------------------------------------------ per frame
    def observe(self, est, t_s: float, zx: float, zy: float) -> None:
        """An accepted reading ``(zx, zy)`` (m) scanned at sensor time ``t_s``; ``est`` is
        the estimator (its velocity is corrected on a kick)."""
        # readings missing just before: a crossing's time is not known to half a scan
        self.gap, self.t_last = t_s - self.t_last > self._gap_s, t_s
        if zx == self._cx.z and zy == self._cy.z and not self._waiting:
            return              # nothing crossed and nothing waits on time: most frames
        s = est.state
        self._axis(est, 0, t_s, zx, s[1])
        self._axis(est, 1, t_s, zy, s[3])
        self._sync()

    def _axis(self, est, i: int, t: float, z: float, v_est: float) -> None:
        ax = self.axes[i]
        c = ax.cross
        t_before = c.t_c
        d = c.observe(t, z, self.scan_s)
        st = ax.state
        if st == _BRACE and t - ax.t1 > BRACE_S:
            ax.state, ax.accel = _IDLE, 0.0             # no second crossing: a drift
            st = _IDLE
        elif st == _KICK and t - ax.t1 > KICK_S:
            ax.state = _IDLE                            # never turned: the loop's again
            st = _IDLE
        if d == 0 or st == _RETURN:
            return                  # (a returning ball's crossings are its move's feedback)
        if st == _BRACE:
            span = c.t_c - ax.t1
            # v = (x_c2 - x_c1) / (t_c2 - t_c1)
            v = (c.x_c - ax.x1) / span if span > 0.0 else 0.0
            if (d == ax.d and abs(v) >= KICK_SPEED_M_S and span >= MIN_SPAN_SCANS * self.scan_s
                    and _surprise(est, i, c.x_c) >= KICK_SURPRISE_SIGMA):
                # ... and where it is: past the boundary by v times the time since
                self._kick(est, i, v, crossing_speed_var(self.pitch, span, self.scan_s),
                           c.x_c + v * (t - c.t_c))
                ax.v = abs(v)
                ax.state, ax.accel, ax.t1 = _KICK, 0.0, c.t_c
            else:
                ax.state, ax.accel = _IDLE, 0.0         # crossed back: it was a drift
            return
        if st == _KICK:
            return                  # braking, then turning: the return starts in command()
        # from rest, and not a ball dithering on a boundary: brace
        quiet = not t_before - t_before == 0.0 or c.t_c - t_before > QUIET_S
        if quiet and abs(v_est) < REST_SPEED_M_S:
            ax.state, ax.t1, ax.x1, ax.d = _BRACE, c.t_c, c.x_c, d
            # (no brake when readings were missing just before: the crossing may be old)
            ax.accel = 0.0 if self.gap else -d * self.brace_accel
            self.braces += 1

    def _kick(self, est, i: int, v: float, var: float, x: float) -> None:
        """Correct axis ``i`` of ``est`` to a kicked ball at ``x`` (m) moving at ``v`` (m/s),
        speed variance ``var`` (m^2/s^2)."""
        kf = est.kx if i == 0 else est.ky
        s = est.state
        # the rolling centre moves with the ball: xi = x + r theta, xi' = x' + r theta'
        dx, dv = x - s[2 * i], v - s[2 * i + 1]
        # the position is the boundary's, known to the crossing time (uniform over a scan,
        # (v scan)^2 / 12) and to the sensor's noise beyond the grid (R - pitch^2 / 12)
        p00 = (v * self.scan_s) ** 2 / 12.0 + max(0.0, est.R - self.pitch * self.pitch / 12.0)
        kf.initialize(kf.pos + dx, kf.vel + dv, p00, max(var, kf.P11), 0.0)
        self.kicks += 1

    # ------------------------------------------------------------------ per tick
    def command(self, t_ref: float, lead_s: float, pred, ref, accel=None) -> tuple | None:
        """What to follow at ``t_ref`` instead of ``ref``, or None to follow ``ref``.

        Parameters
        ----------
        t_ref : float
            Trajectory time of the moment this tick's command takes effect, s.
        lead_s : float
            How much later the feedforward acceleration is read (the servo lag), s.
        pred : tuple of 4 floats
            ``(x, vx, y, vy)`` predicted for that moment, m and m/s.
        ref : tuple of 6 floats
            The reference ``(x, y, vx, vy, ax, ay)``: position and velocity at ``t_ref``,
            the feedforward acceleration at ``t_ref + lead_s``; at rest when the last four
            are 0.
        accel : tuple of 2 floats, optional
            ``(ax, ay)``, the ball acceleration the last command asked for, m/s^2: a return
            move starts from it (from 0 when omitted).

        Returns
        -------
        tuple of 8 floats or None
            ``(x, y, vx, vy, ax, ay, jx, jy)``: a brace adds its brake to ``ref``'s
            acceleration; a returning axis follows its move (the acceleration and jerk
            ``lead_s`` later, for the feedforward).
        """
        at_rest = ref[2] == 0.0 and ref[3] == 0.0 and ref[4] == 0.0 and ref[5] == 0.0
        out = [ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], 0.0, 0.0]
        changed = False
        for i, ax in enumerate(self.axes):
            st = ax.state
            if st == _IDLE:
                continue
            if st == _BRACE:
                # only a ball leaving its reference: a crossing farther than a pitch from
                # it, or one towards it, is the loop's own doing (a brace would hold the
                # ball back on that beam)
                off = ax.x1 - ref[i]
                if (ax.accel != 0.0 and ax.d * off > -BRACE_BEHIND * self.pitch
                        and abs(off) <= BRACE_REACH * self.pitch
                        and t_ref - self.t_moved >= BRACE_AFTER_MOVE_S):
                    out[4 + i] += ax.accel
                    changed = True
                continue
            if not at_rest:
                ax.state, ax.profile = _IDLE, None       # the reference moves: its loop's job
                continue
            if st == _KICK:
                x, v = pred[2 * i], pred[2 * i + 1]
                if v * ax.d > RETURN_SPEED_FRACTION * ax.v:
                    continue                     # still braking on the true speed
                # the ball has turned: the fastest way back to the resting reference
                # from the acceleration last commanded: the braking tilt is continued by
                # the move's feedforward, not dropped (a plate levelled at once throws
                # the ball back towards the target ahead of its move)
                a0 = 0.0 if accel is None else accel[i]
                ax.profile = plan_axis(x, v, a0, ref[i], self.limits)
                ax.t0, ax.state = t_ref, _RETURN
                self.returns += 1
            p = ax.profile
            tau = t_ref - ax.t0
            if tau >= p.duration_s or p.x1 != ref[i]:
                ax.state, ax.profile = _IDLE, None
                continue
            px, pv, _pa = p.at(tau)
            if (px - pred[2 * i]) * pv > RETURN_LAG_M * abs(pv):
                # the ball lags its return (a rig slower than its config): the linear loop
                # alone brings it back, rather than a reference running away from it
                ax.state, ax.profile = _IDLE, None
                continue
            pa = p.at(tau + lead_s)[2]
            out[i], out[2 + i], out[4 + i], out[6 + i] = px, pv, pa, p.jerk_at(tau + lead_s)
            changed = True
        self._sync()
        return tuple(out) if changed else None



#: A planned move is re-planned when the ball lags it by more than this along its motion,
#: m: above what a planned move leaves on a rig its config describes (about 4 mm at most).
REPLAN_LAG_M = 0.005
#: Each re-plan scales the acceleration and jerk limits by this...
REPLAN_SHRINK = 0.3
#: On a re-planned move the velocity feedback acts on at most this error, m/s.
REPLAN_VELOCITY_ERROR_M_S = 0.05
#: ... down to this scale at most (a move re-planned that slow is followed as it is).
REPLAN_FLOOR = 0.1
#: A move is re-planned already at this lag, m, when the feedback also asks for more than
#: :data:`REPLAN_FEEDBACK_M_S2`: on a rig with much more dead time than its config says the
#: feedback saturates the servo early in the move, and by the time the lag reaches
#: :data:`REPLAN_LAG_M` the tilt already sent throws the ball past the move's end.
REPLAN_EARLY_LAG_M = 0.0025
#: ... the feedback's demand ``|p + d|`` of either axis, m/s^2: above what a planned move
#: asks of it on a rig its config describes (about two thirds of this at most).
REPLAN_FEEDBACK_M_S2 = 0.6


class Replanner:
    r"""Re-plans a move the ball does not follow, from where the ball is, slower.

    A rig with more dead time or lag than its config says follows a planned move late; the
    feedback then chases a reference that runs away, saturates, and throws the ball past the
    target (off the plate for a long move).  When the ball's lag behind the reference along
    the reference's velocity,

        e = (r - x) . v_r / |v_r|,

    exceeds :data:`REPLAN_LAG_M` (or :data:`REPLAN_EARLY_LAG_M` while the feedback asks for
    more than :data:`REPLAN_FEEDBACK_M_S2`, on the move as planned), the rest of the move is
    planned afresh from rest at the predicted position ``x`` to the move's end, per axis
    (:func:`~.planner.plan_axis`), within the limits times :data:`REPLAN_SHRINK` (again on
    each re-plan), and followed until it ends.  A rig that follows its moves never triggers
    it.

    Why from rest: on such a rig the estimated velocity is wrong by about the acceleration
    the estimator thinks has acted times the unmodelled delay, and the tilt already sent
    still speeds the ball up.  A re-plan that starts at that velocity keeps the ball fast; one
    that starts at rest makes the (clipped) velocity feedback brake the ball first, so it
    reaches the end slowly instead of past the plate's edge.

    Parameters
    ----------
    limits : planner.MoveLimits
        The limits the moves were planned with.

    Attributes
    ----------
    replans : int
    scale : float
        The limits' scale of the move being followed (1 when none).
    """

    __slots__ = ("limits", "profiles", "t0", "scale", "replans", "end")

    def __init__(self, limits: MoveLimits):
        self.limits = limits
        self.replans = 0
        self.reset()

    def reset(self) -> None:
        self.profiles = None
        self.t0 = 0.0
        self.scale = 1.0
        self.end = None

    def reference(self, t_ref: float, x: float, y: float, moving: bool) -> None:
        """The reference at trajectory time ``t_ref`` (s) is at ``(x, y)`` (m), ``moving`` or
        at rest: when it moves or jumps, no brace until it has rested
        :data:`BRACE_AFTER_MOVE_S`."""
        if moving or x != self.ref_x or y != self.ref_y:
            self.t_moved, self.ref_x, self.ref_y = t_ref, x, y

    @property
    def active(self) -> bool:
        return self.profiles is not None

    def command(self, t_ref: float, lead_s: float, pred, ref, end,
                feedback=(0.0, 0.0)) -> tuple | None:
        """What to follow at ``t_ref`` instead of ``ref`` (as :meth:`KickRecovery.command`)
        for a move ending at rest at ``end = (x1, y1)`` (m), or None to follow ``ref``;
        ``feedback`` is the controller's last ``(p + d)`` per axis, m/s^2."""
        prof = self.profiles
        if prof is not None:
            tau = t_ref - self.t0
            if tau >= max(prof[0].duration_s, prof[1].duration_s) or end != self.end:
                self.reset()
                return None
            out = self._sample(prof, tau, lead_s)
        else:
            out = ref
        vx, vy = out[2], out[3]
        speed = math.hypot(vx, vy)
        if speed > 0.0:
            # e = (r - x) . v_r / |v_r|
            e = ((out[0] - pred[0]) * vx + (out[1] - pred[2]) * vy) / speed
            if (e > REPLAN_LAG_M or (e > REPLAN_EARLY_LAG_M and prof is None and max(
                    abs(feedback[0]), abs(feedback[1])) > REPLAN_FEEDBACK_M_S2)) \
                    and self.scale > REPLAN_FLOOR:
                self.scale *= REPLAN_SHRINK
                lim = self.limits.scaled(self.scale)
                # from rest at the ball (see the class doc)
                prof = (plan_axis(pred[0], 0.0, 0.0, end[0], lim),
                        plan_axis(pred[2], 0.0, 0.0, end[1], lim))
                self.profiles, self.t0, self.end = prof, t_ref, end
                self.replans += 1
                out = self._sample(prof, 0.0, lead_s)
        if self.profiles is None:
            return None
        # on a rig that does not follow, the estimated velocity is the least trustworthy
        # part: the velocity feedback acts on at most REPLAN_VELOCITY_ERROR_M_S of error
        vm = REPLAN_VELOCITY_ERROR_M_S
        return (out[0], out[1], pred[1] + max(-vm, min(vm, out[2] - pred[1])),
                pred[3] + max(-vm, min(vm, out[3] - pred[3])), out[4], out[5], out[6], out[7])

    @staticmethod
    def _sample(prof, tau: float, lead_s: float) -> tuple:
        px, py = prof
        x, vx, _ax = px.at(tau)
        y, vy, _ay = py.at(tau)
        t = tau + lead_s
        return (x, y, vx, vy, px.at(t)[2], py.at(t)[2], px.jerk_at(t), py.jerk_at(t))
