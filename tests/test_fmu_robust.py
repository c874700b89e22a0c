"""FMU robustness (issue #18): what the FMU refuses, and that it refuses exactly what it should.

Huge inputs are compared with the native simulator on an implicit integrator (odin_id.simulation,
Radau and CVODES: an independent code path, stable on the stiff cubic drag); the parameter rules with
VehicleParams' own validation on the same values; foreign FMU states with states of other exported
FMUs; the refusals of `odin check-fmu` with files that are not FMUs. fmpy drives every FMU.
"""

import ctypes
import os
import stat
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException

from odin_id.cli.main import main
from odin_id.controls import sampled_control
from odin_id.fmu import export_fmu
from odin_id.fmu.check import fmpy_input_table
from odin_id.fmu.sources import MAX_SUBSTEPS, STATE_BOUNDS
from odin_id.model import CONTROL_NAMES, STATE_NAMES
from odin_id.params import MODEL_PARAM_NAMES
from odin_id.simulation import simulate

UMASK = 0o027


@pytest.fixture(scope="module")
def fmus(tmp_path_factory, table2):
    """FMI 2 (ME + CS) with force inputs and with thruster inputs, FMI 3 CS with force inputs; written
    under the umask UMASK."""
    d = tmp_path_factory.mktemp("robust")
    old = os.umask(UMASK)
    try:
        out = {
            key: export_fmu(table2, d / f"{key}.fmu", fmi_version=fmi, kind=kind, inputs=inputs).path
            for key, fmi, kind, inputs in (
                ("forces2", 2, "both", "forces"),
                ("thrusters2", 2, "both", "thrusters"),
                ("forces3", 3, "cs", "forces"),
            )
        }
    finally:
        os.umask(old)
    return out


class _Log:
    """Log messages of an FMI 2 or FMI 3 instance: (status, message)."""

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
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def _log2(self, env, name, status, category, message):
        self.messages.append((status, message.decode()))

    def log3(self, env, status, category, message):
        self.messages.append((status, message.decode()))

    @property
    def last(self):
        return self.messages[-1][1] if self.messages else ""


class _Instance:
    """One initialized co-simulation instance (FMI 2 or 3) in step mode, with a uniform get/set/step."""

    def __init__(self, path, tmp_path, name="i", start=None):
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        unzip = extract(str(path), str(tmp_path / f"x_{name}"))
        self.log = _Log()
        self.fmi3 = md.fmiVersion.startswith("3")
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(
                guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName=name
            )
            self.fmu.instantiate(logMessage=self.log.log3)
        else:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(
                guid=md.guid, unzipDirectory=unzip, modelIdentifier="odin", instanceName=name
            )
            self.fmu.instantiate(callbacks=self.log.callbacks)
            self.fmu.setupExperiment(startTime=0.0)
        if start:
            self.set(start)
        self.initialize()

    def initialize(self):
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, values):
        put = self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal
        put([self.vr[n] for n in values], [float(v) for v in values.values()])

    def get(self, names):
        get = self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal
        return np.array(get([self.vr[n] for n in names]))

    def step(self, t, h):
        self.fmu.doStep(t, h)

    def get_state(self):
        return self.fmu.getFMUState() if self.fmi3 else self.fmu.getFMUstate()

    def set_state(self, state):
        return self.fmu.setFMUState(state) if self.fmi3 else self.fmu.setFMUstate(state)

    def free(self):
        self.fmu.freeInstance()


def _force_table(u, t_end):
    return fmpy_input_table([0.0], np.atleast_2d(u), CONTROL_NAMES, t_end)


def _native(u, t_end, t_eval, method="Radau"):
    return simulate(
        sampled_control([0.0], np.atleast_2d(u), t_end=t_end),
        t_eval=t_eval,
        method=method,
        rtol=1e-9,
        atol=1e-10,
    )


