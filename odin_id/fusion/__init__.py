"""Fusion: the video track, depth and IMU logs of a run smoothed into states with standard deviations.

The standard call::

    from odin_id.fusion import fuse
    res = fuse(track_df, depth_df, imu_df)        # DataFrames in the run-folder columns
    res.state                                      # DataFrame on a uniform time base (STATE_COLUMNS)

Modules: ``estimator`` (:func:`fuse`, :class:`FusionNoise`, :class:`FusionResult`, the state.csv
columns), ``smoother`` (the Kalman filter + RTS smoother and its white-jerk transition), ``noise``
(maximum-likelihood estimation of the noise levels). The measurement channels are
:mod:`odin_id.measurements`; the run-folder stage is :func:`odin_id.stages.fuse.fuse_run`.
"""

from odin_id.fusion.estimator import (
    ACCELERATION_COLUMNS,
    EARTH_RATE_COLUMNS,
    POSE_COLUMNS,
    STATE_COLUMNS,
    VELOCITY_COLUMNS,
    FusionNoise,
    FusionResult,
    fuse,
    noise_from_config,
)
from odin_id.fusion.noise import NoiseEstimate, estimate_noise, profile_loglik
from odin_id.fusion.smoother import smooth_axes, transition

__all__ = [
    "FusionNoise",
    "FusionResult",
    "STATE_COLUMNS",
    "POSE_COLUMNS",
    "VELOCITY_COLUMNS",
    "ACCELERATION_COLUMNS",
    "EARTH_RATE_COLUMNS",
    "fuse",
    "noise_from_config",
    "smooth_axes",
    "transition",
    "NoiseEstimate",
    "estimate_noise",
    "profile_loglik",
]
