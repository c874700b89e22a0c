"""Thruster maps with knots from the data and a dead band (odin_id.thrusters, params, identification.layout).

Truths: the packaged Table 2 file read with plain tomllib and interpolated with np.interp (a file without
the new keys); maps written and read back; and a vehicle whose thrusters follow a smooth power law past a
0.4 V dead band (not piecewise linear on any knots the fit uses), simulated in the test.
"""

import tomllib

import _idsim
import numpy as np
import pandas as pd
import pytest

from odin_id.identification.layout import auto_knots, reknot_params, thruster_knots
from odin_id.params import THRUSTER_NAMES, ThrusterMap, default_params_path, load_params, save_params
from odin_id.planning.schedule import VOLT_COLUMNS, map_extrapolation
from odin_id.thrusters import map_deadband, resample_map, thrust_from_volts, volts_from_thrust

TRUE_DEADBAND_V = 0.4


def power_law(v, d=TRUE_DEADBAND_V, forward=1.0, reverse=0.9, exponent=1.35):
    """A smooth thruster curve: 0 inside the dead band, then k (|V| - d)^e, forward and reverse apart."""
    a = np.clip(np.abs(v) - d, 0.0, None) ** exponent
    return np.where(v > 0, forward * a, -reverse * a)


def power_law_params(base):
    """Table 2 with every map replaced by the power law sampled every 0.1 V (fine enough to be the curve)."""
    v = np.round(np.concatenate([np.arange(-6.0, -0.39, 0.1), np.arange(0.4, 6.01, 0.1)]), 4)
    maps = []
    for i, t in enumerate(base.thrusters):
        fwd, rev = (1.0, 0.9) if i < 4 else (0.9, 1.6)
        maps.append(
            ThrusterMap(t.name, tuple(v), tuple(power_law(v, forward=fwd, reverse=rev)), TRUE_DEADBAND_V)
        )
    return base.replace(thrusters=tuple(maps), name="power-law-truth")


