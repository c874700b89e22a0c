"""The outputs of `odin fuse` and `odin fit`: their warnings (in the JSON, first, and on stderr), strict
JSON, and their refusal of stale or unrecorded inputs.

References: runs simulated by tests/_idsim.py with known corruption (depth samples shifted by 30 cm,
far beyond the 4 mm depth noise, which the gate must reject) and known true parameters (a hold-out run
simulated with the very parameters the fit starts from, so a fit of a run simulated with other
parameters can only predict it worse).
"""

import json

import _idsim
import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.stage_outputs import record_outputs, require_stage
from odin_id.stages.fit import fit_runs, fit_warnings
from odin_id.stages.fuse import fuse_run


def _strict(path):
    """The JSON file, refusing NaN / Infinity literals (not JSON)."""

    def bad(c):
        raise AssertionError(f"{path}: non-JSON constant {c}")

    return json.loads(path.read_text(), parse_constant=bad)


@pytest.fixture(scope="module")
def run20():
    return _idsim.make_run(20.0, 1)


def test_fuse_warns_when_the_gate_rejects_many_samples_of_a_sensor(tmp_path, run20, capsys):
    clean = _idsim.write_run(run20, tmp_path / "clean")
    assert main(["fuse", str(clean)]) == 0
    assert _strict(clean / "derived" / "fusion.json")["warnings"] == []
    assert "warning" not in capsys.readouterr().err
    bad = _idsim.write_run(run20, tmp_path / "bad")
    depth = pd.read_csv(bad / "depth.csv")
    hit = np.random.default_rng(3).uniform(size=len(depth)) < 0.10
    depth.loc[hit, "depth_m"] += 0.3
    depth.to_csv(bad / "depth.csv", index=False)
    assert main(["fuse", str(bad)]) == 0
    doc = _strict(bad / "derived" / "fusion.json")
    assert list(doc)[:2] == ["format", "warnings"]
    (w,) = doc["warnings"]
    assert w["code"] == "fusion-samples-rejected" and " depth samples " in w["message"]
    assert doc["sources"]["depth"]["rejected_by_gate"] >= 0.9 * hit.sum()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"odin fuse: warning [fusion-samples-rejected]: {w['message']}"]


def test_fuse_refuses_a_track_without_its_manifest(tmp_path, run20):
    d = _idsim.write_run(run20, tmp_path / "r")
    (d / "derived" / "track.manifest.json").unlink()
    with pytest.raises(ValueError, match=r"track.csv has no manifest .*run `odin track .*` first"):
        fuse_run(d)
    assert not (d / "derived" / "state.csv").exists()


def test_fit_refuses_a_state_made_from_an_older_track(tmp_path, run20):
    """Re-running track after fuse: the fused state is stale, the fit names `odin fuse` to re-run."""
    d = _idsim.write_run(run20, tmp_path / "r")
    fuse_run(d)
    require_stage(d, "fuse")
    track = pd.read_csv(d / "derived" / "track.csv")
    track["x_m"] += 0.01
    track.to_csv(d / "derived" / "track.csv", index=False)
    record_outputs(d / "derived", "track", ["track.csv", "track.json"])  # a new, complete track set
    with pytest.raises(ValueError, match=r"derived/track.csv has changed .*run `odin fuse .*` again"):
        fit_runs([d])
    assert not (d / "derived" / "fit").exists()


@pytest.mark.slow
def test_a_refit_worse_than_its_start_on_the_holdout_says_so_first(tmp_path, table2, capsys):
    start = table2
    other = table2.replace(
        rot_drag_lin=tuple(3 * v for v in table2.rot_drag_lin), drag_lin=tuple(3 * v for v in table2.drag_lin)
    )
    a = _idsim.write_run(_idsim.make_run(20.0, 1, params=other), tmp_path / "a")
    b = _idsim.write_run(_idsim.make_run(20.0, 2, params=start), tmp_path / "b")
    assert main(["fuse", str(a)]) == 0 and main(["fuse", str(b)]) == 0
    capsys.readouterr()
    args = ["fit", str(a), "--holdout", str(b), "--free", "drag_lin", "--free", "rot_drag_lin"]
    assert main(args + ["--holdout-window", "10"]) == 0
    rep = _strict(a / "derived" / "fit" / "report.json")
    assert list(rep)[:2] == ["format", "warnings"]
    assert rep["holdout"]["position_rmse_fused_m"]["refit_over_start"] > 1
    (w,) = [w for w in rep["warnings"] if w["code"] == "fit-worse-than-start"]
    assert str(b) in w["message"]
    captured = capsys.readouterr()
    assert f"odin fit: warning [fit-worse-than-start]: {w['message']}" in captured.err.splitlines()
    m = require_stage(a, "fit")
    recorded = {r["path"] for r in m["inputs"]}
    assert {"../state.csv", "../track.csv", "../../../b/derived/state.csv"} <= recorded
    assert {r["path"] for r in m["outputs"]} >= {"params.toml", "report.json", "holdout.png"}


def test_fit_warnings_name_dropped_windows_and_weak_parameters():
    report = {
        "windows": {"r1": {"total": 10, "left_out": 6, "diverged": 4}, "r2": {"total": 5, "left_out": 0}},
        "weak": ["drag_lin_1"],
        "unidentifiable": ["h1@+5V"],
        "holdout": {
            "run": "h",
            "position_rmse_fused_m": {"start": 0.1, "refit": 0.05, "refit_over_start": 0.5},
        },
    }
    codes = [(w["code"], w["message"]) for w in fit_warnings(report)]
    assert [c for c, _ in codes] == ["fit-windows-diverged", "parameters-weak"]
    assert "run r1: 6 of 10" in codes[0][1] and "4 because the simulation diverged" in codes[0][1]
    assert "most of them" in codes[0][1]
    assert "weak: drag_lin_1" in codes[1][1] and "unidentifiable: h1@+5V" in codes[1][1]
