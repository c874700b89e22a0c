"""modelDescription.xml (FMI 2.0 / 3.0) and buildDescription.xml (FMI 3.0) of the ODIN FMU.

The standard call::

    xml = model_description(variables, fmi_version=3, kinds=("me", "cs"), token=token,
                            model_name="ODIN AUV (table2)", description="...", sources=[...])

Both are written from the variable table of :mod:`odin_id.fmu.variables`, the same table the C
model file is generated from, so value references, names and start values agree by construction.
"""

from __future__ import annotations

import datetime
import xml.etree.ElementTree as ET

from odin_id.fmu.sources import MODEL_IDENTIFIER
from odin_id.fmu.variables import base_units

__all__ = ["model_description", "build_description", "LOG_CATEGORIES"]

LOG_CATEGORIES = (
    ("logEvents", "instantiation and mode changes"),
    ("logStatusError", "errors: illegal call sequences, bad arguments, singular states"),
    ("logFmiCalls", "every FMI function call with the instance state and time"),
)


def _fmt(x):
    return repr(float(x))


def _units(variables):
    units = ET.Element("UnitDefinitions")
    for name in sorted({v.unit for v in variables if v.unit}):
        u = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in base_units(name).items()})
    return units


def _common_elements(root, variables, stop_time, step):
    """UnitDefinitions, LogCategories and DefaultExperiment (the same in FMI 2 and 3)."""
    root.append(_units(variables))
    cats = ET.SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES:
        ET.SubElement(cats, "Category", name=name, description=text)
    ET.SubElement(
        root,
        "DefaultExperiment",
        startTime="0.0",
        stopTime=_fmt(stop_time),
        tolerance="1e-06",
        stepSize=_fmt(step),
    )


def _variable_attributes(v):
    """(variable attributes, value attributes) of one variable; FMI 3 merges them into one element."""
    attrs = {
        "name": v.name,
        "valueReference": str(v.vr),
        "description": v.description,
        "causality": v.causality,
        "variability": v.variability,
    }
    if v.initial and v.causality != "parameter":
        attrs["initial"] = v.initial
    values = {}
    if v.unit:
        values["unit"] = v.unit
    if v.start is not None:
        values["start"] = _fmt(v.start)
    return attrs, values


def _header(root, fmi_version, token, model_name, description, generation_tool):
    root.set("fmiVersion", "2.0" if fmi_version == 2 else "3.0")
    root.set("modelName", model_name)
    root.set("guid" if fmi_version == 2 else "instantiationToken", token)
    root.set("description", description)
    root.set("generationTool", generation_tool)
    root.set(
        "generationDateAndTime",
        datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
    )
    root.set("variableNamingConvention", "flat")


def _fmi2(variables, kinds, token, model_name, description, generation_tool, sources, stop_time, step):
    root = ET.Element("fmiModelDescription")
    _header(root, 2, token, model_name, description, generation_tool)
    root.set("numberOfEventIndicators", "0")
    common = {
        "modelIdentifier": MODEL_IDENTIFIER,
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "canNotUseMemoryManagementFunctions": "true",
        "providesDirectionalDerivative": "true",
    }
    for kind, tag, extra in (
        ("me", "ModelExchange", {"completedIntegratorStepNotNeeded": "true"}),
        (
            "cs",
            "CoSimulation",
            {
                "canHandleVariableCommunicationStepSize": "true",
                "canInterpolateInputs": "false",
                "maxOutputDerivativeOrder": "0",
            },
        ),
    ):
        if kind in kinds:
            el = ET.SubElement(root, tag, {**common, **extra})
            files = ET.SubElement(el, "SourceFiles")
            for name in sources:
                ET.SubElement(files, "File", name=name)
    _common_elements(root, variables, stop_time, step)
    mv = ET.SubElement(root, "ModelVariables")
    listed = [v for v in variables if v.causality != "independent"]  # FMI 2: time is implicit
    index = {v.vr: i + 1 for i, v in enumerate(listed)}
    state_vr = [v.vr for v in listed if v.causality == "output"]
    for v in listed:
        attrs, values = _variable_attributes(v)
        if v.derivative_of is not None:
            values["derivative"] = str(index[state_vr[v.derivative_of]])  # FMI 2: index of the state
        ET.SubElement(ET.SubElement(mv, "ScalarVariable", attrs), "Real", values)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for v in listed:
        if v.causality == "output":
            ET.SubElement(outs, "Unknown", index=str(index[v.vr]))
    ders = ET.SubElement(ms, "Derivatives")
    init = ET.SubElement(ms, "InitialUnknowns")
    for v in listed:
        if v.derivative_of is not None:
            ET.SubElement(ders, "Unknown", index=str(index[v.vr]))
            ET.SubElement(init, "Unknown", index=str(index[v.vr]))
    return root


