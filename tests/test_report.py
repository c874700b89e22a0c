"""The HTML report in a real browser: the answers first, equal to the files, readable at 1280 px.

The run folders are built from small JSON fixtures and a comparison made from known arrays (written
through the compare stage's own writer), so every headline number on the page can be checked against
the file it comes from.
"""

import json
import re
import subprocess

import numpy as np
import pytest
from matplotlib.figure import Figure

from odin_id.comparison import Comparison, following_metrics
from odin_id.stages.compare import write_compare_outputs
from odin_id.stages.report import Report, build_run_report
from tests._browser import CHROMIUM, IN_CI
from tests._browser import need_browser as _need_browser


def _png(path):
    fig = Figure(figsize=(3, 2))
    fig.subplots().plot(np.arange(5), np.arange(5) ** 2)
    fig.savefig(path)


def _comparison():
    """A comparison from known arrays: the measurement drifts 0.5 m along pool x by the end."""
    t = np.linspace(0.0, 20.0, 41)
    s = t / t[-1]
    prescribed = np.column_stack([4 * s, 2 * s, 0.5 * s, 0 * s, 0 * s, 0.2 * s])
    measured = prescribed.copy()
    measured[:, 0] += 0.5 * s  # plan frame = pool frame rotated by dpsi = 0 here
    measured[:, 5] += np.radians(3.0) * s
    target = prescribed[-1].copy()
    following = following_metrics(t, measured, prescribed, prescribed[0], target, 0.0, 20.0)
    metrics = {"following": following}
    return Comparison(
        t,
        prescribed,
        measured,
        {"refit": measured + 0.01, "table2": prescribed - 0.05},
        np.zeros((t.size, 6)),
        None,
        metrics,
        2.0,
        (0.0, np.array([5.0, 3.0, 0.5])),
        target,
        (),
        20.0,
    )


FIT = {
    "format": "odin-fit-report/1",
    "runs": ["runs/excite"],
    "start_params": {"name": "table2"},
    "parameters": [
        {
            "name": "drag_lin_1",
            "unit": "N.s/m",
            "group": "drag_lin",
            "start": -27.03,
            "value": -30.5,
            "se": 0.43,
            "ci_low": -31.4,
            "ci_high": -29.7,
            "identifiability": "good",
            "fitted": True,
            "note": "",
        },
        {
            "name": "rot_drag_cubic_1",
            "unit": "N.m.s3/rad3",
            "group": "rot_drag_cubic",
            "start": -6.46,
            "value": -5.79,
            "se": 3.99,
            "ci_low": -13.6,
            "ci_high": 1.98,
            "identifiability": "weak",
            "fitted": True,
            "note": "",
        },
        {
            "name": "h1@-5V",
            "unit": "N",
            "group": "thrusters.h1",
            "start": -10.0,
            "value": -10.7,
            "se": 0.1,
            "ci_low": -10.9,
            "ci_high": -10.5,
            "identifiability": "good",
            "fitted": True,
            "note": "",
        },
    ],
    "weak": ["rot_drag_cubic_1"],
    "unidentifiable": [],
    "channel_noise": {"video_x": {"documented": 0.01, "estimated": 0.005, "used_for_errors": 0.01}},
}
REPLAN = {
    "original_time_s": 29.356,
    "new_time_s": 30.782,
    "original_miss_on_refit_model": {
        "position_m": 1.646,
        "attitude_rad": 0.42,
        "velocity_mps": 0.0089,
        "rates_radps": 0.0063,
    },
    "new_miss_on_refit_model": {
        "position_m": 6e-5,
        "attitude_rad": 8e-6,
        "velocity_mps": 3e-7,
        "rates_radps": 9e-7,
    },
    "warnings": [],
}
TRACK = {
    "calibration": {"points": 15, "inliers": 15, "rmse_px": 0.08, "max_px": 0.14},
    "clock": {
        "video_start_s": 0.289,
        "uncertainty_s": 0.022,
        "source": "estimated",
        "details": {"speed_offsets_s": [0.42, 0.29, 0.18], "ncc": 0.99},
    },
    "summary": {
        "frames": 991,
        "tracked": 991,
        "tracked_fraction": 1.0,
        "setup_marks_s": {"decoding": 0.13, "logs": 0.15},
    },
}


