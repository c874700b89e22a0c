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
runs play; imported from its module, ``odin_id.identification.excitation``). The run-folder stage is
:func:`odin_id.stages.fit.fit_runs`.

Each public name is imported from its module on first use (importing the package loads nothing heavy).
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "PARAM_GROUPS": "layout",
    "FitRun": "data",
    "FitResult": "fit",
    "identify": "fit",
    "parameter_layout": "layout",
    "control_basis": "layout",
    "equation_error_fit": "equation_error",
    "output_error_fit": "fit",
    "predict_windows": "holdout",
    "DEFAULT_WINDOW_S": "fit",
    "HOLDOUT_HORIZON_S": "holdout",
    "HOLDOUT_OBSERVE_S": "holdout",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
