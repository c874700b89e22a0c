"""The FMU's variables: one table that the C model file and modelDescription.xml are both written from.

The standard call::

    table = fmu_variables(params, inputs="thrusters")
    [v.name for v in table if v.causality == "input"]    # ['h1', ..., 'v4']

Value references are grouped by role (stable across exports, so tools can keep connections):
0 time, 1..12 states (outputs), 21..32 their derivatives, 41..48 inputs, 90 the co-simulation
integrator step, 101..127 the model parameters (``MODEL_PARAM_NAMES`` order), 201.. the thrust
values of the PL maps (h1..v4, each from its lowest breakpoint up).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from odin_id.model import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS
from odin_id.params import _SCHEMA, _VECTOR_FIELDS, MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, THRUSTER_NAMES

__all__ = ["FmuVariable", "fmu_variables", "INPUT_KINDS", "base_units", "VR_STATES", "VR_INTEGRATOR_STEP"]

INPUT_KINDS = ("thrusters", "forces")
"""Input choices of the FMU: eight thruster voltages through the PL maps, or the six DOF forces/torques."""

VR_TIME, VR_STATES, VR_DERIVATIVES, VR_INPUTS = 0, 1, 21, 41
VR_INTEGRATOR_STEP, VR_PARAMS, VR_THRUSTS = 90, 101, 201

_STATE_DESCRIPTIONS = (
    "position b1 of the centre of gravity, earth frame x (horizontal)",
    "position b2 of the centre of gravity, earth frame y (horizontal)",
    "position b3 of the centre of gravity, earth frame z (depth, down)",
    "roll angle phi (Z-Y-X Euler)",
    "pitch angle theta (Z-Y-X Euler; singular at +-pi/2)",
    "yaw angle psi (Z-Y-X Euler)",
    "surge velocity nu1 (body frame)",
    "sway velocity nu2 (body frame)",
    "heave velocity nu3 (body frame)",
    "roll rate Omega1 (body frame)",
    "pitch rate Omega2 (body frame)",
    "yaw rate Omega3 (body frame)",
)
_CONTROL_DESCRIPTIONS = (
    "body-axis force phi_nu1 (surge) at the centre of gravity",
    "body-axis force phi_nu2 (sway)",
    "body-axis force phi_nu3 (heave, down)",
    "body-axis torque tau1 (roll)",
    "body-axis torque tau2 (pitch)",
    "body-axis torque tau3 (yaw)",
)
_PARAM_DESCRIPTIONS = {
    "m": "mass m",
    "g": "gravity g",
    "rho_g_V": "buoyancy rho g V",
    "xB": "CG to CB vector, x",
    "yB": "CG to CB vector, y",
    "zB": "CG to CB vector, z (negative: CB above CG)",
    "Mf": "added mass Mf",
    "Ib": "inertia Ib",
    "Jf": "added inertia Jf",
    "drag_lin": "linear drag D_nu_i1",
    "drag_cubic": "cubic drag D_nu_i2",
    "rot_drag_lin": "rotational linear drag D_Om_i1",
    "rot_drag_cubic": "rotational cubic drag D_Om_i2",
}
_AXES = {"1": "axis 1 (surge/roll)", "2": "axis 2 (sway/pitch)", "3": "axis 3 (heave/yaw)"}


@dataclass(frozen=True)
class FmuVariable:
    """One scalar Float64 variable of the FMU.

    Attributes
    ----------
    name : str
        Variable name in modelDescription.xml (flat naming).
    vr : int
        Value reference.
    causality : str
        "independent", "output", "local", "input" or "parameter".
    variability : str
        "continuous", "tunable" or "fixed".
    initial : str or None
        "exact", "calculated" or None (not given).
    start : float or None
        Start value (from the params file for parameters).
    unit : str or None
        Unit name, defined in the UnitDefinitions.
    description : str
    storage : str
        C expression of the variable in ModelData, for model.c (e.g. ``M(x)[3]``).
    derivative_of : int or None
        Index (0..11) of the state this variable is the derivative of.
    set_mask : str or None
        States in which it may be set (model.h mask name); None: it cannot be set.
    minimum : float or None
        Smallest allowed value (checked by the set functions), e.g. the integrator step > 0.
    sign : {"+", "0+", "0-"} or None
        Sign rule of a model parameter, the one ``VehicleParams`` applies to its params.toml key
        (``"+"`` > 0, ``"0+"`` >= 0, ``"0-"`` <= 0); checked by the set functions.
    key : str or None
        The params.toml key of a model parameter (named in the messages of refused values).
    """

    name: str
    vr: int
    causality: str
    variability: str
    initial: str | None
    start: float | None
    unit: str | None
    description: str
    storage: str
    derivative_of: int | None = None
    set_mask: str | None = None
    minimum: float | None = None
    sign: str | None = None
    key: str | None = None

    @property
    def c_name(self):
        """Identifier for the value-reference enum of config.h (``vr_der_b1`` for ``der(b1)``)."""
        return "vr_" + re.sub(r"\W+", "_", self.name).strip("_")


def _derivative_unit(unit):
    return {"m": "m/s", "rad": "rad/s", "m/s": "m/s2", "rad/s": "rad/s2"}[unit]


def _param_keys():
    """params.toml key and sign rule of each model parameter, in ``MODEL_PARAM_NAMES`` order (the FMU
    refuses the values that ``VehicleParams`` refuses)."""
    out = []
    for key, _, _ in _VECTOR_FIELDS:
        shape, _, sign = _SCHEMA[key]
        out += [(key, sign)] * (1 if shape == () else shape[0])
    assert len(out) == len(MODEL_PARAM_NAMES)
    return out


def _param_description(name):
    if name in _PARAM_DESCRIPTIONS:
        return _PARAM_DESCRIPTIONS[name]
    base, _, axis = name.rpartition("_")
    return f"{_PARAM_DESCRIPTIONS[base]}, {_AXES[axis]}"


def fmu_variables(params, inputs="thrusters", integrator_step_s=0.01):
    """The FMU's variables, in modelDescription.xml order.

    Parameters
    ----------
    params : VehicleParams
        Start values of the parameters; the thruster maps' voltage breakpoints are fixed structure.
    inputs : {"thrusters", "forces"}, default "thrusters"
        Input kind (``INPUT_KINDS``).
    integrator_step_s : float, default 0.01
        Start value of the co-simulation integrator's maximum step [s].

    Returns
    -------
    list of FmuVariable
    """
    if inputs not in INPUT_KINDS:
        raise ValueError(f"unknown `inputs` {inputs!r}: choose one of {', '.join(INPUT_KINDS)}")
    out = [
        FmuVariable(
            "time", VR_TIME, "independent", "continuous", None, None, "s", "simulation time", "comp->time"
        )
    ]
    for i, (name, unit, text) in enumerate(zip(STATE_NAMES, STATE_UNITS, _STATE_DESCRIPTIONS)):
        out.append(
            FmuVariable(
                name,
                VR_STATES + i,
                "output",
                "continuous",
                "exact",
                0.0,
                unit,
                text,
                f"M(x)[{i}]",
                set_mask="SETTABLE_START",
            )
        )
    for i, (name, unit) in enumerate(zip(STATE_NAMES, STATE_UNITS)):
        out.append(
            FmuVariable(
                f"der({name})",
                VR_DERIVATIVES + i,
                "local",
                "continuous",
                "calculated",
                None,
                _derivative_unit(unit),
                f"time derivative of {name}",
                f"M(dx)[{i}]",
                derivative_of=i,
            )
        )
    if inputs == "forces":
        for i, (name, unit, text) in enumerate(zip(CONTROL_NAMES, CONTROL_UNITS, _CONTROL_DESCRIPTIONS)):
            out.append(
                FmuVariable(
                    name,
                    VR_INPUTS + i,
                    "input",
                    "continuous",
                    None,
                    0.0,
                    unit,
                    text,
                    f"M(u)[{i}]",
                    set_mask="SETTABLE_INPUT",
                )
            )
    else:
        for i, (name, tmap) in enumerate(zip(THRUSTER_NAMES, params.thrusters)):
            text = (
                f"voltage command of thruster {name} (PL map over {tmap.volts[0]:g}..{tmap.volts[-1]:g} V, "
                "saturating outside)"
            )
            out.append(
                FmuVariable(
                    name,
                    VR_INPUTS + i,
                    "input",
                    "continuous",
                    None,
                    0.0,
                    "V",
                    text,
                    f"M(u)[{i}]",
                    set_mask="SETTABLE_INPUT",
                )
            )
    out.append(
        FmuVariable(
            "integrator_step_s",
            VR_INTEGRATOR_STEP,
            "parameter",
            "fixed",
            "exact",
            float(integrator_step_s),
            "s",
            "co-simulation: largest step of the internal RK4 integrator (a communication step is "
            "split into equal sub-steps no longer than this, shortened where the local error estimate "
            "asks for it)",
            "M(integrator_step)",
            set_mask="SETTABLE_START",
            minimum=0.0,
        )
    )
    rules = _param_keys()
    for i, (name, unit, value) in enumerate(zip(MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, params.to_vector())):
        out.append(
            FmuVariable(
                name,
                VR_PARAMS + i,
                "parameter",
                "tunable",
                "exact",
                float(value),
                unit,
                _param_description(name),
                f"M(p)[{i}]",
                set_mask="SETTABLE_TUNABLE",
                key=rules[i][0],
                sign=rules[i][1],
            )
        )
    if inputs == "thrusters":
        k = 0
        for tmap in params.thrusters:
            for j, (volt, newton) in enumerate(zip(tmap.volts, tmap.newtons)):
                out.append(
                    FmuVariable(
                        f"thrust_{tmap.name}_{j + 1}",
                        VR_THRUSTS + k,
                        "parameter",
                        "tunable",
                        "exact",
                        float(newton),
                        "N",
                        f"thrust of {tmap.name} at its breakpoint {j + 1} ({volt:g} V)",
                        f"M(thrust)[{k}]",
                        set_mask="SETTABLE_TUNABLE",
                    )
                )
                k += 1
    return out


# SI base-unit exponents (kg, m, s, A, rad) of the unit symbols used by the model
_SYMBOLS = {
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
}


def base_units(unit):
    """SI base-unit exponents of a unit string such as ``"N.m.s3/rad3"``.

    Returns
    -------
    dict
        Exponent per base unit (kg, m, s, A, rad), zero exponents left out.

    Raises
    ------
    ValueError
        For a symbol outside kg, m, s, rad, N, V.
    """
    num, _, den = unit.partition("/")
    total = {}
    for part, sign in ((num, 1), (den, -1)):
        for factor in filter(None, part.split(".")):
            mt = re.fullmatch(r"([A-Za-z]+?)(\d*)", factor)
            if not mt or mt.group(1) not in _SYMBOLS:
                raise ValueError(f"unit {unit!r}: unknown symbol {factor!r}")
            power = int(mt.group(2) or 1) * sign
            for base, e in _SYMBOLS[mt.group(1)].items():
                total[base] = total.get(base, 0) + e * power
    return {k: v for k, v in total.items() if v != 0}