def _run(tmp_path, warn=True, stages=("track", "fusion", "fit", "compare", "replan")):
    from odin_id.runs import PoolGeometry, write_experiment

    run = tmp_path / "run"
    d = run / "derived"
    d.mkdir(parents=True)
    write_experiment(run, name="r", pool=PoolGeometry(25.0, 16.0, 5.0))
    if "track" in stages:
        track = dict(TRACK)
        if warn:
            track["warnings"] = [{"code": "clock-uncertain", "message": "the clock is uncertain by 0.2 s"}]
        (d / "track.json").write_text(json.dumps(track))
    if "fusion" in stages:
        (d / "fusion.json").write_text(
            json.dumps({"method": "KF", "t_start_s": 0.3, "t_end_s": 33.3, "noise": {"video_xy_m": 0.01}})
        )
    if "fit" in stages:
        (d / "fit").mkdir()
        (d / "fit" / "report.json").write_text(json.dumps(FIT))
    if "compare" in stages:
        cmp = _comparison()
        doc = {"following": cmp.metrics["following"], "target_pool_m": [9.0, 5.0], "warnings": []}
        write_compare_outputs(cmp, doc, d / "compare")
    if "replan" in stages:
        (d / "replan").mkdir()
        (d / "replan" / "replan.json").write_text(json.dumps(REPLAN))
    _record(run)
    return run


def _record(run):
    """Manifests for the fixture files, as the stages write them (the report trusts a stage's files only
    through its manifest)."""
    from odin_id.stage_outputs import record_outputs

    d = run / "derived"
    sets = {
        "track": (d, ["track.json"]),
        "fuse": (d, ["fusion.json"]),
        "fit": (d / "fit", ["report.json"]),
        "compare": (d / "compare", None),
        "replan": (d / "replan", ["replan.json"]),
    }
    for stage, (folder, names) in sets.items():
        names = names or sorted(p.name for p in folder.glob("*") if p.is_file()) if folder.is_dir() else []
        names = [n for n in names if (folder / n).is_file()]
        if names:
            record_outputs(folder, stage, names)


_PROBE = """() => {
  const figs = Array.from(document.querySelectorAll('figure'));
  const diag = Array.from(document.querySelectorAll('section')).find(s => s.querySelector('h2').textContent === 'Diagnostics');
  return {
    scrollWidth: document.documentElement.scrollWidth, innerWidth: window.innerWidth,
    sections: Array.from(document.querySelectorAll('section > h2')).map(h => h.textContent),
    warningBoxes: document.querySelectorAll('section.warnings:not(.none)').length,
    warningItems: document.querySelectorAll('section.warnings li').length,
    captions: figs.map(f => (f.querySelector('figcaption') || {textContent: ''}).textContent.trim()),
    images: Array.from(document.images).map(i => i.complete && i.naturalWidth > 0),
    plots: document.querySelectorAll('.js-plotly-plot').length,
    headline: Array.from(document.querySelectorAll('td[data-key]')).map(
      c => ({key: c.dataset.key, scale: Number(c.dataset.scale), text: c.textContent})),
    diagnosticsOutside: diag ? Array.from(diag.children).filter(
      e => !['H2', 'P', 'DETAILS'].includes(e.tagName)).length : -1,
    detailsOpen: diag ? diag.querySelectorAll('details[open]').length : -1,
    details: diag ? diag.querySelectorAll('details').length : 0,
    preOutside: Array.from(document.querySelectorAll('pre')).filter(p => !p.closest('details')).length,
  };
}"""