def low_and_high_levels(seconds, seed, level=1.0, quiet_axes=()):
    """Held random voltages, half of them below 1.5 V (so the dead band's edge is driven), on the loop grid."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, _idsim.LOOP_DT)
    V = np.zeros((t.size, 8))
    k = int(1.0 / _idsim.LOOP_DT)
    while k < t.size:
        hold = int(rng.uniform(0.6, 2.0) / _idsim.LOOP_DT)
        mag = np.where(rng.uniform(size=8) < 0.5, rng.uniform(0.0, 1.5, 8), rng.uniform(1.5, 5.0, 8))
        v = mag * rng.choice([-1.0, 1.0], 8)
        v[4:] *= 0.7
        V[k : k + hold] = v
        k += hold
    return t, V


def test_a_file_without_the_new_keys_gives_identical_thrust(table2, rng):
    """Table 2 read with tomllib + np.interp (no odin_id code) = thrust_from_volts, bit for bit."""
    raw = tomllib.loads(default_params_path().read_text())["thrusters"]
    assert all("deadband_V" not in raw[n] for n in THRUSTER_NAMES)
    V = rng.uniform(-6, 6, (400, 8))
    V[:50] = rng.uniform(-0.6, 0.6, (50, 8))  # in and around the dead band
    ref = np.column_stack(
        [np.interp(V[:, i], raw[n]["volts"], raw[n]["newtons"]) for i, n in enumerate(THRUSTER_NAMES)]
    )
    assert np.array_equal(thrust_from_volts(V, table2), ref)
    assert all(t.deadband_V is None for t in table2.thrusters)
    assert [map_deadband(t) for t in table2.thrusters] == [0.5] * 8
    assert "deadband_V" not in table2.to_dict()["thrusters"]["h1"]


def test_deadband_round_trips_and_is_checked(table2, tmp_path):
    m = resample_map(table2.thrusters[0], [-4.0, -2.0, -0.5, 2.0, 4.0], deadband_V=0.3)
    assert m.volts == (-4.0, -2.0, -0.5, -0.3, 0.3, 2.0, 4.0) and m.deadband_V == 0.3
    # re-sampled: the old map's thrust at the new knots (its 0 N at -0.5 V stays 0 N)
    assert m.newtons[:3] == (
        float(np.interp(-4.0, table2.thrusters[0].volts, table2.thrusters[0].newtons)),
        -1.9,
        0.0,
    )
    p = table2.replace(thrusters=(m,) + table2.thrusters[1:])
    save_params(p, tmp_path / "p.toml")
    text = (tmp_path / "p.toml").read_text()
    assert "deadband_V = 0.3" in text
    q = load_params(tmp_path / "p.toml")
    assert q == p and q.sha256 == p.sha256 != table2.sha256
    V = np.linspace(-0.3, 0.3, 61)
    g = thrust_from_volts(np.column_stack([V] * 8), q)[:, 0]
    assert np.all(g == 0.0)
    assert thrust_from_volts(np.full(8, 0.31), q)[0] > 0
    # a dead band whose edges are not knots at 0 N is refused, naming the key
    bad = text.replace("deadband_V = 0.3", "deadband_V = 0.4")
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(ValueError, match=r"thrusters\.h1\.deadband_V.*-0\.4 and \+0\.4"):
        load_params(tmp_path / "bad.toml")
    (tmp_path / "bad2.toml").write_text(text.replace("deadband_V = 0.3", 'deadband_V = "x"'))
    with pytest.raises(ValueError, match=r"thrusters\.h1\.deadband_V.*number"):
        load_params(tmp_path / "bad2.toml")


def test_inverse_map_follows_the_deadband(table2):
    p = reknot_params(table2, [None] * 8, [0.25] * 8)
    assert all(t.volts[3:5] == (-0.25, 0.25) for t in p.thrusters)
    g = np.array([0.0, 0.5, -0.5, 2.0, 0.0, 1.0, -1.0, 3.0])
    v = volts_from_thrust(g, p)
    np.testing.assert_allclose(thrust_from_volts(v, p), g, atol=1e-12)
    # the map now rises from 0 N at 0.25 V to 2.3 N at 2 V (Table 2's next knot)
    assert (
        v[0] == 0.0
        and v[1] == pytest.approx(0.25 + 1.75 * 0.5 / 2.3)
        and v[2] == pytest.approx(-0.25 - 1.75 * 0.5 / 1.9)
    )


def test_knot_specs(table2):
    cmds = [(np.arange(3) * 0.03, np.zeros((3, 8)))]
    k = thruster_knots("-4,-2,-0.5,0.5,2,4", table2, cmds)
    assert all(np.array_equal(x[0], [-4, -2, 2, 4]) and x[1] == 0.5 for x in k)
    k = thruster_knots("h=-5,-2,-0.3,0.3,2,5; v2=-3,-1,-0.6,0.6,1,3", table2, cmds)
    assert k[0][1] == pytest.approx(0.3) and k[5][1] == pytest.approx(0.6) and k[4] is None
    p = reknot_params(table2, k)
    assert p.thrusters[0].volts == (-5.0, -2.0, -0.3, 0.3, 2.0, 5.0) and p.thrusters[4] == table2.thrusters[4]
    for spec, match in (
        ("-4,-2,x,2", "comma-separated list"),
        ("-4,-2,2,1,4", "strictly increasing"),
        ("-1,1,2", "two negative and two positive"),
        ("h9=auto", "unknown thruster 'h9'"),
    ):
        with pytest.raises(ValueError, match=match):
            thruster_knots(spec, table2, cmds)


def test_auto_knots_sit_on_the_commanded_levels(table2):
    """Commands at 1, 2, 3 V (3 s each) and -2.5 V (1 s): knots on those levels, the end knot kept."""
    levels = [1.0, 2.0, 3.0, -2.5]
    v = np.repeat(levels, [100, 100, 100, 34])
    k = auto_knots(table2.thrusters[0], [(v, np.full(v.size, 0.03))])
    assert list(k) == [-5.0, -2.5, 1.0, 2.0, 3.0, 5.0]
    # a side with less than a second of commands keeps the params file's knots
    k = auto_knots(table2.thrusters[0], [(v[:330], np.full(330, 0.03))])
    assert list(k[k < 0]) == [-5.0, -3.5, -2.0]


def test_schedule_beyond_the_fitted_range_is_listed(table2):
    p = table2.replace(fit={"voltage_range_V": {n: [-3.0, 3.0] for n in THRUSTER_NAMES}})
    sched = pd.DataFrame({c: np.linspace(-1.0, 1.0, 5) for c in VOLT_COLUMNS})
    assert map_extrapolation(sched, p) == []
    sched["v2_V"] = [0.0, 1.0, 3.5, 1.0, -0.2]
    assert map_extrapolation(sched, p) == [("v2", (-0.2, 3.5), (-3.0, 3.0))]
    assert map_extrapolation(sched, table2) == []  # no [fit] range: not checked


@pytest.fixture(scope="module")
def power_law_run(monkeypatch_module):
    base = load_params()
    truth = power_law_params(base)
    monkeypatch_module.setattr(_idsim, "excitation_volts", low_and_high_levels)
    r = _idsim.make_run(90.0, 3, params=truth)
    return truth, _idsim.fit_run(r, "powerlaw")


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


def _map_error(fitted, truth):
    """RMS over all knots of (fitted map - truth curve) at the fitted knots [N]."""
    e = [
        np.array(t.newtons) - np.interp(t.volts, tt.volts, tt.newtons)
        for t, tt in zip(fitted.thrusters, truth.thrusters)
    ]
    return float(np.sqrt(np.mean(np.concatenate(e) ** 2)))


@pytest.mark.slow
def test_knots_from_data_and_deadband_fit_a_power_law_thruster(power_law_run):
    """Stage 1 on a power-law truth: auto knots + fitted dead band beat Table 2's knots at the knots, and
    a dead band started 0.5 V too wide moves back to the truth.

    Stated tolerance: 0.3 V for every thruster whose dead band the runs determine (a piecewise-linear map
    of a convex curve has its best dead band somewhat above the curve's own), at least half of them
    determined; the others keep their start and say so."""
    from odin_id.identification import identify

    truth, run = power_law_run
    base = load_params()
    fixed = identify([run], base, stage2=False)
    auto = identify([run], base, stage2=False, knots="auto")
    assert _map_error(auto.params, truth) < _map_error(fixed.params, truth)
    for n in THRUSTER_NAMES:
        lo, hi = auto.params.fit["voltage_range_V"][n]
        assert (lo, hi) == (
            run.volts[:, THRUSTER_NAMES.index(n)].min(),
            run.volts[:, THRUSTER_NAMES.index(n)].max(),
        )
    tab = auto.table.set_index("name")
    assert all("extrapolated" in tab.loc[n].note for n in tab.index if n in ("v1@+5V", "v1@-5V"))

    # a fixed map keeps its knots and dead band exactly
    held = identify([run], base, stage2=False, knots="auto", fix=["thrusters.h2"])
    assert held.params.thrusters[1] == base.thrusters[1] and "h2" not in held.params.fit["deadband_V"]

    wide = reknot_params(base, [None] * 8, [0.9] * 8)
    res = identify([run], wide, stage2=False, knots="auto")
    db = res.params.fit["deadband_V"]
    d = np.array([db[n]["value"] for n in THRUSTER_NAMES])
    det = np.array([db[n]["determined"] for n in THRUSTER_NAMES])
    assert det.sum() >= 4, db
    assert np.all(np.abs(d[det] - TRUE_DEADBAND_V) <= 0.3), db
    assert np.all(d[~det] == 0.9), db
    for i, n in enumerate(THRUSTER_NAMES):
        assert res.params.thrusters[i].deadband_V == d[i]
        note = res.table.set_index("name").loc[f"{n}@{d[i]:+g}V"].note
        assert ("profile of stage 1" if det[i] else "do not determine") in note


@pytest.mark.slow
def test_fmu_thrust_with_a_deadband_is_the_native_map(table2, tmp_path, rng):
    """The compiled FMU (fmpy, FMI 2 ME) with re-knotted maps and 0.4 V dead bands: its derivatives at
    random states and voltages (many in and around the dead band) = odin_id.model.rhs of thrust_from_volts."""
    import ctypes

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Model

    from odin_id.fmu import export_fmu
    from odin_id.model import rhs
    from odin_id.thrusters import control_from_volts

    knots = thruster_knots("h=-4.5,-2.5,-1,-0.4,0.4,1.2,3,4.8;v=-5,-2,-0.4,0.4,1,2.5,5", table2, [])
    p = reknot_params(table2, knots)
    assert [t.deadband_V for t in p.thrusters] == [0.4] * 8
    path = export_fmu(p, tmp_path / "db.fmu", fmi_version=2, kind="me", inputs="thrusters").path
    md = read_model_description(str(path))
    fmu = FMU2Model(
        guid=md.guid,
        unzipDirectory=extract(str(path), str(tmp_path / "x")),
        modelIdentifier="odin",
        instanceName="d",
    )
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.newDiscreteStates()
    fmu.enterContinuousTimeMode()
    worst = 0.0
    for k in range(200):
        x = rng.normal(0, 0.3, 12)
        x[4] = rng.uniform(-1.0, 1.0)
        volts = rng.uniform(-0.6, 0.6, 8) if k % 2 else rng.uniform(-6, 6, 8)
        fmu.setContinuousStates((ctypes.c_double * 12)(*x), 12)
        fmu.setReal([vr[n] for n in THRUSTER_NAMES], list(volts))
        buf = (ctypes.c_double * 12)()
        fmu.getDerivatives(buf, 12)
        ref = rhs(x, control_from_volts(volts, p), p)
        worst = max(worst, np.max(np.abs(np.array(buf) - ref) / (1.0 + np.abs(ref))))
    assert worst < 1e-12
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.slow
def test_replan_warns_when_its_schedule_leaves_the_fitted_voltages(tmp_path, table2):
    """A refit whose runs only reached +-1 V: the replanned 1.5 m surge needs more; the warning names the
    thrusters, and the schedule's own voltages (read back from schedule.csv) are indeed beyond +-1 V."""
    from odin_id.planning.plan import write_plan
    from odin_id.planning.pure import solve_pure
    from odin_id.runs import PoolGeometry, write_experiment
    from odin_id.stages.replan import replan_run

    pure = solve_pure(table2, np.zeros(12), np.r_[1.5, 0.0, 0.0, np.zeros(9)], ramp_s=0.9)
    write_plan(pure.plan, tmp_path / "plan.json")
    write_experiment(tmp_path, name="extrapolated", pool=PoolGeometry(25.0, 16.0, 5.0), plan="plan.json")
    refit = table2.replace(fit={"voltage_range_V": {n: [-1.0, 1.0] for n in THRUSTER_NAMES}})
    save_params(refit, tmp_path / "refit.toml")
    res = replan_run(tmp_path, params_path=tmp_path / "refit.toml", method="stpp", switches=2, starts=2)
    assert res.success, res.message
    sched = pd.read_csv(res.schedule_path)
    beyond = [n for n, c in zip(THRUSTER_NAMES, VOLT_COLUMNS) if np.abs(sched[c]).max() > 1.0]
    warn = [w for w in res.warnings if w["code"] == "map-extrapolated"]
    assert beyond and len(warn) == 1
    assert all(f"{n} " in warn[0]["message"] for n in beyond)
