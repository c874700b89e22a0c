"""FMU export (odin_id.fmu): validation, simulation against the native simulator, tunable parameters,
the FMI layer's defensive checks, FMU state, the binary's dependencies and rebuilding from sources/.

Each needed FMU variant is compiled once per module (fixtures); the native reference is
odin_id.simulation.simulate (DOP853, rtol 1e-10) on the same zero-order-hold inputs.
"""

import ctypes
import os
import re
import shutil
import stat
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from odin_id.controls import sampled_control, thruster_voltage_control
from odin_id.fmu import FmuBuildError, export_fmu
from odin_id.fmu.check import fmpy_input_table, reference_inputs, simulate_fmu_states
from odin_id.model import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS
from odin_id.params import MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, THRUSTER_NAMES
from odin_id.simulation import simulate

X0 = np.array([0.3, -0.2, 1.0, 0.05, -0.04, 0.3, 0.1, 0.0, -0.05, 0.0, 0.02, -0.01])


@pytest.fixture(scope="module")
def fmus(tmp_path_factory, table2):
    """FMI 2 and FMI 3, ME + CS, thruster inputs; FMI 2 ME + CS force inputs."""
    d = tmp_path_factory.mktemp("fmu")
    out = {}
    for key, fmi, inputs in (("fmi2", 2, "thrusters"), ("fmi3", 3, "thrusters"), ("forces", 2, "forces")):
        out[key] = export_fmu(table2, d / f"odin_{key}.fmu", fmi_version=fmi, kind="both", inputs=inputs).path
    return out


def _thruster_run(t_end=30.0):
    t_s, volts = reference_inputs("thrusters", t_end)
    return t_s, volts, fmpy_input_table(t_s, volts, THRUSTER_NAMES, t_end)


# -- modelDescription.xml ---------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("key", ["fmi2", "fmi3", "forces"])
def test_validator_reports_no_problems(fmus, key):
    assert validate_fmu(str(fmus[key])) == []
    md = read_model_description(str(fmus[key]))
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.fmiVersion == ("3.0" if key == "fmi3" else "2.0")


@pytest.mark.slow
@pytest.mark.parametrize("key", ["fmi2", "fmi3"])
def test_variables_names_units_order_and_start_values(fmus, key, table2):
    md = read_model_description(str(fmus[key]))
    by_causality = lambda c: [v for v in md.modelVariables if v.causality == c]  # noqa: E731
    outs = by_causality("output")
    assert [v.name for v in outs] == list(STATE_NAMES)
    assert [v.unit for v in outs] == list(STATE_UNITS)
    assert all(v.description for v in outs)
    assert [v.name for v in by_causality("input")] == list(THRUSTER_NAMES)
    assert {v.unit for v in by_causality("input")} == {"V"}
    params = {v.name: v for v in by_causality("parameter")}
    for name, unit, value in zip(MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, table2.to_vector()):
        assert params[name].variability == "tunable" and params[name].unit == unit
        assert float(params[name].start) == value
    for t in table2.thrusters:
        for j, n in enumerate(t.newtons):
            v = params[f"thrust_{t.name}_{j + 1}"]
            assert v.variability == "tunable" and v.unit == "N" and float(v.start) == n
    assert params["integrator_step_s"].unit == "s"
    assert len(params) == 27 + sum(len(t.newtons) for t in table2.thrusters) + 1
    units = {u.name for u in md.unitDefinitions}
    assert {"N.s/m", "N.m.s3/rad3", "kg.m2", "V", "rad/s2"} <= units
    # derivatives point at their states, in order
    ders = [d.variable for d in md.derivatives]
    assert [d.derivative.name for d in ders] == list(STATE_NAMES)


def test_force_inputs_in_model_order(fmus):
    md = read_model_description(str(fmus["forces"]))
    ins = [v for v in md.modelVariables if v.causality == "input"]
    assert [v.name for v in ins] == list(CONTROL_NAMES)
    assert [v.unit for v in ins] == list(CONTROL_UNITS)
    assert not any(v.name.startswith("thrust_") for v in md.modelVariables)