def _open(page_path, tmp_path, shot=None):
    """Load the page in Chromium at 1280 px; the page's own findings and the URLs it requested."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(page_path.as_uri())
            page.wait_for_load_state("load")
            page.wait_for_timeout(300)
            found = page.evaluate(_PROBE)
            if shot is not None:
                page.screenshot(path=str(shot))
                print(f"report screenshot: {shot}")
        finally:
            browser.close()
    return found, [u for u in requests if not u.startswith(("file:", "data:"))]


def _value(doc, key):
    stage, *path = key.split(".")
    v = doc[stage]
    for k in path:
        v = v[k]
    return v


def test_report_answers_equal_the_files_in_chromium(tmp_path):
    """Headline cells equal metrics.json / replan.json after the unit conversion, to the shown digits."""
    _need_browser()
    run = _run(tmp_path, warn=True)
    page = build_run_report(run).write(run / "derived" / "report.html")
    found, fetched = _open(page, tmp_path, shot=tmp_path / "report-top.png")
    assert fetched == []  # plotly.js is inlined: nothing is fetched
    assert found["scrollWidth"] <= found["innerWidth"] == 1280
    assert found["sections"][:2] == ["Warnings (1)", "The answers"]
    assert found["warningBoxes"] == 1 and found["warningItems"] == 1
    assert all(found["images"]) and found["plots"] == 2
    for cap in found["captions"]:
        assert len(cap) > 40 and not re.fullmatch(r"[\w.-]+(\.png)?", cap), cap
    docs = {
        "compare": json.loads((run / "derived" / "compare" / "metrics.json").read_text()),
        "replan": REPLAN,
    }
    keys = {c["key"] for c in found["headline"]}
    for must in (
        "final_position_error_m",
        "final_yaw_error_rad",
        "path_deviation_rmse_m",
        "path_deviation_max_m",
        "plan_time_s",
    ):
        assert f"compare.following.{must}" in keys
    for cell in found["headline"]:
        shown = re.match(r"[-+]?\d+(\.\d+)?", cell["text"])
        assert shown, cell
        digits = len(shown.group(1) or ".") - 1
        expect = _value(docs, cell["key"]) * cell["scale"]
        assert float(shown.group(0)) == pytest.approx(round(expect, digits), abs=10**-digits / 2), cell
    # the known case: 0.5 m drift along x, 3 deg of yaw by the end
    f = docs["compare"]["following"]
    assert f["final_position_error_m"] == pytest.approx(0.5)
    assert np.degrees(f["final_yaw_error_rad"]) == pytest.approx(3.0)
    assert f["final_along_travel_m"] == pytest.approx(0.5 * 4 / np.sqrt(20))  # travel (4, 2) m
    assert f["final_across_travel_m"] == pytest.approx(-0.5 * 2 / np.sqrt(20))  # left of it
    assert found["diagnosticsOutside"] == 0 and found["detailsOpen"] == 0 and found["details"] >= 4
    assert found["preOutside"] == 0
    assert (tmp_path / "report-top.png").stat().st_size > 10_000


def test_report_without_warnings_has_no_warning_box(tmp_path):
    _need_browser()
    run = _run(tmp_path, warn=False)
    found, _ = _open(build_run_report(run).write(run / "derived" / "report.html"), tmp_path)
    assert found["warningBoxes"] == 0 and found["sections"][0] == "Warnings"
    assert found["scrollWidth"] <= found["innerWidth"]


@pytest.mark.parametrize(
    "stages, says",
    [
        (("track", "fusion", "fit"), ["has no plan", "odin compare"]),  # a run with no plan
        (("track", "fusion", "compare", "replan"), ["No fit", "odin fit"]),  # no fit
        (("track",), ["odin fuse", "odin fit", "odin replan"]),  # only tracking
    ],
)
def test_incomplete_runs_give_a_complete_page(tmp_path, stages, says):
    """Every section is there; what is missing is named with the command that makes it."""
    run = _run(tmp_path, warn=False, stages=stages)
    html = build_run_report(run).to_html()
    for title in ("Warnings", "The answers", "Figures", "Calibration and tracking", "Fusion", "Diagnostics"):
        assert f"<h2>{title}" in html
    for text in says:
        assert text in html, text
    missing = re.findall(r'<p class="missing">(.*?)</p>', html)
    assert missing and all("Run `odin" in m or "odin " in m for m in missing), missing


def test_report_is_self_contained(tmp_path):
    _png(tmp_path / "a.png")
    rep = Report("t")
    sec = rep.section("S")
    sec.table([{"a": 1.0, "b": "x"}])
    sec.image(tmp_path / "a.png", "cap")
    page = rep.write(tmp_path / "r.html").read_text()
    assert "data:image/png;base64," in page and "<table>" in page
    assert not re.search(r'src="(?!data:)', page)  # nothing fetched from elsewhere
    with pytest.raises(ValueError, match="only PNG"):
        (tmp_path / "b.png").write_text("no")
        sec.image(tmp_path / "b.png")


def test_report_renders_in_headless_chromium(tmp_path):
    """Chromium's own --dump-dom (no Playwright): every image loads, the warnings come first."""
    if CHROMIUM is None:
        if IN_CI:
            pytest.fail("Chromium is not installed; CI=true requires the browser tests to run")
        pytest.skip("Chromium not installed (.ci/run installs Debian's chromium)")
    run = tmp_path / "run"
    (run / "derived" / "compare").mkdir(parents=True)
    (run / "derived" / "track.json").write_text(
        json.dumps(
            {
                "calibration": {"points": 4},
                "summary": {"tracked_fraction": 0.995},
                "warnings": [{"code": "calibration-unverified", "message": "only 4 calibration points"}],
            }
        )
    )
    (run / "derived" / "compare" / "metrics.json").write_text(
        json.dumps({"following": _comparison().metrics["following"], "prediction_rmse": {"refit": 0.02}})
    )
    for name in ("channels.png", "controls.png", "path.png"):
        _png(run / "derived" / "compare" / name)
    _record(run)
    page = build_run_report(run).write(run / "derived" / "report.html")
    check = """<script>window.addEventListener('load', function () {
      var imgs = Array.from(document.images);
      var out = {images: imgs.length, loaded: imgs.filter(function (i) { return i.naturalWidth > 0; }).length,
                 sections: document.querySelectorAll('section > h2').length,
                 first: document.querySelector('section h2').textContent};
      var pre = document.createElement('pre'); pre.id = 'odin-check'; pre.textContent = JSON.stringify(out);
      document.body.appendChild(pre); });</script>"""
    probe = tmp_path / "probe.html"
    probe.write_text(page.read_text().replace("</body>", check + "</body>"))
    out = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=10000",
            "--dump-dom",
            probe.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    m = re.search(r'<pre id="odin-check">(.*?)</pre>', out.stdout)
    assert m, f"chromium printed no check result: {out.stderr[-500:]}"
    res = json.loads(m.group(1).replace("&quot;", '"'))
    assert res["images"] == 3 and res["loaded"] == 3
    assert res["sections"] == 6
    assert res["first"] == "Warnings (1)"  # the stages' warnings come before anything else


