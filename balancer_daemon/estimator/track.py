r"""The track policy: which frames the filter may use, when to restart on the ball, when it is
lost.

* Gating: a frame whose joint Mahalanobis distance ``sqrt(y_x^2/S_x + y_y^2/S_y)`` exceeds
  ``gate_sigma``, or a reading outside the plate, is rejected (both axes, counted in
  :attr:`TrackPolicy.outliers`).
* Re-acquisition: if :data:`REACQUIRE_FRAMES` consecutive rejected frames agree with each
  other (one plausible constant-velocity line: a ball really moving there, e.g. after a
  kick or a hand moving it), the filter restarts on them instead of ignoring the ball.
* Ball loss: while tracking, a frame saying ``ball_present = False`` (the grid sees no ball:
  lifted or fallen off) at once; frames carrying a NaN, or frames stopping, for
  ``lost_after_missing`` frames in a row; or ``lost_after_rejected`` rejected frames in a
  row.
* Acquisition: :data:`ACQUIRE_FRAMES` accepted frames in a row since the filter started.
"""

from __future__ import annotations

import enum

__all__ = ["TrackPolicy", "FrameStatus", "ACQUIRE_FRAMES", "REACQUIRE_FRAMES",
           "MAX_BALL_SPEED_M_S"]

#: Accepted frames in a row (since the filter started) before the ball counts as acquired
#: (the supervisor then enters BALANCING).
ACQUIRE_FRAMES = 5
#: Rejected frames in a row that, if they agree with one another, re-initialise the filter.
REACQUIRE_FRAMES = 3
#: Fastest plausible ball, m/s: re-acquisition candidates moving faster are noise.
MAX_BALL_SPEED_M_S = 2.0


class FrameStatus(enum.Enum):
    """What :meth:`~.ball.BallEstimator.process` did with a frame (the value names it in
    telemetry and logs)."""

    NONE = "none"                  # no frame this tick
    MISSING = "missing"            # ball absent or NaN position
    LATE = "late"                  # older than (or as old as) the last frame
    INITIALIZED = "initialized"    # filter (re)started on this frame
    ACCEPTED = "accepted"          # predict + update
    REJECTED = "rejected"          # predict only, gated out
    REACQUIRED = "reacquired"      # gated out repeatedly but consistently: restarted on it