# -- simulation against the native model --------------------------------------------------------------
@pytest.mark.parametrize("key", ["fmi2", "fmi3"])
def test_model_exchange_matches_native_dop853(fmus, key, table2):
    t_s, volts, table = _thruster_run()
    sv = dict(zip(STATE_NAMES, X0))
    t, x = simulate_fmu_states(fmus[key], "me", table, 30.0, sv)
    native = simulate(thruster_voltage_control(t_s, volts, table2, t_end=30.0), table2, x0=X0, t_eval=t)
    assert t[0] == 0.0 and t[-1] == pytest.approx(30.0) and t.size == 3001
    err = np.max(np.abs(x - native.x), axis=0)
    assert np.all(err <= 1e-6), dict(zip(STATE_NAMES, err))
    assert np.ptp(native.x[:, 0]) > 0.5 and np.ptp(native.x[:, 5]) > 0.5  # the run really moves and turns


@pytest.mark.parametrize("key", ["fmi2", "fmi3"])
def test_co_simulation_10ms_matches_native(fmus, key, table2):
    t_s, volts, table = _thruster_run()
    t, x = simulate_fmu_states(fmus[key], "cs", table, 30.0, dict(zip(STATE_NAMES, X0)))
    native = simulate(thruster_voltage_control(t_s, volts, table2, t_end=30.0), table2, x0=X0, t_eval=t)
    assert t.size == 3001
    err = np.max(np.abs(x - native.x), axis=0)
    assert np.all(err <= 1e-4), dict(zip(STATE_NAMES, err))


def test_co_simulation_substeps_follow_the_step_parameter(fmus, table2):
    """A 0.5 s RK4 step is visibly less accurate than 10 ms sub-steps: the parameter is used."""
    t_s, volts, table = _thruster_run()
    native = simulate(
        thruster_voltage_control(t_s, volts, table2, t_end=30.0), table2, t_eval=np.arange(61) * 0.5
    )
    errs = []
    for h in (0.5, 0.01):
        t, x = simulate_fmu_states(fmus["fmi2"], "cs", table, 30.0, {"integrator_step_s": h}, step=0.5)
        errs.append(np.max(np.abs(x - native.x)))
    assert errs[1] < 1e-6 < errs[0]


def test_force_inputs_match_native(fmus, table2):
    t_s, u = reference_inputs("forces", 30.0)
    table = fmpy_input_table(t_s, u, CONTROL_NAMES, 30.0)
    t, x = simulate_fmu_states(fmus["forces"], "me", table, 30.0, {})
    native = simulate(sampled_control(t_s, u, t_end=30.0), table2, t_eval=t)
    assert np.max(np.abs(x - native.x)) <= 1e-6


@pytest.mark.parametrize("key", ["fmi2", "forces"])
def test_compiled_derivatives_equal_the_native_rhs_pointwise(fmus, key, table2, rng, tmp_path):
    """fmi2GetDerivatives at random states, inputs and (tuned) parameters = odin_id.model.rhs."""
    from fmpy.fmi2 import FMU2Model

    from odin_id.model import rhs
    from odin_id.thrusters import control_from_volts

    md = read_model_description(str(fmus[key]))
    fmu = FMU2Model(
        guid=md.guid,
        unzipDirectory=extract(str(fmus[key]), str(tmp_path / "x")),
        modelIdentifier="odin",
        instanceName="d",
    )
    thrusters = key == "fmi2"
    p = table2.with_vector(table2.to_vector() * rng.uniform(0.7, 1.3, 27))
    if thrusters:
        p = p.with_thruster_newtons(
            [np.sort(n * rng.uniform(0.8, 1.2, n.size)) for n in table2.thruster_newtons]
        )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    sv = {n: float(v) for n, v in zip(MODEL_PARAM_NAMES, p.to_vector())}
    if thrusters:
        sv.update(
            {f"thrust_{t.name}_{j + 1}": float(v) for t in p.thrusters for j, v in enumerate(t.newtons)}
        )
    fmu.setReal([_vr(md, n) for n in sv], list(sv.values()))
    fmu.exitInitializationMode()
    fmu.newDiscreteStates()
    fmu.enterContinuousTimeMode()
    names = THRUSTER_NAMES if thrusters else CONTROL_NAMES
    worst = 0.0
    for _ in range(200):
        x = rng.normal(0, 0.5, 12)
        x[4] = rng.uniform(-1.4, 1.4)
        u = rng.uniform(-6, 6, len(names))
        fmu.setContinuousStates((ctypes.c_double * 12)(*x), 12)
        fmu.setReal([_vr(md, n) for n in names], list(u))
        buf = (ctypes.c_double * 12)()
        fmu.getDerivatives(buf, 12)
        dx = np.array(buf)
        ref = rhs(x, control_from_volts(u, p) if thrusters else u, p)
        worst = max(worst, np.max(np.abs(dx - ref) / (1.0 + np.abs(ref))))
    assert worst < 1e-12
    fmu.terminate()
    fmu.freeInstance()


