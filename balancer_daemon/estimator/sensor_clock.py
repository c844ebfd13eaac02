r"""The sensor's clock: unwrapped frame timestamps and the host/firmware offset.

* ``dt`` comes from the sensor's own timestamps (``Ball.sensor_time_us``, a wrapping u32 of
  microseconds), never from when the host happened to read the frame.  Frames older than
  (or as old as) the last one are late.
* The host and the firmware clocks are related by an offset tracked from arrival times: a
  frame cannot arrive earlier than ``latency`` after its scan, so the largest
  ``sensor_time + latency - now`` seen is the best offset; it decays by
  :data:`CLOCK_DRIFT_PPM` to follow crystal drift.  An arrival much earlier than the offset
  allows (:data:`CLOCK_RESYNC_S`) is a clock step: the offset restarts from it.
* :meth:`SensorClock.receive` also reads the frame's fields (a frame that cannot be read as
  numbers is refused, never raised on): one call per frame on the per-tick path.

Units: s (µs for the raw u32).
"""

from __future__ import annotations

__all__ = ["SensorClock", "CLOCK_DRIFT_PPM", "CLOCK_RESYNC_S"]

#: The offset estimate decays at this rate (ppm) so it can follow a clock drifting slower.
CLOCK_DRIFT_PPM = 200.0
#: An arrival this much earlier than the offset allows means a clock step: re-synchronise.
CLOCK_RESYNC_S = 0.05

# the drift as a rate, s/s (the product computed once: the same float as written inline)
_DRIFT_S_PER_S = CLOCK_DRIFT_PPM * 1e-6


class SensorClock:
    """Sensor time of each frame (s since the first frame) and ``sensor - host`` offset.

    Parameters
    ----------
    latency_s : float
        Least time between a scan and the host receiving its frame, s.

    Attributes
    ----------
    offset_s : float or None
        Estimated ``sensor_time - host_time`` (s), None before the first frame.
    t_s : float
        Sensor time of the newest frame, s (0 for the first).
    prev_t_s : float
        Sensor time of the frame before it (set by :meth:`receive`).
    restarted : bool
        The last :meth:`receive` restarted the offset (first frame or a clock step).
    first : bool
        That restart was the first frame since :meth:`reset` (there was no offset yet).
    """

    __slots__ = ("latency_s", "offset_s", "_offset_host_t", "_raw_us", "_t_us", "t_s",
                 "prev_t_s", "restarted", "first")

    def __init__(self, latency_s: float):
        self.latency_s = float(latency_s)
        self.reset()

    def reset(self) -> None:
        """Forget the timeline and the offset (link down, firmware reset)."""
        self.offset_s: float | None = None
        self._offset_host_t = 0.0
        self._raw_us: int | None = None       # last frame's raw u32 timestamp
        self._t_us = 0                        # unwrapped sensor time of that frame, us
        self.t_s = 0.0
        self.prev_t_s = 0.0
        self.restarted = False
        self.first = False

    def receive(self, now: float, frame) -> tuple[float | None, float, float, bool] | None:
        """A BALL frame received at host time ``now``: read it and advance the timeline.

        Returns ``(t_s, x_m, y_m, ball_present)`` with ``t_s`` the frame's sensor time (s),
        or None in place of ``t_s`` when the frame is not newer than the last one (late: out
        of order or a duplicate; nothing changes).  None when a field cannot be read as a
        number (a duck-typed frame from a test or another link): the estimator counts that
        as an unreadable frame and never raises.  After a newer frame :attr:`prev_t_s` is
        the previous frame's sensor time and :attr:`restarted` tells whether the offset
        restarted (first frame or a clock step: anything planned on the old mapping is
        void).  Reading and timeline in one method, not two: this is the per-tick path.
        """
        # ---- read the fields (the link's Ball has them as int/float/bool already)
        try:
            raw_us = frame.sensor_time_us
            if raw_us.__class__ is not int:
                raw_us = int(raw_us)
            zx, zy = frame.x_m, frame.y_m
            if zx.__class__ is not float:
                zx = float(zx)
            if zy.__class__ is not float:
                zy = float(zy)
            present = frame.ball_present is True or bool(frame.ball_present)
        except (TypeError, ValueError, AttributeError, OverflowError):
            return None
        raw_us &= 0xFFFF_FFFF
        # ---- unwrap the u32 timestamp
        t_prev = self.t_s
        if self._raw_us is None:
            self._raw_us = raw_us
            self._t_us = 0
            t = 0.0
        else:
            delta = (raw_us - self._raw_us) & 0xFFFF_FFFF
            if delta >= 0x8000_0000:
                delta -= 0x1_0000_0000          # an older timestamp (wrap-aware)
            if delta <= 0:
                return None, zx, zy, present
            self._raw_us = raw_us
            self._t_us += delta
            t = self._t_us * 1e-6
        self.t_s = t
        self.prev_t_s = t_prev
        # ---- refine the offset
        self.restarted = False
        if not now - now == 0.0:      # not finite
            return t, zx, zy, present
        # a frame arrives no earlier than `latency` after its scan: this is a lower bound
        sample = t + self.latency_s - now
        off = self.offset_s
        if off is None or sample < off - CLOCK_RESYNC_S:
            self.offset_s = sample
            self.restarted = True
            self.first = off is None
        else:
            since = now - self._offset_host_t
            decayed = off - _DRIFT_S_PER_S * (since if since > 0.0 else 0.0)
            self.offset_s = sample if sample > decayed else decayed
        self._offset_host_t = now
        return t, zx, zy, present
