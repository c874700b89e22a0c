"""The HTML report renders in a real browser: every image loads, the tables are there."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from matplotlib.figure import Figure

from odin_id.stages.report import Report, build_run_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

_CHECK = """<script>
window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var out = {images: imgs.length, loaded: ok, tables: document.querySelectorAll('table').length,
             sections: document.querySelectorAll('section h2').length,
             first: document.querySelector('section h2').textContent};
  var pre = document.createElement('pre'); pre.id = 'odin-check'; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _png(path):
    fig = Figure(figsize=(3, 2))
    fig.subplots().plot(np.arange(5), np.arange(5) ** 2)
    fig.savefig(path)


def _render(html_path, tmp_path):
    """Open the page in headless Chromium and return what the page itself found after loading."""
    probe = tmp_path / "probe.html"
    probe.write_text(html_path.read_text().replace("</body>", _CHECK + "</body>"))
    out = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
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
    return json.loads(m.group(1).replace("&quot;", '"'))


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


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium not installed (.ci/run installs Debian's chromium)")
def test_report_renders_in_headless_chromium(tmp_path):
    run = tmp_path / "run"
    (run / "derived" / "compare").mkdir(parents=True)
    (run / "derived" / "track.json").write_text(
        json.dumps(
            {
                "homography": {"rmse_px": 0.8},
                "tracked_fraction": 0.995,
                "warnings": [{"code": "calibration-unverified", "message": "only 4 calibration points"}],
            }
        )
    )
    (run / "derived" / "compare" / "metrics.json").write_text(
        json.dumps(
            {
                "channels": {
                    "measured": {
                        "b1": {
                            "rmse": 0.1,
                            "max_abs": 0.2,
                            "end": 0.05,
                            "time_to_target_s": 30.0,
                            "unit": "m",
                        }
                    }
                },
                "prediction_rmse": {"refit": 0.02, "table2": 0.2},
            }
        )
    )
    for name in ("channels.png", "controls.png", "path.png"):
        _png(run / "derived" / "compare" / name)
    page = build_run_report(run).write(run / "derived" / "report.html")
    res = _render(page, tmp_path)
    assert res["images"] == 3 and res["loaded"] == 3
    assert res["tables"] >= 3
    assert res["sections"] == 6
    assert res["first"] == "Warnings (1)"  # the stages' warnings come before anything else


def test_report_cli_on_an_empty_run(tmp_path, capsys):
    from odin_id.cli.main import main
    from odin_id.runs import PoolGeometry, write_experiment

    write_experiment(tmp_path, name="r", pool=PoolGeometry(25.0, 16.0, 5.0))
    assert main(["report", str(tmp_path)]) == 0
    page = (tmp_path / "derived" / "report.html").read_text()
    assert page.count('class="missing"') == 5  # every stage listed as not run
    assert main(["report", str(tmp_path / "nope")]) == 2