def _jacobians_fd(x, volts, params, h=1e-6):
    """Central finite differences of the native rhs through the PL maps: (A, B_volts)."""
    from odin_id.model import rhs
    from odin_id.thrusters import control_from_volts

    f = lambda x_, v_: rhs(x_, control_from_volts(v_, params), params)  # noqa: E731
    A = np.column_stack([(f(x + h * e, volts) - f(x - h * e, volts)) / (2 * h) for e in np.eye(12)])
    B = np.column_stack([(f(x, volts + h * e) - f(x, volts - h * e)) / (2 * h) for e in np.eye(8)])
    return A, B


@pytest.mark.parametrize("key", ["fmi2", "forces"])
def test_fmi2_directional_derivatives_are_the_model_jacobians(fmus, key, table2, tmp_path):
    from fmpy.fmi2 import FMU2Model

    from odin_id.model import jacobians

    md = read_model_description(str(fmus[key]))
    assert md.modelExchange.providesDirectionalDerivative
    fmu = FMU2Model(
        guid=md.guid,
        unzipDirectory=extract(str(fmus[key]), str(tmp_path / "x")),
        modelIdentifier="odin",
        instanceName="j",
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.newDiscreteStates()
    fmu.enterContinuousTimeMode()
    x = np.array([0.5, -1.0, 2.0, 0.2, -0.3, 0.7, 0.4, -0.2, 0.1, 0.05, -0.08, 0.12])
    names = THRUSTER_NAMES if key == "fmi2" else CONTROL_NAMES
    u = (
        np.array([-4.2, -2.7, -1.3, 0.0, 1.2, 2.8, 4.1, 6.0])
        if key == "fmi2"
        else np.array([5.0, -3.0, 12.0, 0.5, -1.0, 0.3])
    )
    fmu.setContinuousStates((ctypes.c_double * 12)(*x), 12)
    fmu.setReal([_vr(md, n) for n in names], list(u))
    ders = [_vr(md, f"der({n})") for n in STATE_NAMES]
    vx, vu = [_vr(md, n) for n in STATE_NAMES], [_vr(md, n) for n in names]
    A = np.column_stack([fmu.getDirectionalDerivative(ders, [k], [1.0]) for k in vx])
    B = np.column_stack([fmu.getDirectionalDerivative(ders, [k], [1.0]) for k in vu])
    if key == "forces":
        A_ref, B_ref = jacobians(x, u, table2)
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(B, B_ref, rtol=1e-12, atol=1e-12)
    else:
        A_ref, B_ref = _jacobians_fd(x, u, table2)
        np.testing.assert_allclose(A, A_ref, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(B, B_ref, rtol=1e-6, atol=1e-8)
        assert np.all(B[:, 7] == 0.0)  # 6 V is beyond the map: saturated, no sensitivity
    # a combined seed is the matching linear combination; outputs (the states) have the identity
    seed = np.linspace(-1, 1, 12)
    np.testing.assert_allclose(
        fmu.getDirectionalDerivative(ders, vx, list(seed)), A @ seed, rtol=1e-12, atol=1e-12
    )
    assert fmu.getDirectionalDerivative(vx, vx, list(seed)) == pytest.approx(list(seed), abs=0)
    fmu.terminate()
    fmu.freeInstance()


def test_fmi3_directional_and_adjoint_derivatives_agree(fmus, table2, tmp_path):
    from fmpy.fmi3 import FMU3Model

    md = read_model_description(str(fmus["fmi3"]))
    fmu = FMU3Model(
        guid=md.guid,
        unzipDirectory=extract(str(fmus["fmi3"]), str(tmp_path / "x")),
        modelIdentifier="odin",
        instanceName="j3",
    )
    fmu.instantiate()
    fmu.enterInitializationMode()
    fmu.setFloat64(
        [_vr(md, n) for n in STATE_NAMES], [0.1, 0.2, 0.3, 0.1, 0.2, -0.4, 0.3, -0.1, 0.2, 0.1, 0, 0.2]
    )
    fmu.setFloat64([_vr(md, n) for n in THRUSTER_NAMES], [1.0, -1.2, 2.6, -3.0, 0.9, -4.4, 3.0, 1.6])
    fmu.exitInitializationMode()
    ders = [_vr(md, f"der({n})") for n in STATE_NAMES]
    knowns = [_vr(md, n) for n in (*STATE_NAMES, *THRUSTER_NAMES)]
    J = np.column_stack([fmu.getDirectionalDerivative(ders, [k], [1.0]) for k in knowns])
    Jt = np.vstack([fmu.getAdjointDerivative(ders, knowns, list(e), len(knowns)) for e in np.eye(12)])
    np.testing.assert_allclose(J, Jt, rtol=0, atol=0)
    x = np.array(fmu.getFloat64([_vr(md, n) for n in STATE_NAMES]))
    A_ref, B_ref = _jacobians_fd(x, np.array(fmu.getFloat64([_vr(md, n) for n in THRUSTER_NAMES])), table2)
    np.testing.assert_allclose(J, np.hstack([A_ref, B_ref]), rtol=1e-6, atol=1e-8)
    fmu.terminate()
    fmu.freeInstance()


def test_tunable_parameters_change_the_result_as_the_native_model(fmus, table2):
    t_s, volts, table = _thruster_run(t_end=20.0)
    changes = {"drag_lin_1": -60.0, "rot_drag_lin_3": -4.0, "zB": -0.02, "thrust_h2_7": 8.0}
    t, x_changed = simulate_fmu_states(fmus["fmi3"], "me", table, 20.0, dict(changes))
    newtons = [list(n) for n in table2.thruster_newtons]
    newtons[1][6] = 8.0
    changed = table2.replace(
        drag_lin=(-60.0, -27.03, -27.03), rot_drag_lin=(-13.79, -13.79, -4.0), cb_m=(0.0009, 0.0002, -0.02)
    ).with_thruster_newtons(newtons)
    native = simulate(thruster_voltage_control(t_s, volts, changed, t_end=20.0), changed, t_eval=t)
    baseline = simulate(thruster_voltage_control(t_s, volts, table2, t_end=20.0), table2, t_eval=t)
    assert np.max(np.abs(x_changed - native.x)) <= 1e-6
    assert np.max(np.abs(x_changed - baseline.x)) > 1e-2  # the change matters


def test_check_fmu_library_call_and_structure_guard(fmus, table2):
    from odin_id.fmu import check_fmu

    res = check_fmu(fmus["fmi2"], t_end=10.0, x0=X0)
    assert res.success and res.problems == [] and set(res.max_abs_diff) == {"me", "cs"}
    assert np.max(res.max_abs_diff["me"]) <= 1e-6 and np.max(res.max_abs_diff["cs"]) <= 1e-4
    maps = list(table2.thrusters)
    maps[0] = maps[0].__class__("h1", (-5.0, -3.0, -2.0, -0.5, 0.5, 2.0, 3.5, 5.0), maps[0].newtons)
    with pytest.raises(ValueError, match="fixed structure"):
        check_fmu(fmus["fmi2"], table2.replace(thrusters=tuple(maps)))


# -- the shared library ------------------------------------------------------------------------------
def _unzip(path, tmp_path):
    d = tmp_path / path.stem
    with zipfile.ZipFile(path) as zf:
        zf.extractall(d)
    return d


@pytest.mark.parametrize("key,folder", [("fmi2", "linux64"), ("fmi3", "x86_64-linux")])
def test_binary_needs_only_the_c_runtime(fmus, key, folder, tmp_path):
    so = _unzip(fmus[key], tmp_path) / "binaries" / folder / "odin.so"
    out = subprocess.run(["ldd", str(so)], capture_output=True, text=True, check=True).stdout
    libs = re.findall(r"^\s*(\S+)", out, flags=re.M)
    assert not re.search(r"casadi|python", out, flags=re.I)
    assert all(re.match(r"(linux-vdso|libc\.so|libm\.so|/lib64/ld-linux)", lib) for lib in libs), libs


@pytest.mark.slow
@pytest.mark.parametrize("key,version", [("fmi2", 2), ("fmi3", 3)])
def test_every_standard_function_is_exported_and_sources_rebuild(fmus, key, version, tmp_path):
    """Every function the FMI header declares is in the binary; sources/ alone compiles to the same set."""
    d = _unzip(fmus[key], tmp_path)
    header = (d / "sources" / f"fmi{version}Functions.h").read_text()
    declared = set(re.findall(rf"FMI{version}_Export\s+\w+TYPE\s+(fmi{version}\w+);", header))
    assert len(declared) == {2: 44, 3: 75}[version]  # the regex found the whole API
    # FMI 3: sources/buildDescription.xml (schema-validated by fmpy); FMI 2: <SourceFiles> of the description
    (config,) = read_model_description(str(d)).buildConfigurations
    files = config.sourceFileSets[0].sourceFiles
    if version == 3:
        from fmpy.model_description import read_build_description

        (config3,) = read_build_description(str(d), validate=True)
        assert config3.sourceFileSets[0].sourceFiles == files
    rebuilt = tmp_path / "rebuilt.so"
    subprocess.run(
        [
            "gcc",
            "-O2",
            "-fPIC",
            "-shared",
            "-fvisibility=hidden",
            "-I",
            str(d / "sources"),
            "-o",
            str(rebuilt),
            *[str(d / "sources" / f) for f in files],
            "-lm",
        ],
        check=True,
    )
    for so in (rebuilt, next((d / "binaries").rglob("odin.so"))):
        names = set(
            subprocess.run(
                ["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True
            ).stdout.split()
        )
        assert declared <= names, declared - names
        assert not {n for n in names if n.startswith("odin_")}, "internal symbols must stay hidden"


# -- the FMI layer: call sequence, value references, NULL pointers, FMU state -------------------------
class _Log2:
    """fmi2 callbacks collecting the FMU's log messages."""

    def __init__(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self.messages = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def _log(self, env, name, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))


def _slave2(path, tmp_path, kind="cs"):
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    md = read_model_description(str(path))
    unzip = extract(str(path), str(tmp_path / f"x_{kind}"))
    cls = FMU2Slave if kind == "cs" else FMU2Model
    fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName="test")
    return md, fmu


def _vr(md, name):
    return next(v.valueReference for v in md.modelVariables if v.name == name)


def test_fmi2_call_sequence_value_references_and_null_pointers(fmus, tmp_path):
    md, fmu = _slave2(fmus["fmi2"], tmp_path)
    log = _Log2()
    fmu.instantiate(callbacks=log.callbacks)
    with pytest.raises(FMICallException):  # before initialization
        fmu.doStep(0.0, 0.01)
    assert any("fmi2DoStep: Illegal call sequence" in m for _, _, m in log.messages)
    with pytest.raises(FMICallException):
        fmu.getReal([_vr(md, "b1")])  # not allowed in Instantiated
    fmu.setReal([_vr(md, "b3")], [2.0])  # a state start value: allowed before initialization
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    assert fmu.getReal([_vr(md, "b3")]) == [2.0]
    for bad in ([9999], [_vr(md, "der(b1)")], [_vr(md, "integrator_step_s")]):
        log.messages.clear()
        with pytest.raises(FMICallException):
            fmu.setReal(bad, [1.0])
        assert log.messages and log.messages[-1][0] == 3  # fmi2Error, with a message
    msgs = " ".join(m for _, _, m in log.messages)
    log.messages.clear()
    with pytest.raises(FMICallException):
        fmu.getReal([9999])
    assert "Unexpected value reference: 9999" in log.messages[-1][2]
    assert "integrator_step_s" in msgs and "cannot be set in state StepMode" in msgs
    with pytest.raises(FMICallException):
        fmu.setReal([_vr(md, "drag_lin_1")], [float("nan")])
    assert "drag_lin_1" in log.messages[-1][2] and "non-finite" in log.messages[-1][2]
    # NULL pointers are refused, not dereferenced
    status = fmu.dll.fmi2GetReal(ctypes.c_void_p(fmu.component), None, ctypes.c_size_t(1), None)
    assert status == 3 and "Invalid argument vr = NULL" in log.messages[-1][2]
    assert (
        fmu.dll.fmi2GetDirectionalDerivative(ctypes.c_void_p(fmu.component), None, 1, None, 1, None, None)
        == 3
    )
    assert "fmi2GetDirectionalDerivative: Invalid argument sensitivity = NULL" in log.messages[-1][2]
    with pytest.raises(FMICallException):
        fmu.getDirectionalDerivative([_vr(md, "der(nu1)")], [_vr(md, "drag_lin_1")], [1.0])
    assert (
        "Unexpected value reference" in log.messages[-1][2]
        and "knowns must be states or inputs" in log.messages[-1][2]
    )
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([_vr(md, "h1")], [1], [0.0])
    assert "Not supported" in log.messages[-1][2]
    fmu.doStep(0.0, 0.5)
    with pytest.raises(FMICallException):  # a communication point that is not the FMU's time
        fmu.doStep(0.2, 0.1)
    assert "currentCommunicationPoint" in log.messages[-1][2]
    fmu.terminate()
    fmu.freeInstance()


def test_fmi3_call_sequence_sizes_and_unsupported_functions(fmus, tmp_path):
    from fmpy.fmi3 import FMU3Model, FMU3Slave

    md = read_model_description(str(fmus["fmi3"]))
    unzip = extract(str(fmus["fmi3"]), str(tmp_path / "x3"))
    messages = []

    def log(env, status, category, message):
        messages.append((status, message.decode()))

    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName="t3")
    fmu.instantiate(logMessage=log)
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.01)
    assert "fmi3DoStep: Illegal call sequence: not allowed in state Instantiated" in messages[-1][1]
    fmu.enterInitializationMode(startTime=1.0)
    fmu.exitInitializationMode()
    vr = (ctypes.c_uint32 * 2)(_vr(md, "b1"), _vr(md, "b2"))
    vals = (ctypes.c_double * 2)()
    assert fmu.dll.fmi3GetFloat64(ctypes.c_void_p(fmu.component), vr, 2, vals, 1) == 3  # nValues != nvr
    assert "Invalid argument nValues = 1, expected 2" in messages[-1][1]
    with pytest.raises(FMICallException):
        fmu.getInt32([_vr(md, "b1")])
    assert "fmi3GetInt32: Unexpected value reference: 1" in messages[-1][1]
    with pytest.raises(FMICallException):
        fmu.setFloat64([_vr(md, "b1")], [1.0])  # a state cannot be set in step mode
    assert "fmi3SetFloat64: Variable b1" in messages[-1][1]
    fmu.setFloat64([_vr(md, "drag_cubic_2")], [-100.0])  # a tunable parameter can
    with pytest.raises(FMICallException):
        fmu.enterConfigurationMode()
    assert "Not supported" in messages[-1][1]
    fmu.doStep(1.0, 0.1)
    assert fmu.getFloat64([_vr(md, "time")]) == [pytest.approx(1.1)]
    fmu.terminate()
    fmu.freeInstance()
    me = FMU3Model(guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName="m3")
    me.instantiate(logMessage=log)
    me.enterInitializationMode()
    me.exitInitializationMode()
    with pytest.raises(FMICallException):  # continuous states only in continuous-time mode
        me.setContinuousStates((ctypes.c_double * 12)(), 12)
    me.updateDiscreteStates()
    me.enterContinuousTimeMode()
    with pytest.raises(FMICallException):
        me.setContinuousStates((ctypes.c_double * 11)(), 11)
    assert "nContinuousStates = 11, expected 12" in messages[-1][1]
    me.terminate()
    me.freeInstance()