class TrackPolicy:
    """Gating, re-acquisition and ball loss, with their counters.

    Parameters
    ----------
    gate_sigma : float
        Outlier gate on the joint Mahalanobis distance.
    position_limit_m : float
        A reading beyond this (either axis, m) cannot be the ball.
    pitch_m : float
        Grid pitch, m (tolerance of the re-acquisition line: two pitches).
    lost_after_missing, lost_after_rejected : int
        Runs of missing / rejected frames that mean the ball is lost.
    scan_period_s : float
        Sensor scan period, s (silence longer than ``lost_after_missing`` scans is loss).

    Attributes
    ----------
    outliers, missing, late, reacquisitions, accepted : int
        Totals since construction (gated-out frames; frames missing from the sensor
        timeline or unusable; out-of-order frames; restarts on consistent outliers; updates).
    consecutive_missing, consecutive_rejected, consistent_frames : int
        Current runs (``consistent_frames``: accepted in a row since the last start, reject
        or missing frame).
    lost : bool
        Ball lost; stays set until :meth:`reset` or a restart.
    lost_reason : str
    """

    def __init__(self, gate_sigma: float, position_limit_m: float, pitch_m: float,
                 lost_after_missing: int, lost_after_rejected: int, scan_period_s: float):
        self.gate_sigma = float(gate_sigma)
        self.position_limit_m = float(position_limit_m)
        self.pitch_m = float(pitch_m)
        self.lost_after_missing = int(lost_after_missing)
        self.lost_after_rejected = int(lost_after_rejected)
        self.scan_period_s = float(scan_period_s)
        self.outliers = 0
        self.missing = 0
        self.late = 0
        self.reacquisitions = 0
        self.accepted = 0
        self.reset()

    def reset(self, reason: str = "") -> None:
        """Forget the ball's runs (not the totals)."""
        self.lost = False
        self.lost_reason = reason
        self.consecutive_missing = 0
        self.consecutive_rejected = 0
        self.consistent_frames = 0
        self._rejected: list = []
        self._host_valid: float | None = None

    def started(self, now: float) -> None:
        """The filter (re)started on a frame received at host time ``now``."""
        self.lost = False
        self.lost_reason = ""
        self.consecutive_missing = 0
        self.consecutive_rejected = 0
        self.consistent_frames = 1
        self._rejected = []
        self._host_valid = now

    @classmethod
    def from_config(cls, cfg) -> "TrackPolicy":
        """From ``estimator`` (gate, loss runs), ``sensor`` (pitch, scan rate) and the plate
        size ``rig.L``."""
        est, sen = cfg.estimator, cfg.sensor
        # a reading this far outside the plate cannot be the ball: an outlier whatever P says
        return cls(est.gate_sigma, 0.5 * cfg.rig.L + 2.0 * sen.pitch_m, sen.pitch_m,
                   est.lost_after_missing, est.lost_after_rejected, 1.0 / sen.scan_rate_hz)

    # ------------------------------------------------------------------ gate
    def within_plate(self, zx: float, zy: float) -> bool:
        """Could a reading (m) be the ball at all?"""
        lim = self.position_limit_m
        return -lim <= zx <= lim and -lim <= zy <= lim

    def gated_out(self, now: float, d2: float, zx: float, zy: float) -> bool:
        """A usable ball frame arrived at host time ``now``: reject its reading (m), of squared
        joint Mahalanobis distance ``d2``?"""
        self._host_valid = now
        self.consecutive_missing = 0
        g, lim = self.gate_sigma, self.position_limit_m
        return d2 > g * g or not (-lim <= zx <= lim and -lim <= zy <= lim) or not d2 >= 0.0

    def admit(self, now: float, d2: float, zx: float, zy: float) -> bool:
        """:meth:`gated_out` and, for a reading that passes, :meth:`accept`, in one call (the
        per-tick path): True when the frame may update the filter, already counted as
        accepted (:meth:`retract` takes that back if the update then fails)."""
        self._host_valid = now
        self.consecutive_missing = 0
        g, lim = self.gate_sigma, self.position_limit_m
        if d2 > g * g or not (-lim <= zx <= lim and -lim <= zy <= lim) or not d2 >= 0.0:
            return False
        # accept(), inlined
        self.accepted += 1
        self.consecutive_rejected = 0
        self.consistent_frames += 1
        if self._rejected:
            self._rejected.clear()
        return True

    # ------------------------------------------------------------------ outcomes
    def accept(self) -> None:
        """The frame updated the filter."""
        self.accepted += 1
        self.consecutive_rejected = 0
        self.consistent_frames += 1
        if self._rejected:
            self._rejected.clear()

    def retract(self) -> None:
        """The frame :meth:`admit` accepted did not update the filter after all (a
        numerically broken update: the filter restarts, :meth:`started`)."""
        self.accepted -= 1

    def gap(self, frames: int) -> None:
        """``frames`` scans are missing from the sensor timeline."""
        self.missing += frames
        self.consecutive_missing += frames

    def late_frame(self) -> None:
        """A frame not newer than the last one: dropped."""
        self.late += 1
        self.missing += 1

    def missing_frame(self, why: str, tracking: bool, absent: bool = False) -> None:
        """A frame without a usable ball (``why`` says how); ``tracking``: the filter runs;
        ``absent``: the sensor reported no ball at all, which while tracking is a loss at
        once (a ball lifted or fallen off is not coming back by itself; a NaN or a gap in
        the timeline is counted up to ``lost_after_missing``)."""
        self.missing += 1
        self.consecutive_missing += 1
        self.consistent_frames = 0
        if tracking and absent:
            self._lose(why)
        elif tracking and self.consecutive_missing >= self.lost_after_missing:
            self._lose(f"{why}: {self.consecutive_missing} frames in a row")

    def silence(self, now: float, tracking: bool) -> None:
        """No frame this tick: the ball is lost when frames stopped for too long."""
        if tracking and not self.lost and self._host_valid is not None:
            silent = now - self._host_valid
            if silent > (self.lost_after_missing + 0.5) * self.scan_period_s:
                self._lose(f"no ball frame for {silent * 1e3:.0f} ms")

    def reject(self, t: float, zx: float, zy: float) -> tuple[float, float, float] | None:
        """A gated-out reading at sensor time ``t`` (s, m).  Returns ``(vx, vy, span_s)`` to
        restart the filter on it when the last rejected readings agree, else None."""
        self.outliers += 1
        self.consecutive_rejected += 1
        self.consistent_frames = 0
        if self.within_plate(zx, zy):
            rej = self._rejected
            rej.append((t, zx, zy))
            if len(rej) > REACQUIRE_FRAMES:
                del rej[0]
            if len(rej) == REACQUIRE_FRAMES and self._consistent(rej):
                (t0, x0, y0), (t2, x2, y2) = rej[0], rej[-1]
                span = t2 - t0
                self.reacquisitions += 1
                return (x2 - x0) / span, (y2 - y0) / span, span
        if self.consecutive_rejected >= self.lost_after_rejected:
            self._lose(f"{self.consecutive_rejected} outlier frames in a row")
        return None

    def _consistent(self, rej: list) -> bool:
        """Do the rejected frames lie on one plausible constant-velocity line?"""
        (t0, x0, y0), (t2, x2, y2) = rej[0], rej[-1]
        span = t2 - t0
        if not span > 0.0:
            return False
        vx, vy = (x2 - x0) / span, (y2 - y0) / span
        if vx * vx + vy * vy > MAX_BALL_SPEED_M_S ** 2:
            return False
        tol = 2.0 * self.pitch_m
        for t, x, y in rej[1:-1]:
            if abs(x - (x0 + vx * (t - t0))) > tol or abs(y - (y0 + vy * (t - t0))) > tol:
                return False
        return True

    def _lose(self, reason: str) -> None:
        if not self.lost:
            self.lost = True
            self.lost_reason = reason