# -- 1. huge inputs: integrated correctly, or refused ---------------------------------------------------
@pytest.mark.parametrize("key", ["forces2", "forces3"])
@pytest.mark.parametrize("step", [0.01, 0.1])
def test_huge_force_co_simulation_follows_the_implicit_native_solution(fmus, key, step):
    """1e9 N surge: cubic drag makes the system stiff (|lambda| ~ 1.5e5 /s), far beyond fixed RK4 at 10 ms;
    the error-controlled sub-steps follow Radau (and CVODES) on the native model."""
    u = np.zeros(6)
    u[0] = 1e9
    res = simulate_fmu(
        str(fmus[key]),
        fmi_type="CoSimulation",
        stop_time=0.2,
        input=_force_table(u, 0.2),
        output=list(STATE_NAMES),
        output_interval=step,
    )
    t = np.asarray(res["time"], float)
    x = np.column_stack([res[n] for n in STATE_NAMES])
    assert t.size == round(0.2 / step) + 1 and np.all(np.isfinite(x))
    for method in ("Radau", "cvodes"):
        native = _native(u, 0.2, t, method)
        scale = np.maximum(1.0, np.max(np.abs(native.x), axis=0))
        err = np.max(np.abs(x - native.x), axis=0) / scale
        assert np.all(err <= 1e-5), (method, dict(zip(STATE_NAMES, err)))
    assert native.x[-1, 6] > 100.0  # the run reaches the ~104 m/s terminal surge velocity


@pytest.mark.parametrize("key", ["forces2", "forces3"])
def test_force_driving_the_state_out_of_range_is_refused_and_changes_nothing(fmus, key, tmp_path):
    """1e13 N: the native solution passes |nu1| = 1000 m/s within the first 10 ms; the FMU returns Error
    with a message naming the state, and keeps the state and time of the step's start."""
    u = np.zeros(6)
    u[0] = 1e13
    native = _native(u, 0.01, [0.0, 0.01])
    assert native.x[-1, 6] > STATE_BOUNDS["m/s"]
    inst = _Instance(fmus[key], tmp_path, start=dict(zip(CONTROL_NAMES, u)))
    with pytest.raises(FMICallException):
        inst.step(0.0, 0.01)
    assert "state nu1" in inst.log.last and "beyond the model's range" in inst.log.last
    assert inst.log.messages[-1][0] == 3  # Error
    assert np.array_equal(inst.get(STATE_NAMES), np.zeros(12))
    inst.free()


def test_co_simulation_into_the_pitch_singularity_is_refused_like_the_native_model(fmus, capsys):
    """theta = 1.5 rad pitching up at 30 rad/s: the native simulator refuses the run (theta reaches pi/2);
    the FMU's sub-steps shrink at the singularity and doStep returns Error naming it."""
    x0 = {"theta": 1.5, "Omega2": 30.0}
    start = np.array([x0.get(n, 0.0) for n in STATE_NAMES])
    with pytest.raises(ValueError, match="pi/2"):
        simulate(sampled_control([0.0], np.zeros((1, 6)), t_end=0.1), x0=start)
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        simulate_fmu(str(fmus["forces2"]), fmi_type="CoSimulation", stop_time=0.1, start_values=x0)
    out = capsys.readouterr().out
    assert "Euler-angle singularity" in out and "RK4 sub-step fell below" in out


# -- 2. parameters: the rules of VehicleParams --------------------------------------------------------
def _params_accept(table2, name, value):
    vec = table2.to_vector()
    vec[MODEL_PARAM_NAMES.index(name)] = value
    try:
        table2.with_vector(vec)
    except ValueError:
        return False
    return True


def _fmu_accepts(inst, values):
    try:
        inst.set(values)
    except FMICallException:
        return False
    return True


CANDIDATES = (-1000.0, -5.0, -1e-9, 0.0, 1e-9, 5.0)


@pytest.mark.parametrize("key", ["thrusters2", "forces3"])
def test_model_parameters_are_refused_exactly_as_by_vehicle_params(fmus, key, table2, tmp_path):
    """Every model parameter at values around its sign boundary, set between steps: the FMU accepts a
    value iff VehicleParams.with_vector does; a refused value is logged with the parameter and the rule,
    and the parameter keeps its value."""
    inst = _Instance(fmus[key], tmp_path)
    original = dict(zip(MODEL_PARAM_NAMES, table2.to_vector()))
    refused = 0
    for name in MODEL_PARAM_NAMES:
        for value in CANDIDATES:
            want = _params_accept(table2, name, value)
            assert _fmu_accepts(inst, {name: value}) == want, (name, value)
            if not want:
                refused += 1
                assert f"Parameter {name} = {value:g} must be" in inst.log.last
                assert inst.get([name])[0] == original[name]
            inst.set({name: original[name]})
    assert refused > 50  # the candidates do cross the boundaries
    inst.step(0.0, 0.01)  # the instance is still usable
    inst.free()