def test_fmi2_wrong_guid_is_refused(fmus, tmp_path):
    md, fmu = _slave2(fmus["fmi2"], tmp_path)
    fmu.guid = "{00000000-0000-0000-0000-000000000000}"
    log = _Log2()
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=log.callbacks)
    assert "Wrong instantiation token" in log.messages[-1][2]


@pytest.mark.parametrize("key", ["fmi2", "fmi3"])
def test_fmu_state_get_set_and_serialize_restore_exactly(fmus, key, tmp_path):
    md = read_model_description(str(fmus[key]))
    unzip = extract(str(fmus[key]), str(tmp_path / "x"))
    vr_in = [_vr(md, n) for n in THRUSTER_NAMES]
    vr_x = [_vr(md, n) for n in STATE_NAMES]
    if key == "fmi2":
        from fmpy.fmi2 import FMU2Slave

        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName="s")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        get, put = fmu.getReal, fmu.setReal
        get_state, set_state, ser, deser = (
            fmu.getFMUstate,
            fmu.setFMUstate,
            fmu.serializeFMUstate,
            fmu.deSerializeFMUstate,
        )
        step = lambda t, h: fmu.doStep(t, h)  # noqa: E731
    else:
        from fmpy.fmi3 import FMU3Slave

        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName="s")
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        get, put = fmu.getFloat64, fmu.setFloat64
        get_state, set_state, ser, deser = (
            fmu.getFMUState,
            fmu.setFMUState,
            fmu.serializeFMUState,
            fmu.deserializeFMUState,
        )
        step = lambda t, h: fmu.doStep(t, h)  # noqa: E731

    def run(t0, t1, volts):
        put(vr_in, list(volts))
        t = t0
        while t < t1 - 1e-9:
            step(t, 0.05)
            t += 0.05
        return np.array(get(vr_x))

    run(0.0, 2.0, [3, 3, -3, -3, -4, -4, -4, -4])
    saved = get_state()
    blob = ser(saved)
    x_a = run(2.0, 4.0, [4, -2, 4, -2, -1, -1, 1, 1])
    set_state(saved)
    x_b = run(2.0, 4.0, [4, -2, 4, -2, -1, -1, 1, 1])
    restored = deser(blob)
    set_state(restored)
    x_c = run(2.0, 4.0, [4, -2, 4, -2, -1, -1, 1, 1])
    assert np.linalg.norm(x_a[:3]) > 0.1
    assert np.array_equal(x_a, x_b) and np.array_equal(x_a, x_c)
    with pytest.raises(Exception):  # a corrupted blob is refused
        deser(b"\0" * len(blob))
    fmu.terminate()
    fmu.freeInstance()


