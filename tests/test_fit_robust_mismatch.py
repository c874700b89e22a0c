"""The model-mismatch checks of the fit against synthetic runs whose truth is known.

Two truths, with tests/_idsim.py's excitation, sensors and noise:
- the model itself (tests/_idsim.py as it is): the checks must stay quiet;
- the same vehicle with the control of every thruster through a first-order lag of 0.3 s before the
  simulation. The estimator's model has no thruster dynamics: the lag is data it cannot represent, and
  the checks must say so, name the lag, and the robust standard errors must widen.
"""

import json

import _idsim
import numpy as np
import pytest

from odin_id.cli.main import main
from odin_id.controls import sampled_control
from odin_id.identification import identify
from odin_id.stages.fit import fit_warnings, mismatch_summary
from odin_id.thrusters import control_from_volts

SECONDS = 90.0
LAG_S = 0.3
SEED = 5  # a seed whose lagged vehicle stays under water (the depth log checks it)


def lagged_control(tau, dt=0.01):
    """A stand-in for odin_id.controls.thruster_voltage_control whose control lags the commands by a
    first-order lag of time constant `tau` (exact for the held commands, sampled every `dt`)."""

    def control(t_s, volts, params, t_end=None):
        u = control_from_volts(np.asarray(volts, float), params)
        tf = np.arange(t_s[0], t_end, dt)
        x = u[np.clip(np.searchsorted(t_s, tf, side="right") - 1, 0, len(t_s) - 1)]
        a = np.exp(-dt / tau)
        y = np.empty_like(x)
        y[0] = x[0]
        for k in range(1, len(tf)):
            y[k] = a * y[k - 1] + (1 - a) * x[k - 1]
        return sampled_control(tf, y, t_end=t_end)

    return control


def one_lagged_control(thruster, tau, dt=0.01):
    """As :func:`lagged_control`, the lag on one thruster's thrust only (index 0..7, h1..v4)."""

    def control(t_s, volts, params, t_end=None):
        V = np.asarray(volts, float)
        alone = np.zeros_like(V)
        alone[:, thruster] = V[:, thruster]
        u, uk = control_from_volts(V, params), control_from_volts(alone, params)
        tf = np.arange(t_s[0], t_end, dt)
        i = np.clip(np.searchsorted(t_s, tf, side="right") - 1, 0, len(t_s) - 1)
        a = np.exp(-dt / tau)
        y = np.empty_like(uk[i])
        y[0] = uk[i][0]
        for k in range(1, len(tf)):
            y[k] = a * y[k - 1] + (1 - a) * uk[i][k - 1]
        return sampled_control(tf, u[i] - uk[i] + y, t_end=t_end)

    return control


def lagged_run(seconds, seed, tau, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(_idsim, "thruster_voltage_control", lagged_control(tau))
        return _idsim.make_run(seconds, seed)


@pytest.mark.slow
def test_no_mismatch_on_the_models_own_truth(table2):
    """Truth = the model: every channel white enough, the parts agree, no warning; the robust se are
    close to the model-based ones (the same covariance, estimated from the residuals)."""
    r = _idsim.make_run(SECONDS, SEED)
    res = identify([_idsim.fit_run(r, "truth")], table2)
    mm = mismatch_summary(res)
    assert not mm["detected"], mm["message"]
    assert not [w for w in fit_warnings({"mismatch": mm}) if w["code"] == "model-mismatch"]
    assert set(mm["whiteness"]) >= {"video_x", "video_y", "depth", "imu_roll", "imu_pitch"}
    tab = res.table[res.table.fitted]
    ratio = (tab.se_robust / tab.se_model).to_numpy()
    assert 0.75 < np.median(ratio) < 1.3, np.median(ratio)
    np.testing.assert_allclose(tab.se, np.maximum(tab.se_model, tab.se_robust), rtol=1e-9)


@pytest.mark.slow
def test_mismatch_warning_names_the_thruster_lag(tmp_path, monkeypatch, capsys):
    """Truth with a 0.3 s thruster lag, through `odin fuse` and `odin fit`: report.json has both se,
    the larger one in the intervals and the covariance; a model-mismatch warning names the structured
    channels with their time spans, the lag of all thrusters and its size, and what to do."""
    d = _idsim.write_run(lagged_run(SECONDS, SEED, LAG_S, monkeypatch), tmp_path / "lag")
    assert main(["fuse", str(d)]) == 0
    # the lag left unmodelled (`--thruster-lag none`): the probe then sees all of it (with the default
    # `auto` the fit takes most of the lag into its model and the probe names what remains)
    assert main(["fit", str(d), "--thruster-lag", "none"]) == 0
    rep = json.loads((d / "derived" / "fit" / "report.json").read_text())
    (w,) = [w for w in rep["warnings"] if w["code"] == "model-mismatch"]
    assert f"odin fit: warning [model-mismatch]: {w['message']}" in capsys.readouterr().err.splitlines()
    mm = rep["mismatch"]
    assert mm["detected"] and mm["structured_channels"]
    for c in mm["structured_channels"]:
        assert c in w["message"]
        assert mm["whiteness"][c]["spans"]
    cause = mm["likely_cause"]
    assert cause is not None and cause["probe"] == "all thrusters", mm["lag_probes"][:3]
    assert 0.15 < cause["tau_s"] < 0.45, cause
    assert "thrust lag" in w["message"] and "clock offset" in w["message"] and "robust" in w["message"]
    # both standard errors per parameter; the larger gives the interval and the covariance
    assert rep["uncertainty"]["covariance_used"] == "larger"
    fitted = [p for p in rep["parameters"] if p["fitted"] and p["se_model"] is not None]
    assert all(p["se_robust"] is not None for p in fitted)
    for p in fitted:
        assert p["se"] == pytest.approx(max(p["se_model"], p["se_robust"]), rel=1e-9)
        assert p["ci_high"] - p["ci_low"] == pytest.approx(2 * 1.96 * p["se"], rel=1e-6)
    assert rep["uncertainty"]["robust_over_model_median"] > 1.0
    cov = rep["covariance"]
    se = {p["name"]: p["se"] for p in rep["parameters"]}
    np.testing.assert_allclose(np.sqrt(np.diag(cov["matrix"])), [se[n] for n in cov["names"]], rtol=1e-9)


@pytest.mark.slow
def test_a_lag_on_one_thruster_is_named(table2, monkeypatch):
    """Truth with a 0.3 s lag on thruster h2 alone (data the model cannot represent): the warning names
    h2 and its lag, not all thrusters."""
    with monkeypatch.context() as m:
        m.setattr(_idsim, "thruster_voltage_control", one_lagged_control(1, LAG_S))
        r = _idsim.make_run(SECONDS, 0)
    mm = mismatch_summary(identify([_idsim.fit_run(r, "h2-lag")], table2))
    assert mm["detected"]
    assert mm["likely_cause"]["probe"] == "h2", mm["lag_probes"][:3]
    assert 0.15 < mm["likely_cause"]["tau_s"] < 0.45
    assert "thruster h2" in mm["message"]
