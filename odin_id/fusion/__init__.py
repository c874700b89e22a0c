"""Fusion: the video track, depth and IMU logs of a run smoothed into states with standard deviations.

The standard call::

    from odin_id.fusion import fuse
    res = fuse(track_df, depth_df, imu_df)        # DataFrames in the run-folder columns
    res.state                                      # DataFrame on a uniform time base (STATE_COLUMNS)

Modules: ``estimator`` (:func:`fuse`, :class:`FusionNoise`, :class:`FusionResult`, the state.csv
columns), ``smoother`` (the Kalman filter + RTS smoother and its white-jerk transition), ``noise``
(maximum-likelihood estimation of the noise levels). The measurement channels are
:mod:`odin_id.measurements`; the run-folder stage is :func:`odin_id.stages.fuse.fuse_run`.

Each public name is imported from its module on first use (importing the package loads nothing heavy).
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "FusionNoise": "estimator",
    "FusionResult": "estimator",
    "STATE_COLUMNS": "estimator",
    "POSE_COLUMNS": "estimator",
    "VELOCITY_COLUMNS": "estimator",
    "ACCELERATION_COLUMNS": "estimator",
    "EARTH_RATE_COLUMNS": "estimator",
    "fuse": "estimator",
    "noise_from_config": "estimator",
    "smooth_axes": "smoother",
    "transition": "smoother",
    "NoiseEstimate": "noise",
    "estimate_noise": "noise",
    "profile_loglik": "noise",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