def test_singular_pitch_is_an_error_with_a_message(fmus, capsys):
    with pytest.raises(Exception):
        simulate_fmu(
            str(fmus["fmi3"]), fmi_type="ModelExchange", stop_time=1.0, start_values={"theta": np.pi / 2}
        )
    assert "Euler-angle singularity" in capsys.readouterr().out


@pytest.mark.slow
def test_fmu_kind_me_refuses_co_simulation(tmp_path, table2, capsys):
    path = export_fmu(table2, tmp_path / "me.fmu", fmi_version=3, kind="me", inputs="forces").path
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.coSimulation is None and md.modelExchange is not None
    with pytest.raises(Exception):
        simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=0.1)
    res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=1.0, start_values={"phi_nu1": 8.0})
    assert res["nu1"][-1] > 0.01


# -- bad input -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw,match",
    [
        ({"inputs": "volts"}, r"unknown `inputs` 'volts'.*thrusters, forces"),
        ({"kind": "hybrid"}, r"unknown `kind`.*me, cs, both"),
        ({"fmi_version": 1}, r"unknown `fmi_version`"),
        ({"integrator_step_s": 0.0}, r"integrator_step_s"),
    ],
)
def test_bad_arguments(tmp_path, table2, kw, match):
    with pytest.raises(ValueError, match=match):
        export_fmu(table2, tmp_path / "x.fmu", **kw)
    assert not list(tmp_path.iterdir())


def test_failed_compile_leaves_nothing_and_shows_the_compiler_message(tmp_path, table2):
    cc = tmp_path / "broken-cc"
    cc.write_text("#!/bin/sh\necho 'model.c:1:1: error: simulated compiler failure' >&2\nexit 1\n")
    cc.chmod(0o755)
    out = tmp_path / "out" / "odin.fmu"
    with pytest.raises(FmuBuildError, match="simulated compiler failure") as exc:
        export_fmu(table2, out, cc=str(cc))
    assert "error: simulated compiler failure" in exc.value.compiler_output
    assert not out.exists()
    assert not out.parent.exists() or not list(out.parent.iterdir())  # no temporary file left either
    with pytest.raises(FmuBuildError, match="not found"):
        export_fmu(table2, out, cc=str(tmp_path / "no-such-compiler"))
    assert shutil.which("gcc")


@pytest.mark.slow
def test_fmu_file_gets_the_users_umask(tmp_path, table2):
    old = os.umask(0o022)
    try:
        path = export_fmu(table2, tmp_path / "odin.fmu", fmi_version=2, kind="me", inputs="forces").path
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
