"""The day report: one row per run equal to the files, the parameter consistency test against scipy.

The day folder is built from JSON files written directly (no video): two excitation runs with their own
fits (one 10 standard errors off in drag_lin_1), a plan run with tracking, fusion, comparison and replan
outputs, and a failed run. Every number of day.csv is checked against the fixture JSON after the unit
conversion, the chi-square against one computed here with scipy, and the page in Chromium against
day.csv.
"""

import csv
import json
import re
import shutil

import numpy as np
import pytest
from scipy.stats import chi2

from odin_id.stage_outputs import read_manifest, record_outputs
from odin_id.stages.day_report import write_day_report
from tests._browser import CHROMIUM
from tests._browser import need_browser as _need_browser

# drag_lin of the joint fit and the consistent run; the other run is 10 se off in drag_lin_1
JOINT_DRAG = [-30.5, -41.2, -55.0]
JOINT_SE = [0.30, 0.45, 0.60]
GOOD_DRAG = [-30.8, -40.9, -55.9]
GOOD_SE = [0.45, 0.70, 0.90]
BAD_SE = [0.50, 0.70, 0.95]
BAD_DRAG = [JOINT_DRAG[0] + 10 * BAD_SE[0], -41.6, -54.5]
CUBIC = {"joint": (-6.1, 0.8), "excite-a": (-5.8, 1.2), "excite-b": (-6.5, 1.3)}
VOLTS = (-5.0, -3.0, -1.0, 1.0, 3.0, 5.0)
MAP = {"joint": 0.0, "excite-a": 0.05, "excite-b": -0.06}  # a thruster map, offset in N per run (consistent)


def _param(name, group, value, se, unit="N.s/m", start=-27.0):
    return {
        "name": name,
        "unit": unit,
        "group": group,
        "start": start,
        "value": value,
        "se": se,
        "ci_low": value - 1.96 * se,
        "ci_high": value + 1.96 * se,
        "identifiability": "good",
        "fitted": True,
        "note": "",
    }


def _fit_report(drag, se, cubic, runs, holdout=None, warnings=(), map_offset=0.0):
    params = [_param(f"drag_lin_{i + 1}", "drag_lin", v, s) for i, (v, s) in enumerate(zip(drag, se))]
    params.append(_param("drag_cubic_1", "drag_cubic", cubic[0], cubic[1], "N.s3/m3", -5.0))
    params += [_param(f"h1@{v:g}V", "thrusters.h1", 2.1 * v + map_offset, 0.1, "N", 2.0 * v) for v in VOLTS]
    params.append({**_param("rho_g_v", "buoyancy", 1.0, 0.0), "fitted": False, "identifiability": "fixed"})
    doc = {
        "format": "odin-fit-report/1",
        "runs": runs,
        "start_params": {"name": "table2"},
        "parameters": params,
        "weak": [],
        "unidentifiable": [],
        "warnings": list(warnings),
    }
    if holdout is not None:
        doc["holdout"] = {
            "run": holdout,
            "horizon_s": 10.0,
            "position_rmse_fused_m": {"start": 0.184, "refit": 0.0613, "refit_over_start": 0.333},
        }
    return doc


TRACK = {
    "calibration": {"points": 12, "leave_one_out": {"points": 12, "loo_rmse_cm": 0.84, "loo_cm": [0.5] * 12}},
    "summary": {"frames": 1210, "tracked": 1198, "tracked_fraction": 1198 / 1210, "mean_confidence": 0.913},
    "video": {"frames": 1210, "fps": 30.0, "width": 640, "height": 360},
    "warnings": [{"code": "frames-dropped", "message": "3 frames dropped at 12.1 s"}],
}
FUSION = {
    "method": "KF",
    "t_start_s": 0.42,
    "t_end_s": 40.17,
    "sources": {
        "video_xy": {"samples": 1198, "used": 1190, "rejected_by_gate": 8, "normalised_innovation_rms": 1.07},
        "depth": {"samples": 800, "used": 800, "rejected_by_gate": 0, "normalised_innovation_rms": 0.93},
    },
    "rejected_total": 8,
    "warnings": [],
}
FOLLOWING = {
    "final_position_error_m": 0.2371,
    "final_yaw_error_rad": -0.0612,
    "plan_time_s": 29.356,
    "path_deviation_rmse_m": 0.11,
    "complete": True,
}
REPLAN = {
    "original_time_s": 29.356,
    "new_time_s": 30.782,
    "warnings": [{"code": "plan-constraints-unmet", "message": "the target is missed by 0.2 m"}],
}


