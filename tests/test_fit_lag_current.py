"""Thruster lag and pool current in the model, the simulation, the schedules and the fit.

Independent truths: the mismatched truth of ``odin synth --truth-model`` (odin_id.synthesis.mismatch, its
own ODE integration of the lagged thrusts, DOP853), the analytic first-order step response, and synthetic
runs with a known current or lag (the fits)."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from odin_id.controls import sampled_control, thruster_voltage_control
from odin_id.identification.layout import control_basis
from odin_id.params import load_params, params_from_dict, save_params
from odin_id.synthesis.mismatch import draw_mismatch, parse_truth_model, simulate_mismatch_truth
from odin_id.thrusters import control_from_volts, lag_filter, lag_times, thrusts_to_control

TAUS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.08, 0.12)


def _lagged(params, taus):
    maps = tuple(dataclasses.replace(t, lag_s=x) for t, x in zip(params.thrusters, taus))
    return params.replace(thrusters=maps)


def _mismatch_truth(table2, seconds=3.0):
    """Truth with the given per-thruster lags driven by random held voltages (33 Hz)."""
    mm = dataclasses.replace(draw_mismatch(parse_truth_model("lag=0.1"), table2, 0), lag_s=TAUS)
    rng = np.random.default_rng(4)
    levels = rng.uniform(-5, 5, (200, 8))

    def commander(t, x):
        return levels[int(t / 0.3 + 1e-9)]  # a new level every 0.3 s, held over 10 periods

    return simulate_mismatch_truth(commander, table2, mm, np.zeros(12), seconds)


def test_lag_filter_is_the_step_response():
    """One step from rest: y = x (1 - exp(-t / tau)) at the step ends; the mean over a step is the
    integral of that curve over the step divided by its length."""
    tau, h = 0.2, np.full(10, 0.03)
    x = np.ones((10, 1))
    y, mean = lag_filter(x, h, tau, start=np.zeros(1))
    t = np.arange(11) * 0.03
    assert np.allclose(y[:, 0], 1 - np.exp(-t / tau), atol=1e-14)
    exact = 1 - tau * (np.exp(-t[:-1] / tau) - np.exp(-t[1:] / tau)) / 0.03
    assert np.allclose(mean[:, 0], exact, atol=1e-14)
    y0, m0 = lag_filter(x, h, 0.0)  # no lag
    assert np.array_equal(y0[1:], x) and np.array_equal(m0, x)


def test_lagged_basis_and_signal_equal_the_mismatch_truth_thrust(table2):
    """The lagged hat basis (the fit) and the lagged voltage signal (the simulation) give the thrust that
    the mismatched truth integrates as ODE states, at every 10 ms output of the truth."""
    truth = _mismatch_truth(table2)
    p = _lagged(table2, TAUS)
    t_cmd, V = truth.command_t, truth.volts
    g = lag_times(
        t_cmd,
        np.asarray([np.interp(V[:, i], m.volts, m.newtons) for i, m in enumerate(p.thrusters)]).T,
        np.array(TAUS),
        truth.t,
    )
    assert np.max(np.abs(g - truth.thrust)) < 1e-6 * np.max(np.abs(truth.thrust))
    # the basis at the command times (start values of each step)
    M = control_basis(V, p, h=np.diff(np.append(t_cmd, t_cmd[-1] + 0.03)), at="start")
    u_fit = M @ np.concatenate(p.thruster_newtons)
    at_cmd = np.searchsorted(truth.t, t_cmd - 1e-9)
    u_true = thrusts_to_control(truth.thrust[at_cmd], p)
    assert np.max(np.abs(u_fit - u_true)) < 1e-6 * np.max(np.abs(u_true))
    # the simulation's signal
    sig = thruster_voltage_control(t_cmd, V, p, t_end=truth.t[-1])
    u_sig = np.array([sig(t) for t in truth.t[:-1]])
    u_truth = thrusts_to_control(truth.thrust[:-1], p)
    scale = np.max(np.abs(u_truth))
    assert np.max(np.abs(u_sig - u_truth)) < 3e-3 * scale  # linear between sub-knots of tau / 10
    assert np.max(np.abs(u_sig[::3] - u_truth[::3])) < 1e-6 * scale  # exact at the command times


def test_params_without_lag_keys_behave_as_before(table2, tmp_path):
    """The packaged Table 2 file has no lag: no key is written, the basis and the voltage signal are the
    unlagged ones bit for bit; lag_s = 0 is the same model; lag_s round-trips through params.toml."""
    assert all(t.lag_s is None for t in table2.thrusters)
    assert "lag_s" not in table2.to_dict()["thrusters"]["h1"]
    rng = np.random.default_rng(1)
    V = rng.uniform(-6, 6, (40, 8))
    t = np.arange(40) * 0.03
    assert np.array_equal(control_basis(V, table2, h=np.full(40, 0.03)), control_basis(V, table2))
    a = thruster_voltage_control(t, V, table2, t_end=1.2)
    b = sampled_control(t, control_from_volts(V, table2), t_end=1.2)
    assert np.array_equal(a.knots, b.knots) and np.array_equal(a.u_start, b.u_start)
    zero = _lagged(table2, [0.0] * 8)
    assert np.array_equal(thruster_voltage_control(t, V, zero, t_end=1.2).u_start, b.u_start)
    p = _lagged(table2, TAUS)
    save_params(p, tmp_path / "p.toml")
    q = load_params(tmp_path / "p.toml")
    assert [m.lag_s for m in q.thrusters] == list(TAUS) and q.sha256 == p.sha256 != table2.sha256
    d = table2.to_dict()
    d["thrusters"]["v2"]["lag_s"] = -0.1
    with pytest.raises(ValueError, match=r"thrusters.v2.lag_s"):
        params_from_dict(d, "p.toml")


def test_fmu_export_refuses_a_lagged_vehicle(table2, tmp_path):
    """The FMU has no thrust states: with voltage inputs a lag would be dropped silently."""
    from odin_id.fmu import export_fmu

    with pytest.raises(ValueError, match=r"thrusters.h1.lag_s"):
        export_fmu(_lagged(table2, TAUS), tmp_path / "odin.fmu")


def test_schedule_lead_makes_the_lagged_thrust_follow_the_plan(table2):
    """g + tau dg/dt, lagged (the analytic filter), follows a smooth planned thrust."""
    from odin_id.planning.schedule import _lead

    p = _lagged(table2, TAUS)
    t = np.arange(400) * 0.03
    amp = 0.6 * min(min(-m.gmin, m.gmax) for m in p.thrusters)  # inside every map's range: no clip
    g = amp * np.sin(0.8 * t)[:, None] * np.linspace(0.5, 1.0, 8)[None, :]
    cmd = _lead(g, t, p)
    y = lag_times(t, cmd, np.array(TAUS), t)
    late = t > 2.0  # after the start transient (from rest at the first command)
    assert np.max(np.abs(y[late] - g[late])) < 0.05 * np.max(np.abs(g))
    y0 = lag_times(t, g, np.array(TAUS), t)  # without the lead: behind by ~ tau dg/dt
    assert np.max(np.abs(y0[late] - g[late])) > 0.15 * np.max(np.abs(g))


def _synth(folder, truth_model, seconds=60, seed=3):
    sys.path.insert(0, str(Path(__file__).parent))
    import _idsim

    from odin_id.stages.fuse import fuse_run

    run = _idsim.synth_run(folder, seconds, seed, truth_model=truth_model)
    fuse_run(run)
    return run


@pytest.mark.slow
@pytest.mark.timeout(1200)  # synth, fuse and a full fit: minutes on a loaded machine
def test_fit_recovers_the_pool_current(tmp_path):
    """A truth with a 2 cm/s current (drawn direction, truth.json): the fitted (cx, cy) within 1.5 mm/s and
    inside their 95 % intervals."""
    import json

    from odin_id.stages.fit import fit_runs

    run = _synth(tmp_path / "r", "current=0.02")
    true = json.loads((run / "truth.json").read_text())["truth_model"]["current"]["velocity_pool_mps"]
    res, report = fit_runs([run], load_params(), thruster_lag="none")
    tab = res.table.set_index("name")
    for k, name in enumerate(("current_x", "current_y")):
        r = tab.loc[name]
        assert abs(r.value - true[k]) < 1.5e-3
        assert r.ci_low <= true[k] <= r.ci_high
    assert report["current_mps"]["x"] == pytest.approx(tab.loc["current_x"].value)


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_lag_profile_recovers_the_drawn_time_constant(tmp_path):
    """A lag-only truth with tau = 0.2 s on every thruster: the common time constant within 0.03 s and
    inside its 95 % interval; a model truth (no lag) gives no lag."""
    from odin_id.identification.equation_error import lag_profile
    from odin_id.stages.fit import load_fit_run

    p0 = load_params()
    _, out = lag_profile([load_fit_run(_synth(tmp_path / "lag", "lag=0.2"))], p0, per_thruster=False)
    c = out["common"]
    assert c["determined"] and abs(c["lag_s"] - 0.2) < 0.03
    assert abs(c["lag_s"] - 0.2) <= 1.96 * c["se_s"] + 0.005  # (a 5 ms grid-refinement allowance)
    p, out = lag_profile([load_fit_run(_synth(tmp_path / "none", None))], p0, per_thruster=False)
    assert out["common"]["lag_s"] == 0.0 and all(t.lag_s is None for t in p.thrusters)


def test_fit_cli_refuses_a_bad_lag_option(tmp_path, capsys):
    """`odin fit --thruster-lag` takes auto, none or a time constant >= 0: anything else is one line, exit 2."""
    from odin_id.cli.main import main

    for bad in ("fast", "-0.1", "nan"):
        with pytest.raises(SystemExit) as exc:
            main(["fit", str(tmp_path), "--thruster-lag", bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--thruster-lag" in err and "time constant >= 0" in err
