r"""The estimator's online learners: what it learns about its sensor and its rig as it runs.

* :class:`~.noise.LatticeNoise`: noise on the readings beyond the declared one; a new
  figure retunes the measurement variance ``R`` and the cell model's cell
  (:meth:`OnlineLearners.retune`);
* :class:`~.bias.AccelBias`: a slow acceleration the process model misses;
* :class:`~.delay.DeadTimeObserver`: the dead time beyond the believed one (it moves the
  estimator's actuator delay).

Which of them run is decided here, once, from the config: the per-tick entry of a learner
that is off is None, so the estimator's frame path neither calls it nor checks a flag.

Units: SI (m, m^2, s).
"""

from __future__ import annotations

import math

from .bias import AccelBias
from .delay import DeadTimeObserver
from .kalman import measurement_variance
from .noise import LatticeNoise, cell_for_noise

__all__ = ["OnlineLearners"]


class OnlineLearners:
    """The noise, bias and dead-time learners of one estimator, and what a new noise figure
    retunes.

    Parameters
    ----------
    noise : LatticeNoise
    bias : AccelBias
    delay : DeadTimeObserver or None
        None: the dead time is not learnt.
    pitch_m : float
        Grid pitch, m (the quantisation part of ``R``).

    Attributes
    ----------
    noise, bias, delay
        The learners.
    observe : callable or None
        ``noise.observe(zx, zy) -> bool`` (True: call :meth:`retune`), None when the noise
        learner is off.
    bias_on : AccelBias or None
        ``bias`` when it learns (its ``x``, ``y`` join the process model), else None.
    """

    __slots__ = ("noise", "bias", "delay", "pitch_m", "observe", "bias_on")

    def __init__(self, noise: LatticeNoise, bias: AccelBias, delay: DeadTimeObserver | None,
                 pitch_m: float):
        self.noise, self.bias, self.delay = noise, bias, delay
        self.pitch_m = float(pitch_m)
        # the per-tick entries, bound once (None: off, nothing runs per tick)
        self.observe = noise.observe if noise.enabled else None
        self.bias_on = bias if bias.enabled else None

    @classmethod
    def from_config(cls, cfg, alpha: float, actuator_delay_s: float, R: float
                    ) -> "OnlineLearners":
        """The learners the config switches on (``estimator.noise_window_s``,
        ``estimator.bias_time_constant_s``, ``estimator.dead_time_adapt``), for a model of
        gain ``alpha`` (m/s^2 per rad), the believed ``actuator_delay_s`` (s) and the
        measurement variance ``R`` (m^2)."""
        return cls(LatticeNoise.from_config(cfg), AccelBias.from_config(cfg),
                   DeadTimeObserver.from_config(cfg, alpha, actuator_delay_s, R),
                   cfg.sensor.pitch_m)

    def delay_updated(self, kx, ky, yx: float, yy: float, used: tuple, calm: bool) -> float:
        """The dead-time learner (not None) takes in an update of ``kx``, ``ky``: the
        innovations ``yx``, ``yy`` (m), the per-axis ``(z, R)`` or None the strategy ``used``,
        ``calm`` (a tracked ball, no manoeuvre: it may learn).  Returns the dead time it
        applies beyond the believed one (s)."""
        mx, my = used
        dl = self.delay
        dl.updated(kx, ky, yx, yy, mx is not None, my is not None, calm)
        return dl.applied

    def retune(self, kx, ky, measurement) -> float:
        """Use the noise learner's :attr:`~.noise.LatticeNoise.std_m` (m) as the noise beyond
        quantisation from now on: the variance ``R`` (m^2, returned: the estimator's gate and
        starts use it) set on the filters ``kx``, ``ky`` and the dead-time learner, and the
        cell ``measurement`` model's cell for the noise ``s`` beyond the declared
        (:func:`~.noise.cell_for_noise`)."""
        pitch, std_m = self.pitch_m, self.noise.std_m
        R = measurement_variance(pitch, std_m)
        kx.R = ky.R = R
        if self.delay is not None:
            self.delay.var = R
        d = self.noise.declared
        half, soft_var = cell_for_noise(pitch, d, math.sqrt(max(std_m * std_m - d * d, 0.0)))
        measurement.retune(R, half, soft_var)
        return R