def test_bad_parameters_are_refused_before_initialization_too(fmus, capsys):
    """m = -5 and Mf_1 = -1000 (m + Mf_1 < 0), the issue's cases, through fmpy's simulate_fmu."""
    for name, value in (("m", -5.0), ("Mf_1", -1000.0)):
        with pytest.raises(FMICallException):
            simulate_fmu(
                str(fmus["forces2"]), fmi_type="CoSimulation", stop_time=0.1, start_values={name: value}
            )
        out = capsys.readouterr().out
        assert f"Parameter {name} = {value:g} must be" in out


def test_thruster_maps_are_refused_exactly_as_by_vehicle_params(fmus, table2, rng, tmp_path):
    """Random eight-value maps for h3 set in one call between steps: accepted iff
    VehicleParams.with_thruster_newtons accepts them; a refused map is rolled back whole."""
    inst = _Instance(fmus["thrusters2"], tmp_path)
    names = [f"thrust_h3_{j + 1}" for j in range(8)]
    original = inst.get(names)
    outcomes = []
    for _ in range(60):
        new = rng.normal(0.0, 5.0, 8)
        if rng.random() < 0.5:
            new = np.sort(new)
        newtons = [list(n) for n in table2.thruster_newtons]
        newtons[2] = list(new)
        try:
            table2.with_thruster_newtons(newtons)
            want = True
        except ValueError:
            want = False
        got = _fmu_accepts(inst, dict(zip(names, new)))
        assert got == want, new
        outcomes.append(got)
        if got:
            inst.set(dict(zip(names, original)))
        else:
            assert "thruster h3" in inst.log.last and "VehicleParams" in inst.log.last
            assert np.array_equal(inst.get(names), original)
    assert 5 < sum(outcomes) < 55  # both outcomes occur
    inst.free()


def test_thruster_map_broken_during_initialization_is_refused_at_its_end(fmus, table2, tmp_path):
    """One value at a time a map may pass through non-monotonic shapes during initialization; the map as
    a whole is checked by fmi2ExitInitializationMode."""
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmus["thrusters2"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log = _Log()
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmus["thrusters2"]), str(tmp_path / "x")),
        modelIdentifier="odin",
    )
    fmu.instantiate(callbacks=log.callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["thrust_v2_7"]], [-1.0])  # below thrust_v2_6 = 2.4
    with pytest.raises(ValueError, match="non-decreasing"):
        newtons = [list(n) for n in table2.thruster_newtons]
        newtons[5][6] = -1.0
        table2.with_thruster_newtons(newtons)
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert "fmi2ExitInitializationMode" in log.last and "thrust_v2_7 = -1 < thrust_v2_6 = 2.4" in log.last
    fmu.setReal([vr["thrust_v2_7"]], [5.1])  # repaired: initialization can end
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.01)
    fmu.freeInstance()


# -- 3. communication steps too long for the sub-step limit --------------------------------------------
@pytest.mark.parametrize("key", ["forces2", "forces3"])
def test_huge_communication_step_is_refused_and_long_ones_are_integrated(fmus, key, tmp_path):
    """1e21 s (1e23 sub-steps: an overflow before) and 2e4 s (2e6 sub-steps of 10 ms) are over the limit of
    MAX_SUBSTEPS and refused with a message; one 100 s step (1e4 sub-steps) matches DOP853 on the native
    model."""
    assert 1e4 < MAX_SUBSTEPS < 2e6
    for h in (1e21, 2e4):
        inst = _Instance(fmus[key], tmp_path, name=f"h{h:g}")
        with pytest.raises(FMICallException):
            inst.step(0.0, h)
        assert f"more than the limit of {MAX_SUBSTEPS} per communication step" in inst.log.last
        assert np.array_equal(inst.get(STATE_NAMES), np.zeros(12))
        inst.free()
    x0 = {"phi": 0.1, "theta": -0.05, "nu1": 0.2}
    inst = _Instance(fmus[key], tmp_path, name="long", start=x0)
    inst.step(0.0, 100.0)
    x = inst.get(STATE_NAMES)
    inst.free()
    start = np.array([x0.get(n, 0.0) for n in STATE_NAMES])
    native = simulate(sampled_control([0.0], np.zeros((1, 6)), t_end=100.0), x0=start, t_eval=[100.0])
    assert np.max(np.abs(x - native.x[-1])) <= 1e-4
    assert np.max(np.abs(native.x[-1] - start)) > 0.05  # the state does move over the step


