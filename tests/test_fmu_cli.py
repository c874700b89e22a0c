"""`odin export-fmu` and `odin check-fmu`: a full round trip, and the bad-input paths (clear message,
exit status 2, no .fmu left behind)."""

import json

import pytest
import tomli_w

from odin_id.cli.main import main
from odin_id.model import STATE_NAMES


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One FMU written through the CLI (FMI 3, forces, co-simulation only)."""
    out = tmp_path_factory.mktemp("cli") / "odin_cs.fmu"
    assert (
        main(
            [
                "export-fmu",
                "--fmi",
                "3",
                "--kind",
                "cs",
                "--inputs",
                "forces",
                "--step",
                "0.005",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    return out


@pytest.mark.slow
def test_export_reports_what_it_wrote(exported, capsys):
    assert exported.is_file()
    from fmpy import read_model_description

    md = read_model_description(str(exported))
    assert md.fmiVersion == "3.0" and md.coSimulation is not None and md.modelExchange is None
    step = next(v for v in md.modelVariables if v.name == "integrator_step_s")
    assert float(step.start) == 0.005


@pytest.mark.slow
def test_check_fmu_passes_and_prints_every_state(exported, capsys):
    assert main(["check-fmu", str(exported)]) == 0
    out = capsys.readouterr().out
    assert "validation: no problems" in out and out.strip().endswith(")") and "OK:" in out
    for name in STATE_NAMES:
        assert f"  {name} " in out
    assert main(["check-fmu", str(exported), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["success"] and set(res["max_abs_diff"]) == {"cs"}
    assert max(res["max_abs_diff"]["cs"].values()) < 1e-4


def test_check_fmu_fails_over_tolerance(exported, capsys):
    """An impossible tolerance must fail with exit status 1 (the comparison is real)."""
    assert main(["check-fmu", str(exported), "--cs-tol", "1e-16", "--t-end", "5"]) == 1
    assert "FAILED: CS max difference" in capsys.readouterr().out


def test_check_fmu_with_params_sets_them_on_both_sides(exported, tmp_path, capsys, table2):
    from odin_id.params import save_params

    p = tmp_path / "draggy.toml"
    save_params(table2.replace(drag_lin=(-80.0, -80.0, -80.0)), p)
    assert main(["check-fmu", str(exported), "--params", str(p), "--t-end", "10"]) == 0
    capsys.readouterr()


def _bad_params(tmp_path, table2):
    d = table2.to_dict()
    d["thrusters"]["h3"]["newtons"] = [-7.5, -4.6, -5.0, 0.0, 0.0, 2.3, 5.8, 9.5]  # not monotonic
    f = tmp_path / "bad.toml"
    f.write_text(tomli_w.dumps(d))
    return f


def test_non_monotonic_thruster_map_is_refused(tmp_path, table2, capsys):
    out = tmp_path / "odin.fmu"
    assert main(["export-fmu", "--params", str(_bad_params(tmp_path, table2)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "odin export-fmu: error:" in err and "thrusters.h3.newtons" in err and "non-decreasing" in err
    assert not out.exists()


def test_unknown_inputs_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["export-fmu", "--inputs", "volts", "--out", str(tmp_path / "x.fmu")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--inputs" in err and "invalid choice: 'volts'" in err and "thrusters" in err


def test_broken_compiler_via_cc_env_leaves_no_fmu(tmp_path, monkeypatch, capsys):
    cc = tmp_path / "cc-broken"
    cc.write_text(
        "#!/bin/sh\necho 'odin_rhs.c:12:3: error: this compiler is broken on purpose' >&2\nexit 4\n"
    )
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    out = tmp_path / "fmu" / "odin.fmu"
    assert main(["export-fmu", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error: this compiler is broken on purpose" in err  # the compiler's own message
    assert "failed (exit status 4); no FMU was written" in err
    assert not out.exists() and not list(out.parent.glob("*"))


def test_check_fmu_missing_file(tmp_path, capsys):
    assert main(["check-fmu", str(tmp_path / "none.fmu")]) == 2
    assert "not found" in capsys.readouterr().err