def _fmi3(variables, kinds, token, model_name, description, generation_tool, stop_time, step):
    root = ET.Element("fmiModelDescription")
    _header(root, 3, token, model_name, description, generation_tool)
    common = {
        "modelIdentifier": MODEL_IDENTIFIER,
        "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true",
        "providesDirectionalDerivatives": "true",
        "providesAdjointDerivatives": "true",
    }
    if "me" in kinds:
        ET.SubElement(root, "ModelExchange", {**common, "needsCompletedIntegratorStep": "false"})
    if "cs" in kinds:
        ET.SubElement(
            root,
            "CoSimulation",
            {
                **common,
                "canHandleVariableCommunicationStepSize": "true",
                "hasEventMode": "false",
                "providesIntermediateUpdate": "false",
                "maxOutputDerivativeOrder": "0",
            },
        )
    _common_elements(root, variables, stop_time, step)
    mv = ET.SubElement(root, "ModelVariables")
    state_vr = [v.vr for v in variables if v.causality == "output"]
    for v in variables:
        attrs, values = _variable_attributes(v)
        if v.derivative_of is not None:
            values["derivative"] = str(state_vr[v.derivative_of])  # FMI 3: value reference
        ET.SubElement(mv, "Float64", {**attrs, **values})
    ms = ET.SubElement(root, "ModelStructure")
    for v in variables:
        if v.causality == "output":
            ET.SubElement(ms, "Output", valueReference=str(v.vr))
    for v in variables:
        if v.derivative_of is not None:
            ET.SubElement(ms, "ContinuousStateDerivative", valueReference=str(v.vr))
    for v in variables:
        if v.derivative_of is not None:
            ET.SubElement(ms, "InitialUnknown", valueReference=str(v.vr))
    return root


def _to_text(root):
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def model_description(
    variables,
    *,
    fmi_version,
    kinds,
    token,
    model_name,
    description,
    generation_tool,
    sources,
    stop_time=30.0,
    step=0.01,
):
    """Text of modelDescription.xml.

    Parameters
    ----------
    variables : list of FmuVariable
    fmi_version : {2, 3}
    kinds : tuple of {"me", "cs"}
    token : str
        guid (FMI 2) / instantiationToken (FMI 3).
    model_name, description, generation_tool : str
    sources : list of str
        C files of ``sources/`` (FMI 2 lists them here; FMI 3 in buildDescription.xml).
    stop_time : float, default 30.0
        DefaultExperiment stop time [s].
    step : float, default 0.01
        DefaultExperiment step size [s] (communication step for co-simulation).
    """
    if fmi_version == 2:
        root = _fmi2(
            variables, kinds, token, model_name, description, generation_tool, sources, stop_time, step
        )
    else:
        root = _fmi3(variables, kinds, token, model_name, description, generation_tool, stop_time, step)
    return _to_text(root)


def build_description(sources):
    """Text of sources/buildDescription.xml (FMI 3.0): one C99 build configuration of `sources`."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    bc = ET.SubElement(
        root,
        "BuildConfiguration",
        modelIdentifier=MODEL_IDENTIFIER,
        description="shared library of the ODIN model (link with the C maths library, -lm)",
    )
    sfs = ET.SubElement(bc, "SourceFileSet", language="C99")
    for name in sources:
        ET.SubElement(sfs, "SourceFile", name=name)
    ET.SubElement(
        bc, "Library", name="m", external="true", description="C maths library (sin, cos, fmin, fmax)"
    )
    return _to_text(root)