def test_report_cli_on_an_empty_run(tmp_path, capsys):
    from odin_id.cli.main import main
    from odin_id.runs import PoolGeometry, write_experiment

    write_experiment(tmp_path, name="r", pool=PoolGeometry(25.0, 16.0, 5.0))
    assert main(["report", str(tmp_path)]) == 0
    page = (tmp_path / "derived" / "report.html").read_text()
    for command in ("odin track", "odin fuse", "odin fit", "odin compare", "odin replan"):
        assert command in page
    assert main(["report", str(tmp_path / "nope")]) == 2


def test_demo_summary_says_the_answers_with_units(tmp_path):
    """The demo's answer rows come from the same files as the report, with a unit after every number."""
    from odin_id.stages.demo import answer_rows

    run = _run(tmp_path, warn=False, stages=("compare",))
    doc = json.loads((run / "derived" / "compare" / "metrics.json").read_text())
    rows = answer_rows(doc, REPLAN)
    text = {r["quantity"]: r["value"] for r in rows}
    assert text["did the vehicle follow the plan? final position error"] == "0.50 m"
    assert text["final yaw error"] == "+3.0 deg"
    assert text["old plan's miss on the refit model"] == (
        "position 1.65 m, attitude 24.1 deg, velocity 0.0089 m/s, rates 0.361 deg/s"
    )
    for r in rows:
        for number in re.finditer(r"[-+]?\d+(\.\d+)?(e-?\d+)?", r["value"]):
            assert re.match(r"\s?(m|s|deg|m/s|deg/s)\b", r["value"][number.end() :]), r["value"]


def test_report_treats_changed_or_unrecorded_outputs_as_not_run(tmp_path):
    """A stage's JSON edited after it ran, or written without a manifest, is not shown as that stage's
    result: the box at the top names it and the command to re-run (issue #18's stale outputs)."""
    run = _run(tmp_path)
    t = run / "derived" / "track.json"
    t.write_text(t.read_text().replace('"warnings"', '"warnings" ', 1))
    (run / "derived" / "replan.manifest.json").unlink() if (
        run / "derived" / "replan.manifest.json"
    ).exists() else None
    (run / "derived" / "replan" / "replan.manifest.json").unlink()
    text = build_run_report(run).to_html()
    box = text.split("The answers")[0]
    assert "not shown" in box and "odin track" in box and "odin replan" in box
    assert "clock-uncertain" not in box  # the changed track.json's warning is not trusted


def test_report_refuses_a_fit_folder_that_is_not_there(tmp_path, capsys):
    from odin_id.cli.main import main

    run = _run(tmp_path)
    assert main(["report", str(run), "--fit", str(tmp_path / "nonexistent")]) == 2
    err = capsys.readouterr().err
    assert "--fit" in err and "odin fit" in err and err.count("\n") == 1
    assert not (run / "derived" / "report.html").exists()


def test_centre_of_buoyancy_change_is_shown_in_millimetres():
    """A CB term's change is its shift in mm (a percentage of a value near zero says little)."""
    from odin_id.stages.report import _change_text

    assert _change_text({"group": "cb", "start": -0.007, "value": -0.00794}, -94.0) == "-0.94 mm"
    assert _change_text({"group": "drag_lin", "start": -27.03, "value": -30.54}, 12.98) == "+13.0 %"
