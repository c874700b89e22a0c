"""The drag-law probe: a truth whose heave drag is linear + quadratic (|v| v), which the fit's linear +
cubic law cannot represent (odin_id.synthesis.mismatch, `--truth-model quadratic=heave`: data the
estimator cannot represent exactly). Where the mismatch checks find it, the heave drag terms are flagged
weak and their intervals widened by what a quadratic term would change, so that the interval of the
linear term covers the truth's instead of sitting 50 standard errors from it."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _idsim  # noqa: E402

from odin_id.params import load_params  # noqa: E402
from odin_id.stages.fit import fit_runs  # noqa: E402
from odin_id.stages.fuse import fuse_run  # noqa: E402


@pytest.mark.slow
def test_quadratic_heave_drag_is_flagged_and_covered(tmp_path):
    run = _idsim.synth_run(tmp_path / "q", 90, 3, truth_model="quadratic=heave")
    fuse_run(run)
    res, report = fit_runs([run], load_params())
    assert "heave" in report["mismatch"]["drag_law_axes"]
    assert "model-mismatch" in [w["code"] for w in report["warnings"]]
    assert "quadratic (|v| v) drag in heave" in report["mismatch"]["message"]
    row = res.table.set_index("name").loc["drag_lin_3"]
    truth = load_params(run / "truth_params.toml").drag_lin[2]
    assert row.identifiability == "weak"
    assert row.ci_low <= truth <= row.ci_high
    assert row.se > 3 * row.se_model  # widened, not the model's narrow interval
