r"""Ball state estimation, as a chain of small parts (see :mod:`.ball` for the model).

=====================  ==================================================================
module                 concern
=====================  ==================================================================
:mod:`.ball`           :class:`BallEstimator`, the composition of the parts below
:mod:`.sensor_clock`   frame timestamps (u32 unwrap) and the host/firmware offset
:mod:`.servo_model`    the servo angle in effect from the commands sent (delay, lag)
:mod:`.process_model`  the rolling centre's acceleration over a step; the rolling offsets
:mod:`.kalman`         :class:`AxisKalman`, the per-axis filter (filterpy's algebra)
:mod:`.filters`        :class:`FilterPair`, both axes' filters in step; the replay trace
:mod:`.measurement`    measurement update strategies by name (``cell``, ``gaussian``)
:mod:`.track`          gating, re-acquisition, ball loss; :class:`FrameStatus`
:mod:`.predictor`      the dead-time predictor (state when a command takes effect)
:mod:`.timing`         the loop timing derived from the config
:mod:`.plate_rate`     the turning plate's fling on the ball, in the process model
:mod:`.maneuver`       optional covariance widening when the model missed a kick
:mod:`.bias`           a slow acceleration bias the model misses (plate off level)
:mod:`.delay`          the dead time the config does not know, learnt online
:mod:`.learners`       which of noise, bias and delay learn; what a noise figure retunes
=====================  ==================================================================
"""

from ..model import friction_phi_2d
from .ball import INITIAL_VELOCITY_STD_M_S, MAX_GAP_S, ROLLING_GEOMETRY, BallEstimator
from .kalman import AxisKalman, measurement_variance
from .measurement import (MEASUREMENT_MODEL, MEASUREMENT_MODELS, MeasurementModel,
                          make_measurement_model, truncated_normal_moments)
from .predictor import DeadTimePredictor
from .process_model import ProcessModel
from .sensor_clock import CLOCK_DRIFT_PPM, CLOCK_RESYNC_S, SensorClock
from .servo_model import ServoCommandModel
from .timing import EstimatorTiming
from .track import ACQUIRE_FRAMES, REACQUIRE_FRAMES, FrameStatus, TrackPolicy

__all__ = ["AxisKalman", "BallEstimator", "FrameStatus", "ACQUIRE_FRAMES", "REACQUIRE_FRAMES",
           "MEASUREMENT_MODEL", "MEASUREMENT_MODELS", "MeasurementModel",
           "make_measurement_model", "truncated_normal_moments", "friction_phi_2d",
           "ROLLING_GEOMETRY", "MAX_GAP_S", "INITIAL_VELOCITY_STD_M_S", "CLOCK_DRIFT_PPM",
           "CLOCK_RESYNC_S", "measurement_variance", "SensorClock", "ServoCommandModel",
           "DeadTimePredictor", "EstimatorTiming", "TrackPolicy", "ProcessModel"]
