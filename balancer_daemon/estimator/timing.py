r"""The loop's timing, from the config: the one place it is derived.

The estimator (:class:`~.ball.BallEstimator`) and the gain design (:mod:`~balancer_daemon.design`)
both start from this.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model import estimator_dead_time_s, per_axis

__all__ = ["EstimatorTiming"]


@dataclass(frozen=True)
class EstimatorTiming:
    """Sensor and actuator timing, s.

    Attributes
    ----------
    scan_period_s : float
        ``1 / sensor.scan_rate_hz``.
    latency_s : float
        Sensor latency ``latency_scans / scan_rate_hz``.
    dead_time_s : float
        Scan to servo motion: :func:`~balancer_daemon.model.estimator_dead_time_s`, i.e.
        ``estimator.dead_time_s`` if set, else sensor latency + mean PWM wait +
        ``servo.dead_time_s``.
    actuator_delay_s : float
        When a command takes effect after it is issued, as the estimator models it:
        ``max(0, dead_time_s - latency_s)``.
    servo_tau_s : float
        ``servo.time_constant_s``, the modelled servo lag (the mean of ``[x, y]``).
    """

    scan_period_s: float
    latency_s: float
    dead_time_s: float
    actuator_delay_s: float
    servo_tau_s: float

    @classmethod
    def from_config(cls, cfg) -> "EstimatorTiming":
        scan = 1.0 / cfg.sensor.scan_rate_hz
        latency = cfg.sensor.latency_scans * scan
        dead = estimator_dead_time_s(cfg)
        return cls(scan_period_s=scan, latency_s=latency, dead_time_s=dead,
                   actuator_delay_s=max(0.0, dead - latency),
                   servo_tau_s=sum(per_axis(cfg.servo.time_constant_s)) / 2.0)