# -- 4. FMU states of other FMUs ----------------------------------------------------------------------
def test_fmu_state_of_another_fmu_is_refused(fmus, tmp_path):
    """States of a thruster-input FMU (a larger snapshot) and of an FMI 3 FMU (the same size, another
    instantiation token) are refused by the FMI 2 force-input FMU, in set, get (reuse) and free; a state
    of another instance of the same FMU is accepted."""
    forces2 = _Instance(fmus["forces2"], tmp_path, name="f2", start={"phi_nu1": 8.0})
    forces2.step(0.0, 0.5)
    own = forces2.get_state()
    other = _Instance(fmus["thrusters2"], tmp_path, name="t2")
    fmi3 = _Instance(fmus["forces3"], tmp_path, name="f3")
    for inst, text in ((other, "not made by this FMU"), (fmi3, "made by another ODIN FMU")):
        foreign = inst.get_state()
        with pytest.raises(FMICallException):
            forces2.set_state(foreign)
        assert text in forces2.log.last
        with pytest.raises(FMICallException):
            _get_state_into(forces2, foreign)
        assert text in forces2.log.last
        status = forces2.fmu.dll.fmi2FreeFMUstate(
            ctypes.c_void_p(forces2.fmu.component), ctypes.byref(ctypes.c_void_p(foreign.value))
        )
        assert status == 3 and text in forces2.log.last
    blob = fmi3.fmu.serializeFMUState(fmi3.get_state())
    with pytest.raises(FMICallException):
        forces2.fmu.deSerializeFMUstate(blob)
    assert "made by another ODIN FMU" in forces2.log.last
    # garbage that is not an FMU state at all: refused after reading its first 8 bytes
    junk = (ctypes.c_uint32 * 2)(0xDEADBEEF, 8)
    with pytest.raises(FMICallException):
        forces2.set_state(ctypes.cast(junk, ctypes.c_void_p))
    assert "not made by this FMU" in forces2.log.last
    # the same FMU, another instance: accepted
    twin = _Instance(fmus["forces2"], tmp_path, name="f2b")
    twin.set_state(own)
    assert np.array_equal(twin.get(STATE_NAMES), forces2.get(STATE_NAMES))
    assert twin.get(["nu1"])[0] > 0.0
    for inst in (forces2, other, fmi3, twin):
        inst.free()


def _get_state_into(inst, state):
    """fmi2GetFMUstate with a given (to be reused) state."""
    ptr = ctypes.c_void_p(state.value)
    status = inst.fmu.dll.fmi2GetFMUstate(ctypes.c_void_p(inst.fmu.component), ctypes.byref(ptr))
    if status != 0:
        raise FMICallException("fmi2GetFMUstate", status)


# -- 5. the .fmu file's permissions -----------------------------------------------------------------------
def test_fmu_file_gets_the_users_umask(fmus):
    """Written under umask 027: 0640 (0666 less the umask), not a private 0600 or a fixed 0644."""
    for path in fmus.values():
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~UMASK


# -- 6. odin check-fmu on files that are not FMUs -------------------------------------------------------
def _text(path, text):
    path.write_text(text)
    return path


def _zip(path, files):
    with zipfile.ZipFile(path, "w") as zf:
        for name, text in files.items():
            zf.writestr(name, text)
    return path


@pytest.mark.parametrize(
    "make,expected",
    [
        (lambda d: _text(d / "notes.fmu", "not a zip"), "is not a zip archive"),
        (lambda d: _zip(d / "empty.fmu", {"readme.txt": "x"}), "has no modelDescription.xml"),
        (
            lambda d: _zip(d / "broken.fmu", {"modelDescription.xml": "<fmiModelDescription"}),
            "cannot be read",
        ),
        (lambda d: d, "is not a file"),
    ],
)
def test_check_fmu_on_a_file_that_is_not_an_fmu_is_one_clear_line(tmp_path, capsys, make, expected):
    path = make(tmp_path)
    assert main(["check-fmu", str(path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err
    assert str(path) in lines[0] and expected in lines[0] and "expected an FMU" in lines[0]
