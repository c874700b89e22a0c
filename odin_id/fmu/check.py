"""Check an exported FMU: fmpy's validator, then fmpy simulations against the native simulator.

The standard call::

    res = check_fmu("odin.fmu")                 # validate + ME (CVode) and CS (10 ms) over 30 s
    res.success, res.problems, res.max_abs_diff["me"]     # per-state max |FMU - native|, shape (12,)

Both sides get the same input signal: a piecewise-constant (zero-order-hold) sequence, given to
fmpy as a table with repeated time stamps at the switches (fmpy's ``Input`` treats them as
discontinuities, so the values between are constant and Model Exchange restarts CVode there),
and to ``odin_id.simulation.simulate`` through ``thruster_voltage_control`` or ``sampled_control``.
The native reference is DOP853 at rtol 1e-10, atol 1e-12, with the parameters stored in the FMU
(``resources/params.toml``) or the ones given.
"""

from __future__ import annotations

import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odin_id.controls import sampled_control, thruster_voltage_control
from odin_id.model import CONTROL_NAMES, STATE_NAMES
from odin_id.params import MODEL_PARAM_NAMES, THRUSTER_NAMES, params_from_dict
from odin_id.simulation import simulate

__all__ = [
    "check_fmu",
    "CheckResult",
    "reference_inputs",
    "fmpy_input_table",
    "fmu_start_values",
    "fmu_params",
    "fmu_info",
    "simulate_fmu_states",
]

# Piecewise-constant test sequences: six arcs that move, turn and pitch the vehicle in every axis.
_VOLTS = np.array(
    [
        [3, 3, -3, -3, -4, -4, -4, -4],
        [4, -2, 4, -2, -1, -1, 1, 1],
        [-3, 2, 2, -3, 2, 1, -2, 1],
        [2, 2, 2, 2, 1, 1, 1, 1],
        [-4, 4, -4, 4, -2, -2, -3, -3],
        [0, 0, 0, 0, 0, 0, 0, 0],
    ],
    float,
)
_FORCES = np.array(
    [
        [8, 4, 20, 0.5, -0.5, 0.3],
        [-6, 8, -5, -1, 1, -1],
        [4, -8, 10, 2, 0, 0.5],
        [0, 0, 1, 0, 2, 0],
        [-8, -4, 25, -2, -1, 1],
        [0, 0, 0, 0, 0, 0],
    ],
    float,
)


@dataclass(frozen=True)
class CheckResult:
    """Result of :func:`check_fmu`.

    Attributes
    ----------
    success : bool
        No validation problem and every compared kind within its tolerance.
    status : int
        0 success, 1 over tolerance or validation problems.
    message : str
    problems : list of str
        From ``fmpy.validation.validate_fmu``.
    max_abs_diff : dict
        Kind ("me", "cs") -> ndarray (12,), max over time of |FMU - native| per state.
    tolerance : dict
        Kind -> absolute tolerance used.
    fmi_version : str
    inputs : str
    t_end : float
    n_samples : dict
        Kind -> number of compared output times.
    """

    success: bool
    status: int
    message: str
    problems: list
    max_abs_diff: dict = field(default_factory=dict)
    tolerance: dict = field(default_factory=dict)
    fmi_version: str = ""
    inputs: str = ""
    t_end: float = 0.0
    n_samples: dict = field(default_factory=dict)


def reference_inputs(inputs, t_end=30.0, step=0.01):
    """The test input sequence: switch times [s] and piecewise-constant values.

    Parameters
    ----------
    inputs : {"thrusters", "forces"}
    t_end : float, default 30.0
        Length [s]; six arcs of equal length, switch times rounded to multiples of `step`.
    step : float, default 0.01
        Grid of the switch times [s] (the co-simulation communication step).

    Returns
    -------
    t_s : ndarray, shape (6,)
    values : ndarray, shape (6, 8) voltages [V] or (6, 6) forces/torques [N, N m]
    """
    values = _VOLTS if inputs == "thrusters" else _FORCES
    t_s = np.round(np.arange(6) * (t_end / 6) / step) * step
    return t_s, values.copy()


def fmpy_input_table(t_s, values, names, t_end):
    """fmpy input table of a zero-order hold: rows (t_i, v_i), (t_{i+1}, v_i), (t_{i+1}, v_{i+1}), ...

    Repeated time stamps are discontinuities for fmpy's ``Input`` (the value after the event applies
    from the switch on), and linear interpolation between equal values is constant.
    """
    knots = np.append(np.asarray(t_s, float), float(t_end))
    rows = []
    for i, v in enumerate(np.asarray(values, float)):
        rows.append((knots[i], *v))
        rows.append((knots[i + 1], *v))
    return np.array(rows, dtype=[("time", float)] + [(n, float) for n in names])


