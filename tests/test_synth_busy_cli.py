"""`odin synth`'s busy-pool options reach the renderer and are recorded in truth.json.

The effects themselves are judged in tests/test_busy_pool.py; here only the command line: what the user
types is what the renderer is given (truth.json's `effects`), and a malformed interval is refused.
"""

import json
import subprocess
import sys
from pathlib import Path

from odin_id.cli.main import main

PLAN = str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json")


def test_busy_pool_options_reach_the_renderer(tmp_path):
    out = tmp_path / "run"
    rc = main(
        [
            "synth", str(out), "--plan", PLAN, "--seconds", "1", "--size", "160x90",
            "--swimmer", "0.2:0.5", "--swimmer", "0.6:0.3", "--tether-cable", "--glitter", "40",
            "--cloud", "0:0.5", "--quiet",
        ]
    )  # fmt: skip
    assert rc == 0
    fx = json.loads((out / "truth.json").read_text())["effects"]
    assert fx["swimmers"] == [[0.2, 0.5], [0.6, 0.3]]
    assert fx["tether"] is True and fx["glitter"] == 40.0 and fx["clouds"] == [[0.0, 0.5]]


def test_default_run_has_no_busy_pool_effects(tmp_path):
    out = tmp_path / "run"
    assert main(["synth", str(out), "--plan", PLAN, "--seconds", "1", "--size", "160x90", "--quiet"]) == 0
    fx = json.loads((out / "truth.json").read_text())["effects"]
    assert fx["swimmers"] == [] and fx["tether"] is False and fx["glitter"] == 0.0 and fx["clouds"] == []


def test_malformed_swimmer_interval_is_one_clear_line(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "odin_id", "synth", str(tmp_path / "r"), "--excite", "--cloud", "2:-1"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "argument --cloud: expected T0 >= 0 and DURATION > 0" in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "r").exists()
