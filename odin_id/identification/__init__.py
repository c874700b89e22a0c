"""Identification: refit drag, centre of buoyancy and thruster maps from fused pool runs, with error bars.

The standard call::

    from odin_id.identification import FitRun, identify
    data = [FitRun.from_frames(state, thrusters, track, depth, imu, fusion_summary, name="run1")]
    res = identify(data, params)               # params: the starting VehicleParams (Table 2)
    res.params, res.table                      # refit VehicleParams; value, se, ci95, crlb per parameter

Modules: ``data`` (:class:`FitRun`), ``layout`` (the unknowns, :data:`PARAM_GROUPS`, the control
basis), ``equation_error`` (stage 1), ``shooting`` (the multiple-shooting machinery of stage 2),
``fit`` (:func:`identify`, the output-error fit, covariance and Cramer-Rao bound, :class:`FitResult`),
``holdout`` (:func:`predict_windows`), ``excitation`` (the seeded excitation that the synthetic
runs play; imported from its module, ``odin_id.identification.excitation``, so that the package does
not load scipy.spatial for every ``odin`` command). The run-folder stage is
:func:`odin_id.stages.fit.fit_runs`.
"""

from odin_id.identification.data import FitRun
from odin_id.identification.equation_error import equation_error_fit
from odin_id.identification.fit import DEFAULT_WINDOW_S, FitResult, identify, output_error_fit
from odin_id.identification.holdout import HOLDOUT_HORIZON_S, HOLDOUT_OBSERVE_S, predict_windows
from odin_id.identification.layout import PARAM_GROUPS, control_basis, parameter_layout

__all__ = [
    "PARAM_GROUPS",
    "FitRun",
    "FitResult",
    "identify",
    "parameter_layout",
    "control_basis",
    "equation_error_fit",
    "output_error_fit",
    "predict_windows",
    "DEFAULT_WINDOW_S",
    "HOLDOUT_HORIZON_S",
    "HOLDOUT_OBSERVE_S",
]