_NOT_AN_FMU = "expected an FMU: a zip archive with modelDescription.xml, as written by `odin export-fmu`"


def _check_is_fmu(path):
    """Raise ValueError, one line naming `path`, unless it is a zip archive with a modelDescription.xml."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"FMU {str(path)!r} not found")
    if not path.is_file():
        raise ValueError(f"{str(path)!r} is not a file: {_NOT_AN_FMU}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{str(path)!r} is not a zip archive: {_NOT_AN_FMU}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{str(path)!r} cannot be read as a zip archive ({exc}): {_NOT_AN_FMU}") from None
    if "modelDescription.xml" not in names:
        raise ValueError(f"{str(path)!r} has no modelDescription.xml: {_NOT_AN_FMU}")


def fmu_info(path):
    """(fmi version, kinds present, input kind) of an FMU, from its modelDescription.xml.

    Raises
    ------
    ValueError
        If `path` is not an FMU, its modelDescription.xml cannot be read, or it is not an ODIN FMU.
    """
    from fmpy import read_model_description

    _check_is_fmu(path)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises lxml, zipfile and its own errors for a broken description
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(
            f"{str(path)!r}: modelDescription.xml cannot be read ({first}): {_NOT_AN_FMU}"
        ) from None
    kinds = tuple(k for k, el in (("me", md.modelExchange), ("cs", md.coSimulation)) if el is not None)
    names = [v.name for v in md.modelVariables if v.causality == "input"]
    if names == list(THRUSTER_NAMES):
        inputs = "thrusters"
    elif names == list(CONTROL_NAMES):
        inputs = "forces"
    else:
        raise ValueError(f"{path}: not an ODIN FMU: inputs {names} are neither h1..v4 nor phi_nu1..tau3")
    return md.fmiVersion, kinds, inputs


def fmu_params(path):
    """The parameter set stored in an ODIN FMU (``resources/params.toml``)."""
    with zipfile.ZipFile(path) as zf:
        if "resources/params.toml" not in zf.namelist():
            raise ValueError(f"{path}: no resources/params.toml: not exported by `odin export-fmu`")
        data = zf.read("resources/params.toml")
    where = f"{path}:resources/params.toml"
    try:  # the errors of load_params (odin_id.fileio.read_toml), naming the file in the FMU
        d = tomllib.loads(data.decode())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"parameter file {where!r} is not valid TOML: {exc}") from None
    return params_from_dict(d, where=where)


def fmu_start_values(params, inputs):
    """fmpy ``start_values`` that set every FMU parameter from `params` (names as in the FMU)."""
    out = dict(zip(MODEL_PARAM_NAMES, map(float, params.to_vector())))
    if inputs == "thrusters":
        for t in params.thrusters:
            out.update({f"thrust_{t.name}_{j + 1}": float(n) for j, n in enumerate(t.newtons)})
    return out


def _same_structure(a, b):
    return (
        all(np.array_equal(x, y) for x, y in zip(a.thruster_volts, b.thruster_volts))
        and np.array_equal(a.tcm_h, b.tcm_h)
        and np.array_equal(a.tcm_v, b.tcm_v)
    )


def check_fmu(
    path,
    params=None,
    *,
    t_end=30.0,
    x0=None,
    me_tol=1e-6,
    cs_tol=1e-4,
    cs_step=0.01,
    rtol=1e-10,
    kinds=None,
    start_values=None,
):
    """Validate an ODIN FMU and compare its simulations with the native simulator.

    Parameters
    ----------
    path : str or Path
        The .fmu.
    params : VehicleParams, optional
        Parameters for both sides (set in the FMU as start values). Default: the set stored in the
        FMU. For thruster inputs its thruster-map breakpoints and TCMs must be the FMU's (fixed
        structure).
    t_end : float, default 30.0
        Simulated time [s].
    x0 : array_like, shape (12,), optional
        Initial state (default rest at the origin).
    me_tol, cs_tol : float, default 1e-6, 1e-4
        Absolute per-state tolerances for Model Exchange (CVode, rtol `rtol`) and Co-Simulation.
    cs_step : float, default 0.01
        Co-simulation communication step and output grid [s].
    rtol : float, default 1e-10
        CVode relative tolerance (fmpy sets the absolute tolerance to rtol times the nominal, 1).
    kinds : sequence of {"me", "cs"}, optional
        What to compare (default: every kind the FMU has).
    start_values : dict, optional
        Extra FMU start values (names of the FMU's variables), applied after `params`.

    Returns
    -------
    CheckResult
    """
    from fmpy.validation import validate_fmu

    path = Path(path)
    if not (t_end > 0):
        raise ValueError(f"`t_end` must be > 0 s, got {t_end}")
    fmi_version, present, inputs = fmu_info(path)  # refuses a file that is not an (ODIN) FMU, in one line
    problems = list(validate_fmu(str(path)))
    stored = fmu_params(path)
    if params is None:
        params = stored
    elif inputs == "thrusters" and not _same_structure(params, stored):
        raise ValueError(
            "`params`: the thruster maps' voltage breakpoints or the TCMs differ from the FMU's "
            "(they are fixed structure): re-export the FMU with these parameters"
        )
    kinds = tuple(present if kinds is None else kinds)
    missing = [k for k in kinds if k not in present]
    if missing:
        raise ValueError(f"the FMU has no {', '.join(missing)} interface (it has {', '.join(present)})")
    x0 = np.zeros(12) if x0 is None else np.asarray(x0, float).ravel()
    t_s, values = reference_inputs(inputs, t_end, cs_step)
    if inputs == "thrusters":
        signal = thruster_voltage_control(t_s, values, params, t_end=t_end)
        names = THRUSTER_NAMES
    else:
        signal = sampled_control(t_s, values, t_end=t_end)
        names = CONTROL_NAMES
    table = fmpy_input_table(t_s, values, names, t_end)
    sv = fmu_start_values(params, inputs)
    sv.update({n: float(v) for n, v in zip(STATE_NAMES, x0)})
    sv.update(start_values or {})
    diffs, tols, counts = {}, {}, {}
    for kind in kinds:
        t, xf = simulate_fmu_states(path, kind, table, t_end, sv, rtol=rtol, step=cs_step)
        native = simulate(
            signal,
            _native_params(params, sv, inputs),
            x0=x0,
            t_eval=t,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        )
        diffs[kind] = np.max(np.abs(xf - native.x), axis=0)
        tols[kind] = me_tol if kind == "me" else cs_tol
        counts[kind] = t.size
    over = [k for k in kinds if np.max(diffs[k]) > tols[k]]
    ok = not problems and not over
    if ok:
        msg = "FMU valid; " + ", ".join(
            f"{k.upper()} within {tols[k]:g} (max {np.max(diffs[k]):.2e})" for k in kinds
        )
    else:
        parts = [f"{len(problems)} validation problem(s)"] if problems else []
        parts += [f"{k.upper()} max difference {np.max(diffs[k]):.3g} > {tols[k]:g}" for k in over]
        msg = "; ".join(parts)
    return CheckResult(
        ok, 0 if ok else 1, msg, problems, diffs, tols, fmi_version, inputs, float(t_end), counts
    )


def simulate_fmu_states(path, kind, table, t_end, start_values=None, *, rtol=1e-10, step=0.01):
    """Simulate an ODIN FMU with fmpy from t = 0; return (t, x) with x of shape (n, 12).

    Parameters
    ----------
    path : str or Path
        The .fmu (or an unzipped FMU folder).
    kind : {"me", "cs"}
        Model Exchange (CVode at `rtol`, no extra output rows at events) or Co-Simulation.
    table : structured ndarray
        fmpy input table (see :func:`fmpy_input_table`).
    t_end : float
        Stop time [s].
    start_values : dict, optional
        fmpy start values (FMU variable names).
    rtol : float, default 1e-10
        CVode relative tolerance (Model Exchange).
    step : float, default 0.01
        Output interval and co-simulation communication step [s].
    """
    from fmpy import simulate_fmu

    common = dict(
        start_time=0.0,
        stop_time=t_end,
        input=table,
        start_values=dict(start_values or {}),
        output=list(STATE_NAMES),
        output_interval=step,
    )
    if kind == "me":
        res = simulate_fmu(
            str(path),
            fmi_type="ModelExchange",
            solver="CVode",
            relative_tolerance=rtol,
            record_events=False,
            **common,
        )
    elif kind == "cs":
        res = simulate_fmu(str(path), fmi_type="CoSimulation", **common)
    else:
        raise ValueError(f"unknown `kind` {kind!r}: choose one of me, cs")
    return np.asarray(res["time"], float), np.column_stack([res[n] for n in STATE_NAMES])


def _native_params(params, start_values, inputs):
    """`params` with any model/thrust parameter overridden in `start_values` (what the FMU simulates)."""
    vec = params.to_vector()
    for i, n in enumerate(MODEL_PARAM_NAMES):
        vec[i] = start_values.get(n, vec[i])
    p = params.with_vector(vec)
    if inputs == "thrusters":
        newtons = [
            [start_values.get(f"thrust_{t.name}_{j + 1}", v) for j, v in enumerate(t.newtons)]
            for t in params.thrusters
        ]
        p = p.with_thruster_newtons(newtons)
    return p