def _write(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def _day(tmp_path):
    """The fixture day: (day folder, runs, joint fit folder, failures)."""
    day = tmp_path / "day"
    a, b, plan, broken = (day / n for n in ("excite-a", "excite-b", "plan-1", "plan-2"))
    for run in (a, b, plan, broken):
        (run / "derived").mkdir(parents=True)
        (run / "experiment.toml").write_text("[run]\n")
    _write(
        a / "derived" / "fit" / "report.json",
        _fit_report(GOOD_DRAG, GOOD_SE, CUBIC["excite-a"], [str(a)], map_offset=MAP["excite-a"]),
    )
    _write(
        b / "derived" / "fit" / "report.json",
        _fit_report(BAD_DRAG, BAD_SE, CUBIC["excite-b"], [str(b)], map_offset=MAP["excite-b"]),
    )
    joint = day / "derived" / "fit"
    _write(
        joint / "report.json",
        _fit_report(
            JOINT_DRAG,
            JOINT_SE,
            CUBIC["joint"],
            [str(a), str(b)],
            holdout=str(plan),
            warnings=[{"code": "parameters-weak", "message": "weak: drag_cubic_1"}],
        ),
    )
    d = plan / "derived"
    _write(d / "track.json", TRACK)
    _write(d / "fusion.json", FUSION)
    _write(d / "compare" / "metrics.json", {"following": FOLLOWING, "warnings": []})
    _write(d / "replan" / "replan.json", REPLAN)
    (d / "report.html").write_text("<html><body>run report</body></html>")
    for folder, stage, names in (
        (a / "derived" / "fit", "fit", ["report.json"]),
        (b / "derived" / "fit", "fit", ["report.json"]),
        (joint, "fit", ["report.json"]),
        (d, "track", ["track.json"]),
        (d, "fuse", ["fusion.json"]),
        (d / "compare", "compare", ["metrics.json"]),
        (d / "replan", "replan", ["replan.json"]),
        (d, "report", ["report.html"]),
    ):
        record_outputs(folder, stage, names)
    runs = [
        {"name": "excite-a", "path": a, "kind": "excitation"},
        {"name": "excite-b", "path": b, "kind": "excitation"},
        {"name": "plan-1", "path": plan, "kind": "plan"},
        {"name": "plan-2", "path": broken, "kind": "plan"},
    ]
    failures = {"plan-2": "plan-2/log/imu.csv: column `gyro_z` not found"}
    return day, runs, joint, failures


def _rows(csv_path):
    with open(csv_path, newline="") as f:
        return {r["name"]: r for r in csv.DictReader(f)}


def test_day_csv_has_one_row_per_run_equal_to_the_files(tmp_path):
    """Every cell of day.csv against the fixture JSON (yaw converted to degrees)."""
    day, runs, joint, failures = _day(tmp_path)
    html_path, csv_path = write_day_report(day, runs, joint, failures)
    assert html_path == day / "derived" / "day.html" and csv_path == day / "derived" / "day.csv"
    rows = _rows(csv_path)
    assert list(rows) == ["excite-a", "excite-b", "plan-1", "plan-2"]
    p = rows["plan-1"]
    assert p["kind"] == "plan" and p["status"] == "ok" and p["error"] == ""
    assert float(p["duration_s"]) == pytest.approx(FUSION["t_end_s"] - FUSION["t_start_s"])
    assert float(p["tracked_fraction"]) == pytest.approx(1198 / 1210)
    assert float(p["frames_tracked"]) == 1198 and float(p["frames"]) == 1210
    assert float(p["mean_confidence"]) == pytest.approx(0.913)
    assert float(p["loo_rmse_cm"]) == pytest.approx(0.84)
    assert float(p["fusion_nis_video_xy"]) == pytest.approx(1.07)
    assert float(p["fusion_nis_depth"]) == pytest.approx(0.93)
    assert float(p["fusion_rejected_video_xy"]) == 8 and float(p["fusion_rejected_total"]) == 8
    assert int(p["warnings"]) == 2 and p["warning_codes"].split() == [
        "frames-dropped",
        "plan-constraints-unmet",
    ]
    assert float(p["plan_time_s"]) == pytest.approx(29.356)
    assert float(p["replanned_time_s"]) == pytest.approx(30.782)
    assert float(p["final_position_error_m"]) == pytest.approx(0.2371)
    assert float(p["final_yaw_error_deg"]) == pytest.approx(np.degrees(-0.0612))
    assert float(p["holdout_position_rmse_m"]) == pytest.approx(0.0613)
    assert float(p["holdout_position_rmse_start_m"]) == pytest.approx(0.184)
    assert p["report"] == "../plan-1/derived/report.html"
    a = rows["excite-a"]
    assert a["kind"] == "excitation" and a["duration_s"] == "" and a["final_position_error_m"] == ""
    assert rows["plan-2"]["status"] == "failed"
    assert rows["plan-2"]["error"] == failures["plan-2"]
    # the report is one output set, its manifest recording the JSON files it read
    m = read_manifest(day / "derived", "day")
    assert sorted(r["path"] for r in m["outputs"]) == ["day.csv", "day.html"]
    assert "../plan-1/derived/compare/metrics.json" in {r["path"] for r in m["inputs"]}
    assert "fit/report.json" in {r["path"] for r in m["inputs"]}


def _chi2(drag, se, ref):
    """Independent chi-square of a run's drag_lin against the reference with the run's diagonal."""
    d = np.subtract(drag, ref)
    stat = float(np.sum((d / np.asarray(se)) ** 2))
    return stat, float(chi2.sf(stat, 3))


def test_the_disagreeing_run_is_flagged_in_its_group_only(tmp_path):
    """excite-b (10 se off in drag_lin_1) is flagged in drag_lin and not in drag_cubic; excite-a is
    consistent; the chi-squares and p-values equal scipy's computed here."""
    day, runs, joint, failures = _day(tmp_path)
    html_path, csv_path = write_day_report(day, runs, joint, failures)
    rows = _rows(csv_path)
    assert rows["excite-b"]["inconsistent_groups"] == "drag_lin"
    assert rows["excite-a"]["inconsistent_groups"] == ""
    stat_b, p_b = _chi2(BAD_DRAG, BAD_SE, JOINT_DRAG)
    stat_a, p_a = _chi2(GOOD_DRAG, GOOD_SE, JOINT_DRAG)
    assert p_b < 0.01 < p_a
    page = html_path.read_text()
    table = re.findall(
        r"<tr><td[^>]*>(drag_lin|drag_cubic|thrusters.h1)</td><td[^>]*>([\w-]+)</td><td[^>]*>[^<]*</td>"
        r'<td data-key="chi2"[^>]*>([\d.]+)</td><td>(\d+)</td><td>([^<]+)</td><td[^>]*>(\w+)</td>',
        page,
    )
    got = {(g, r): (float(c), int(n), float(p), v) for g, r, c, n, p, v in table}
    assert got[("drag_lin", "excite-b")][0] == pytest.approx(stat_b, abs=0.005)
    assert got[("drag_lin", "excite-b")][2] == pytest.approx(p_b, rel=1e-2)
    assert got[("drag_lin", "excite-b")][1] == 3 and got[("drag_lin", "excite-b")][3] == "disagrees"
    assert got[("drag_lin", "excite-a")][0] == pytest.approx(stat_a, abs=0.005)
    assert got[("drag_lin", "excite-a")][2] == pytest.approx(p_a, rel=1e-2)
    assert got[("drag_lin", "excite-a")][3] == "consistent"
    for run in ("excite-a", "excite-b"):
        v, se = CUBIC[run]
        assert got[("drag_cubic", run)][0] == pytest.approx(((v - CUBIC["joint"][0]) / se) ** 2, abs=0.005)
        assert got[("drag_cubic", run)][3] == "consistent"
        stat = 6 * (MAP[run] / 0.1) ** 2
        assert got[("thrusters.h1", run)][:2] == (pytest.approx(stat, abs=0.005), 6)
        assert got[("thrusters.h1", run)][3] == "consistent"
    assert "tether" in page and "excite-b disagrees in drag_lin" in page


def test_full_covariance_block_is_used_when_the_report_has_one(tmp_path):
    """A covariance in report.json (names, matrix) replaces the diagonal: chi-square d' C^-1 d."""
    from odin_id.stages.day_report import consistency

    run = _fit_report(BAD_DRAG, BAD_SE, CUBIC["excite-b"], ["b"])
    names = ["drag_lin_1", "drag_lin_2", "drag_lin_3", "drag_cubic_1"]
    sd = np.array(BAD_SE + [CUBIC["excite-b"][1]])
    corr = np.eye(4)
    corr[0, 1] = corr[1, 0] = 0.8
    run["covariance"] = {"names": names, "matrix": (corr * np.outer(sd, sd)).tolist()}
    joint = _fit_report(JOINT_DRAG, JOINT_SE, CUBIC["joint"], ["b"])
    (test,) = [t for t in consistency({"b": run}, joint) if t["group"] == "drag_lin"]
    d = np.subtract(BAD_DRAG, JOINT_DRAG)
    expect = float(d @ np.linalg.inv((corr * np.outer(sd, sd))[:3, :3]) @ d)
    assert test["covariance"] == "full" and test["chi2"] == pytest.approx(expect)
    assert test["p"] == pytest.approx(chi2.sf(expect, 3))


def test_without_a_joint_fit_the_runs_meet_at_their_inverse_variance_mean(tmp_path):
    """No joint fit: the reference is the inverse-variance mean; missing stages leave cells empty."""
    day, runs, _, _ = _day(tmp_path)
    shutil.rmtree(day / "derived" / "fit")
    _, csv_path = write_day_report(day, runs, day / "derived" / "fit", {})
    rows = _rows(csv_path)
    assert rows["plan-2"]["status"] == "ok" and rows["plan-2"]["duration_s"] == ""
    assert rows["plan-1"]["holdout_position_rmse_m"] == ""
    from odin_id.stages.day_report import consistency

    fits = {
        n: json.loads((day / n / "derived" / "fit" / "report.json").read_text())
        for n in ("excite-a", "excite-b")
    }
    (t,) = [t for t in consistency(fits) if t["group"] == "drag_lin" and t["run"] == "excite-a"]
    w_a, w_b = 1 / np.square(GOOD_SE), 1 / np.square(BAD_SE)
    mean = (w_a * np.array(GOOD_DRAG) + w_b * np.array(BAD_DRAG)) / (w_a + w_b)
    assert t["reference"] == "inverse-variance mean"
    assert t["chi2"] == pytest.approx(_chi2(GOOD_DRAG, GOOD_SE, mean)[0])


def test_a_changed_stage_output_is_not_shown(tmp_path):
    """compare/metrics.json edited after its manifest: its cells are empty and the box says why."""
    day, runs, joint, failures = _day(tmp_path)
    m = day / "plan-1" / "derived" / "compare" / "metrics.json"
    m.write_text(m.read_text().replace("0.2371", "0.9999"))
    html_path, csv_path = write_day_report(day, runs, joint, failures)
    assert _rows(csv_path)["plan-1"]["final_position_error_m"] == ""
    box = html_path.read_text().split("<h2>Runs</h2>")[0]
    assert "not shown" in box and "odin compare" in box


def test_bad_arguments_give_one_line_and_write_nothing(tmp_path):
    day, runs, joint, failures = _day(tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        write_day_report(tmp_path / "nope", runs, joint, failures)
    with pytest.raises(ValueError, match="two runs are named excite-a"):
        write_day_report(day, runs + [dict(runs[0])], joint, failures)
    assert not (day / "derived" / "day.html").exists() and not (day / "derived" / "day.csv").exists()


_PROBE = """() => {
  const secs = Array.from(document.querySelectorAll('section > h2')).map(h => h.textContent);
  const runs = Array.from(document.querySelectorAll('section')).find(s => s.querySelector('h2').textContent === 'Runs');
  const rows = Array.from(runs.querySelectorAll('.day-runs tbody tr')).map(tr => ({
    name: tr.cells[0].textContent,
    link: (tr.cells[0].querySelector('a') || {}).getAttribute ? tr.cells[0].querySelector('a').getAttribute('href') : null,
    cells: Array.from(tr.querySelectorAll('td[data-key]')).map(c => ({key: c.dataset.key, scale: Number(c.dataset.scale), text: c.textContent})),
  }));
  return {
    scrollWidth: document.documentElement.scrollWidth, innerWidth: window.innerWidth,
    sections: secs, firstClass: document.querySelector('section').className,
    warningItems: document.querySelectorAll('section.warnings li').length,
    images: Array.from(document.images).map(i => i.complete && i.naturalWidth > 0),
    rows: rows,
  };
}"""


def test_day_page_in_chromium_equals_day_csv(tmp_path):
    """At 1280 px: no horizontal overflow, the warnings box first, every number of the run table equal to
    day.csv to the displayed precision, the run names linking to the run reports."""
    _need_browser()
    from playwright.sync_api import sync_playwright

    day, runs, joint, failures = _day(tmp_path)
    html_path, csv_path = write_day_report(day, runs, joint, failures)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(html_path.as_uri())
            page.wait_for_load_state("load")
            found = page.evaluate(_PROBE)
            page.screenshot(path=str(tmp_path / "day.png"), full_page=True)
        finally:
            browser.close()
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []
    assert found["scrollWidth"] <= found["innerWidth"] == 1280
    assert found["sections"][0].startswith("Warnings (") and found["firstClass"] == "warnings"
    assert found["sections"][1:] == ["Runs", "Parameter consistency"]
    # plan-2 failed; plan-1's frames-dropped and plan-constraints-unmet; the joint fit's parameters-weak
    assert found["warningItems"] == 4
    assert all(found["images"]) and len(found["images"]) == 3  # drag_lin, drag_cubic, thrusters.h1
    csv_rows = _rows(csv_path)
    assert [r["name"] for r in found["rows"]] == list(csv_rows)
    link = next(r["link"] for r in found["rows"] if r["name"] == "plan-1")
    assert (html_path.parent / link).resolve() == (day / "plan-1" / "derived" / "report.html").resolve()
    checked = 0
    for r in found["rows"]:
        for cell in r["cells"]:
            shown = re.fullmatch(r"[-+]?\d+(\.(\d+))?", cell["text"])
            assert shown, cell
            digits = len(shown.group(2) or "")
            expect = float(csv_rows[r["name"]][cell["key"]]) * cell["scale"]
            assert float(cell["text"]) == pytest.approx(round(expect, digits), abs=10**-digits / 2), cell
            checked += 1
    assert checked >= 12
